"""Processor-in-the-loop: the firmware image on QEMU's emulated STM32F405, bit for bit
against SIL and MIL-f32 over whole scenarios; its faults; its instruction counts; and
the host virtual board over TCP."""

import subprocess
import time

import numpy as np
import pytest

from conftest import WMRTRACK
from wmrtrack.golden.controller import Fault, Mode
from wmrtrack.pil import BoardController, Qemu, build_image, free_port, pil
from wmrtrack.proto import codec
from wmrtrack.scenario import load_scenario

# Regression bounds, generous (measured on `paper` with the calibrated counter: core step
# median about 1 600 instructions, whole period about 15 000; the budget of the 10 ms
# period at 168 MHz is 1.68 M cycles).
CORE_STEP_BOUND = 3_000
PERIOD_BOUND = 30_000


@pytest.fixture(scope="module")
def image(qemu_image):
    assert build_image() == qemu_image      # what `wmrtrack pil` builds is what the tests run
    return qemu_image


@pytest.mark.parametrize("name", ["paper", "paper-sensors"])
def test_whole_scenario_is_bit_exact_on_the_emulated_board(image, name, capsys):
    sc = load_scenario(name)
    r = pil(sc, elf=image)
    assert r.ok, "\n".join(r.lines())
    assert r.steps == sc.steps + (100 if name == "paper-sensors" else 0)
    running = [c for c in r.cycles if c]
    assert np.median(running) < CORE_STEP_BOUND and np.median([c for c in r.cycles_total if c]) < PERIOD_BOUND
    with capsys.disabled():
        print(f"\n  PIL {name}: " + "; ".join(r.lines()))


def test_the_instruction_counter_is_calibrated_against_a_loop_of_known_length(image):
    """The image times a loop of exactly 200,000 instructions at boot (subs + bne): TIM2
    at 1 GHz of virtual time under -icount shift=0 must read one count per instruction,
    plus the few instructions that read the counter. (The image once scaled the counts
    by 125/6, reporting every figure 20.8x too high; this test fails on that.)"""
    q = Qemu(image)
    link = q.connect()
    try:
        b = BoardController(link, timeout=5.0)
        b.hello()
        assert b.calibration is not None, "no calibration LOG from the image"
        n, counts = b.calibration
        assert n == 200_000
        assert n <= counts <= n + 16, f"{n} instructions read {counts} counts"
    finally:
        link.close()
        q.stop()


@pytest.fixture
def board(image):
    q = Qemu(image)
    link = q.connect()
    b = BoardController(link, timeout=5.0)
    b.hello()
    b.configure(load_scenario("paper"))
    yield b, link
    link.close()
    q.stop()


def frame(x=2.41):
    return {"x": np.float32(x), "y": np.float32(1.76), "theta": np.float32(0.0), "v": np.float32(0.0),
            "omega": np.float32(0.0)}


def test_corrupted_frame_is_dropped_and_the_next_one_served(board):
    """A SENSOR_FRAME with a flipped bit, immediately followed by a good one: the board
    answers only the good one (the CRC refused the other), and keeps running."""
    b, link = board
    assert b.start()[0]
    b.step(0, frame())
    fields = {f.name: 0 for f in codec.MESSAGES["SENSOR_FRAME"].fields}
    bad = bytearray(codec.encode("SENSOR_FRAME", {**fields, "k": 1, "measured_x": np.float32(2.41)}, 50))
    bad[10] ^= 0x40
    link.port.write(bytes(bad))
    out = b.step(2, frame())
    assert out["mode"][0] == Mode.RUN
    assert not [m for m in link.inbox if m.name == "STEP_RESULT" and m.values["k"] == 1]


def test_nonfinite_input_faults_with_the_same_code_as_sil(board):
    b, _ = board
    assert b.start()[0]
    b.step(0, frame())
    out = b.step(1, frame(x=float("nan")))
    assert out["mode"][0] == Mode.FAULT and out["fault"][0] == Fault.BAD_INPUT and out["tauL"][0] == 0.0


def test_a_frame_that_never_comes_trips_the_link_loss_failsafe(board):
    b, link = board
    assert b.start()[0]
    out = b.step(0, frame())
    assert out["mode"][0] == Mode.RUN
    t0 = time.monotonic()
    m = link.recv(30.0, match=lambda m: m.name == "FAULT")
    waited = time.monotonic() - t0
    assert m is not None and m.values["code"] == Fault.LINK_LOST
    # the PIL image's 2 s link timeout: the guest sleeps in WFI, where QEMU's emulated
    # time follows real time (-icount sleep=on), so the silence it measures is the wall
    # clock's (plus at most one 10 ms tick): the tick's scale checked against real time
    assert 1.9 < waited < 3.0, f"link loss after {waited:.2f} s of silence, expected 2 s"
    result = link.latest("STEP_RESULT")
    assert result is not None and result.values["fault"] == Fault.LINK_LOST and result.values["pwmL"] == 0


def test_the_virtual_board_runs_the_same_loop(tmp_path):
    port = free_port()
    srv = subprocess.Popen([str(WMRTRACK), "board", "--listen", f"tcp://127.0.0.1:{port}", "--once"],
                           stdout=subprocess.PIPE, text=True)
    try:
        assert "listening" in srv.stdout.readline()
        r = pil(load_scenario("paper-sensors"), steps=300, url=f"socket://127.0.0.1:{port}")
        assert r.ok, "\n".join(r.lines())
    finally:
        srv.terminate()
        srv.wait(10)

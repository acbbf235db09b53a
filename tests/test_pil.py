"""Processor-in-the-loop: the firmware image on QEMU's emulated STM32F405, bit for bit
against SIL and MIL-f32 over whole scenarios; its faults; its instruction counts; and
the host virtual board over TCP."""

import os
import re
import subprocess
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import WMRTRACK, RawFrames
from wmrtrack.analysis.compare import bits
from wmrtrack.golden.controller import ALL_FIELDS, Fault, Mode
from wmrtrack.boards.pil import BoardController, Qemu, _Trio, build_image, free_port, pil
from wmrtrack.proto import codec
from wmrtrack.proto.messages import MESSAGES
from wmrtrack.scenario import load_scenario, with_duration
from wmrtrack.harness.closed_loop import run

# Regression bounds, generous (about 1.5x; measured on `paper` with the calibrated
# counter on 2026-12-16: core step median 1 354 instructions (1 541 on paper-sensors),
# whole period from the poll that receives the frame to the STEP_DIGEST sent 5 205
# (8 639 with a whole STEP_RESULT; it was 1 651 and 24 129 before the folded checks,
# the table CRC, block COBS, the direct transmit and the digest); the budget of the
# 10 ms period at 168 MHz is 1.68 M cycles).
CORE_STEP_BOUND = 2_000
PERIOD_BOUND = 8_000


@pytest.fixture(scope="module")
def image(qemu_image):
    assert build_image() == qemu_image      # what `wmrtrack pil` builds is what the tests run
    return qemu_image


@pytest.mark.slow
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


def test_full_step_results_are_bit_exact_too(image):
    """The board sending every step's whole STEP_RESULT (`pil --full-results`): the
    comparison field by field with no digest in between."""
    sc = with_duration(load_scenario("paper"), 2.0)
    r = pil(sc, elf=image, results="full")
    assert r.ok and r.results == "full" and r.digested == r.fetched == 0, "\n".join(r.lines())
    assert r.steps == sc.steps


def _run_against_a_board_configured_off(image, results):
    """The host's models on `paper`, the board on `paper` with ktheta one float32 ulp
    higher (a board left with a stale parameter): the trio's first mismatch."""
    sc = with_duration(load_scenario("paper"), 0.5)
    off = replace(sc, controller=replace(sc.controller, ktheta=float(np.nextafter(
        np.float32(sc.controller.ktheta), np.float32(np.inf)))))
    q = Qemu(image)
    link = q.connect()
    try:
        b = BoardController(link, timeout=5.0, results=results)
        b.hello()
        b.streams()
        b.configure(off)
        trio = _Trio(sc, b)
        run(sc, "c", controller=trio)
        return trio
    finally:
        link.close(linger=False)
        q.stop()


def test_a_digest_that_differs_is_fetched_whole_and_reported_by_step_and_field_as_full_results_are(image):
    """A one-ulp difference in one gain: the digesting board's first differing
    STEP_DIGEST is fetched whole, and from there every step, so the mismatch named
    (step, field, both values) is exactly the one the full STEP_RESULTs give."""
    dig = _run_against_a_board_configured_off(image, "digest")
    full = _run_against_a_board_configured_off(image, "full")
    a, b = dig.mismatch(), full.mismatch()
    assert a is not None and str(a) == str(b), (a, b)
    assert dig.digested == a.step and dig.fetched == len(dig.rows["pil"]) - a.step > 0
    for f in ALL_FIELDS:                                   # the fetched steps are the board's own
        assert np.array_equal(bits(dig.rows["pil"][-1][f]), bits(full.rows["pil"][-1][f])), f


def test_the_instruction_counter_is_calibrated_against_a_loop_of_known_length(image):
    """The image times a loop of exactly 200,000 instructions at boot (subs + bne): with
    no DWT on QEMU the board counts with TIM2, at 1 GHz of virtual time under
    -icount shift=0, which must read one count per instruction,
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
        link.close(linger=False)
        q.stop()


def test_qemu_runs_every_thread_on_one_cpu_of_those_this_process_may_use(image, monkeypatch):
    """QEMU's main loop and vCPU hand each received byte to each other: on one CPU they do
    without waking an idle core (docs/firmware.md). Every thread QEMU started (read from
    /proc, as the kernel holds them) is on that one CPU, the last this process may use;
    where the process may use one CPU only there is nothing to choose and QEMU inherits it."""
    import wmrtrack.children as children
    allowed = sorted(os.sched_getaffinity(0))
    q = Qemu(image)
    link = q.connect()
    try:
        BoardController(link, timeout=5.0).hello()
        tasks = list(Path(f"/proc/{q.proc.pid}/task").iterdir())
        assert len(tasks) >= 2                               # the main loop and the vCPU at least
        cpus = {t.name: os.sched_getaffinity(int(t.name)) for t in tasks}
        want = {allowed[-1]} if len(allowed) >= 2 else set(allowed)
        assert all(c == want for c in cpus.values()), (cpus, allowed)
    finally:
        link.close(linger=False)
        q.stop()
    monkeypatch.setattr(children.os, "sched_getaffinity", lambda pid: {3})
    assert children.one_cpu() is None
    monkeypatch.setattr(children.os, "sched_getaffinity", lambda pid: {0, 5, 2})
    assert children.one_cpu() == 5


@pytest.fixture
def board(image):
    q = Qemu(image)
    link = q.connect()
    b = BoardController(link, timeout=5.0)
    b.hello()
    b.streams()
    b.configure(load_scenario("paper"))
    yield b, link
    link.close(linger=False)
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


def finite_torque(b):
    """RUN with both wheels at full duty: the standing robot far behind, tau_max 5 N m."""
    sc = load_scenario("paper")
    b.configure(replace(sc, controller=replace(sc.controller, tau_max=5.0)))
    assert b.start()[0]
    out = b.step(0, frame())
    assert (out["pwmL"][0], out["pwmR"][0]) == (8400, 8400)


LINE_RATE = 46_080              # bytes/s of the STM32F407's 460800-baud 8N1 host link


def flood(link, frames, rate=None):
    """Write SENSOR_FRAMEs k = 1.. and then SET_MODE stop (seq 7) from a thread, ``rate``
    bytes/s (None: as fast as the board takes them); returns the thread and a dict that
    gets the time the stop's last byte was written."""
    data = [codec.encode("SENSOR_FRAME", codec.values("SENSOR_FRAME", k=k, measured_x=np.float32(2.41),
                                                      measured_y=np.float32(1.76)), 1000 + k)
            for k in range(1, frames + 1)]
    when = {}

    def write():
        t0 = time.monotonic()
        sent = 0
        for d in data:
            link.port.write(d)
            sent += len(d)
            if rate is not None:
                time.sleep(max(0.0, t0 + sent / rate - time.monotonic()))
        link.port.write(codec.encode("SET_MODE", {"mode": 0}, 7))
        link.port.flush()
        when["stop"] = time.monotonic()
        when["bytes"] = sent

    t = threading.Thread(target=write, daemon=True)
    t.start()
    return t, when


def stop_behind(link, frames, rate=None):
    """A flood, then the stop: the ACK's time after the flood began and after the stop's
    last byte was written, the bytes ahead of the stop, and the RawFrames reader, which
    counted the message ids read before the ACK (the frame its poll stepped, after its commands, comes later)."""
    link.inbox.clear()
    raw = RawFrames(link)
    t0 = time.monotonic()
    t, when = flood(link, frames, rate)
    ack, t_ack = raw.first_of({MESSAGES["ACK"].id}, t0 + 60.0)
    t.join(5.0)
    assert ack is not None and ack.values["seq"] == 7, "the stop was never acknowledged"
    return t_ack - t0, t_ack - when["stop"], when["bytes"], raw


def stopped_and_nothing_lost(raw, frames, skipped_before=0):
    """The next HEARTBEAT: IDLE, the PWM at zero, no byte lost or frame refused, and
    every frame of the flood either stepped or skipped as superseded (the count since
    boot went up by the rest); returns that count."""
    hb, _ = raw.first_of({MESSAGES["HEARTBEAT"].id}, time.monotonic() + 2.0)
    assert hb is not None and hb.values["mode"] == Mode.IDLE and (hb.values["pwm_L"], hb.values["pwm_R"]) == (0, 0)
    assert hb.values["rx_dropped"] == 0 and hb.values["rx_refused"] == 0
    stepped = raw.seen[MESSAGES["STEP_RESULT"].id]
    skipped = hb.values["frames_skipped"] - skipped_before
    assert stepped + skipped == frames, (stepped, skipped, frames)
    return hb.values["frames_skipped"]


def test_a_stop_behind_an_unpaced_burst_is_acknowledged_and_nothing_lost(board):
    """1000 SENSOR_FRAMEs written at once, then a stop. QEMU emulates no baud rate: its
    USART takes a byte when the guest has read the last one, so the host is
    back-pressured and the board cannot be drowned; the stop waits behind the bytes
    ahead of it in the emulated UART (the board cannot see what it has not received),
    so the time to its ACK is the emulated line's throughput, reported (the virtual
    board's test takes 5000: there the board, not the line, is what is flooded). The
    stop is acknowledged, the PWM is zero, every frame was stepped or skipped as
    superseded, and no byte was lost or frame refused."""
    b, link = board
    finite_torque(b)
    total, _, n, raw = stop_behind(link, 1000)
    print(f"\n  QEMU, stop behind 1000 frames ({n} B): ACK after {total:.2f} s; the emulated UART carried "
          f"{n / total / 1e3:.1f} kB/s of frames ({n / total / LINE_RATE:.2f}x the 460800-baud line) and "
          f"{raw.seen[MESSAGES['STEP_RESULT'].id]} STEP_RESULTs of 198 B back")
    stopped_and_nothing_lost(raw, 1000)


def test_a_stop_in_a_sustained_flood_is_acknowledged_within_100_ms(board):
    """SENSOR_FRAMEs for 2 s at half of what the emulated UART carries (measured here by a
    burst first: QEMU's byte-at-a-time USART is slower than the real 460800-baud link on
    this machine), then a stop: the board keeps up, so the stop is acknowledged within
    100 ms of being sent and the PWM is zero."""
    b, link = board
    finite_torque(b)
    total, _, n, raw = stop_behind(link, 300)
    capacity = n / total
    skipped = stopped_and_nothing_lost(raw, 300)
    assert b.start()[0]
    frames = int(2.0 * capacity / 2 / 65)
    _, latency, n, raw = stop_behind(link, frames, rate=capacity / 2)
    print(f"\n  QEMU, stop after 2 s of frames at {capacity / 2e3:.1f} kB/s ({n} B): "
          f"ACK {1000 * latency:.1f} ms after it was sent")
    assert latency < 0.1
    stopped_and_nothing_lost(raw, frames, skipped)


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


@pytest.mark.slow
def test_the_profile_counts_the_known_loop_and_agrees_with_the_firmware_count(image, tmp_path):
    """`pil --profile`: QEMU's execution trace attributed to the ELF's functions counts
    the image's boot-time loop at its known length, and each wmr_step call a little
    below the firmware's own count of the step (which also holds the PWM write and the
    counter reads around it)."""
    sc = load_scenario("paper")
    from wmrtrack.scenario import with_duration
    r = pil(with_duration(sc, 0.3), elf=image, profile=tmp_path / "profile.csv")
    assert r.ok, "\n".join(r.lines())
    p = r.profile
    assert 200_000 <= p.calibration <= 200_016, p.calibration
    trace, own = np.median(p.step_calls), np.median([c for c in r.cycles if c])
    assert 0 < own - trace < 120, (own, trace)
    assert p.periods == r.steps - 1
    per_period = sum(p.window.values()) / p.periods
    assert per_period > np.median([c for c in r.cycles_total if c])     # the trace sees the receive interrupts too
    rows = (tmp_path / "profile.csv").read_text().splitlines()
    assert rows[0] == "function,self_per_period,inclusive_per_period,self_total"
    by_name = {r.split(",")[0]: r.split(",") for r in rows[1:]}
    assert abs(sum(float(v[1]) for v in by_name.values()) - per_period) < 1
    assert float(by_name["wmr_step"][2]) == pytest.approx(np.mean(p.step_calls[1:]), rel=0.02)
    # per source line: the window's instructions, function by function, are the functions'
    # own (the line table splits them, it adds and loses none); wmr_step's come from
    # itself and from functions the compiler inlined into it, each defined in the source
    # file its lines are in
    from collections import Counter
    from wmrtrack.boards.profiling import lines_csv
    per_fn = Counter()
    for fn, _, _, _, c in p.source:
        per_fn[fn] += c
    assert per_fn == +p.window
    lines = lines_csv(tmp_path / "profile.csv").read_text().splitlines()
    assert lines[0] == "function,source_function,file,line,per_period"
    step_rows = [r.split(",") for r in lines[1:] if r.startswith("wmr_step,")]
    assert abs(sum(float(r[4]) for r in step_rows) - float(by_name["wmr_step"][1])) < 0.5
    sources = {r[1] for r in step_rows}
    assert "wmr_step" in sources and len(sources) > 5, sources     # wmr.c's static functions, inlined
    repo = Path(__file__).resolve().parent.parent
    for fn, src, file, line, c in p.source:
        if fn == "wmr_step":
            text = next(repo.glob(f"firmware/**/{file}")).read_text()
            assert re.search(rf"\b{src}\(", text) and 0 < line <= text.count("\n") + 1, (src, file, line)

"""The image users flash, on the virtual HIL (host/wmrtrack/hil): booted with every
peripheral modelled, run in sensors mode in closed loop with the plant and held bit for
bit to the C core fed what the models gave it, held to QEMU in frames mode, and made to
fail at the register level, each fault ending as the firmware documents with the motors'
PWM at zero as the TIM1 model and the GPIO pins show it (not as the image reports it).

`make hil-long` runs the closed-loop checks at the scenarios' full duration."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from conftest import WMRTRACK

pytestmark = pytest.mark.hil

CORE_CYCLES_PER_PERIOD = 1_680_000

#: `make hil-long` sets it: the scenarios' own durations instead of these
FULL = os.environ.get("WMRTRACK_HIL_FULL") == "1"


def _scenario(name, duration):
    from wmrtrack.scenario import load_scenario, with_duration
    sc = load_scenario(name)
    return sc if FULL else with_duration(sc, duration)


def _after_start(n, fn):
    """A configure_machine that calls fn(machine, robot) once, n periods after the start."""
    def conf(machine, robot):
        tick = robot.tick

        def wrapped(now):
            tick(now)
            if robot.started_at is not None and robot.ticks == robot.started_at + n:
                fn(machine, robot)
        machine.cpu.scs.systick.listeners[machine.cpu.scs.systick.listeners.index(tick)] = wrapped
    return conf


def _instructions_of(machine, function: str) -> int:
    """How many instructions ``function`` runs straight through (it has no branch but
    its return): its Thumb instructions, 2 or 4 bytes each."""
    start = machine.image.symbols[function] & ~1
    size = next(s for a, s, n in machine.image.functions if n == function)
    code, at, n = machine.cpu.flash, start - 0x0800_0000, 0
    while at < start - 0x0800_0000 + size:
        hw = code[at] | code[at + 1] << 8
        at += 4 if hw >> 11 >= 0x1D else 2
        n += 1
        if hw == 0x4770:                                    # bx lr: the literal pool follows
            break
    return n


def _boot(sc, image, conf=None, key=None):
    """A machine with the scenario's robot, booted far enough to have sent HELLO; and its Link."""
    from wmrtrack.hil.port import HilPort
    from wmrtrack.hil.session import Robot, machine_for
    from wmrtrack.proto.link import Link
    machine = machine_for(sc, image, key)
    robot = Robot(sc, machine, sc.seed)
    if conf is not None:
        conf(machine, robot)
    link = Link("hil", port=HilPort(machine), timeout=0.01, ack_timeout=0.5, key=key)
    return machine, robot, link


def _hello(link):
    m = link.hello(attempts=3, wait=0.5, boot_wait=0.5)
    assert m is not None, "no HELLO"
    return m.values


def _outputs_zero_from(result, step):
    """What the motor drivers got (read from TIM1 and the pins) from the period after
    ``step`` (the image's k) on: every duty 0."""
    first = step - result.started_at
    assert first < len(result.duties), "the run ended before the fault's period did"
    got = result.duties[first:]
    assert all(d == (0.0, 0.0) for d in got), f"PWM not at zero after the fault: {got[:5]}"
    assert result.machine.wheel_duties() == (0.0, 0.0)


# ---- boot and closed loop ------------------------------------------------------------------------------

def test_the_image_boots_with_every_peripheral_answering_and_its_instrument_calibrated(firmware_image):
    from wmrtrack.boards.pil import BoardController
    sc = _scenario("field", 1)
    machine, robot, link = _boot(sc, firmware_image)
    b = BoardController(link, timeout=2.0)
    h = b.hello().values
    assert h["missing"] == 0, "a peripheral the board looks for at boot is not answering on the HIL"
    assert h["reset_cause"] == 0                  # power-on (RCC_CSR's POR flags)
    assert h["fault_exception"] == 0
    n, counts = b.calibration
    # one instruction = one count, as on QEMU (test_pil.py holds QEMU to the same line): the
    # loop's 200000 and the 9 instructions between the two reads of the counter
    assert (n, counts) == (200_000, 200_009)
    assert machine.mpu.sample_rate_hz() == 100.0   # SMPLRT_DIV 9 at 1 kHz (DLPF on)
    assert machine.i2c.scl_hz() == pytest.approx(400e3)
    assert machine.link.baud() == pytest.approx(460800, rel=0.005)
    assert machine.uwb_uart.baud() == pytest.approx(115200, rel=0.005)


def test_ctrl_c_landing_inside_a_register_callback_stops_the_run_at_once(firmware_image):
    """SIGINT while a model answers an MMIO read (TIM3's, the left encoder's count the
    image reads every period, a model in Python): the run stops within a few
    instructions with KeyboardInterrupt, the default handler is back, and the machine
    runs on when asked to."""
    import signal
    sc = _scenario("field", 1)
    machine, robot, link = _boot(sc, firmware_image)
    read, sent = machine.tim3.read, []

    def read_and_interrupt(offset):
        if not sent:
            sent.append(machine.cpu.now)
            os.kill(os.getpid(), signal.SIGINT)
        return read(offset)
    machine.tim3.read = read_and_interrupt
    with pytest.raises(KeyboardInterrupt):
        machine.run_for(1.0)
    assert sent and machine.cpu.now - sent[0] < 100, (sent, machine.cpu.now)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    machine.tim3.read = read
    machine.run_for(0.01)                                      # and the machine runs on afterwards


def test_the_gyro_burst_is_read_natively_without_a_register_access_reaching_python(firmware_image):
    """I2C1 and the MPU-9150 are native (host/csrc/hil_i2c.c): once booted, a second of
    periods reads the 14-byte burst every period with no I2C access reaching the host's
    model, and the accesses that reach Python at all are a few a period (the timers, a
    GPIO, the watchdog), not the burst's hundred and more."""
    sc = _scenario("field", 1)
    machine, robot, link = _boot(sc, firmware_image)
    _hello(link)
    calls = []
    read, write = machine.i2c.read, machine.i2c.write
    machine.i2c.read = lambda offset: calls.append(offset) or read(offset)
    machine.i2c.write = lambda offset, value, mask: calls.append(offset) or write(offset, value, mask)
    bursts, accesses, t0 = machine.mpu.bursts, machine.cpu.c.host_accesses, machine.cpu.now
    machine.run_for(1.0)
    periods = (machine.cpu.now - t0) / CORE_CYCLES_PER_PERIOD
    assert machine.mpu.bursts - bursts >= periods - 2, (machine.mpu.bursts - bursts, periods)
    assert calls == []
    assert (machine.cpu.c.host_accesses - accesses) / periods < 20


def _entries_per_period(firmware_image, monkeypatch, functions, **machine_options):
    """A 1 s `field` run on the HIL, and how many times a period each of ``functions``
    was entered (a hook on its first instruction)."""
    from unicorn import UC_HOOK_CODE

    from wmrtrack.hil import cpu as cpu_module
    from wmrtrack.hil.session import run_hil
    counts = {name: [] for name in functions}
    made = cpu_module.Cpu.__init__

    def counting(self, image, bus):
        made(self, image, bus)
        for name, at in counts.items():
            a = image.symbols[name] & ~1
            self.uc.hook_add(UC_HOOK_CODE, lambda uc, address, size, u, at=at: at.append(1), begin=a, end=a)
    monkeypatch.setattr(cpu_module.Cpu, "__init__", counting)
    r = run_hil(_scenario("field", 1), firmware_image, machine_options=machine_options)
    assert r.ok, (r.replay, r.fault)
    periods = r.simulated / 0.01
    return {name: len(c) / periods for name, c in counts.items()}


def test_a_byte_sent_wakes_the_core_but_not_the_main_loop(firmware_image, monkeypatch):
    """board_idle sleeps until a byte from the host or the tick (firmware/boards/board.h):
    the host link's transmit interrupt, one a byte where the chip has no DMA for it (QEMU;
    here a machine whose DMA2 reads 0), wakes the core and is handled, and the core sleeps
    again without a pass of the main loop. In a run with a STEP_DIGEST every period: dozens
    of USART1 interrupts a period, and the main loop only for the tick and the host's
    bytes (9 a period, against 40 interrupts, measured), where it ran at least once per
    interrupt before."""
    n = _entries_per_period(firmware_image, monkeypatch, ("usart1_irq_handler", "wmr_app_run_once"), dma=False)
    interrupts, loops = n["usart1_irq_handler"], n["wmr_app_run_once"]
    assert interrupts > 20, interrupts
    assert loops * 3 < interrupts, (loops, interrupts)


def test_the_link_is_sent_by_dma_one_interrupt_a_frame_not_one_a_byte(firmware_image, monkeypatch):
    """Where DMA2 answers, the image sends the host link's ring by DMA2 stream 7
    (USART1_TX, RM0090 table 43): about one transfer-complete interrupt a frame (the
    STEP_DIGEST each period, more when the ring wraps or frames queue behind a running
    transfer), USART1's own interrupt only for received bytes, and the run bit-exact."""
    n = _entries_per_period(firmware_image, monkeypatch, ("usart1_irq_handler", "dma2_stream7_irq_handler"))
    assert 0.9 < n["dma2_stream7_irq_handler"] < 3, n
    assert n["usart1_irq_handler"] < 5, n


def test_an_error_inside_a_register_model_is_raised_out_of_the_run_not_lost_in_the_callback(firmware_image):
    """The MMIO callbacks are native (host/csrc/hil_cpu.c) and call the models through cffi:
    a model's own exception is kept, the core stopped before its next instruction, and the
    exception raised from Cpu.run."""
    sc = _scenario("field", 1)
    machine, robot, link = _boot(sc, firmware_image)

    def broken(offset):
        raise ZeroDivisionError(f"a model's bug at offset {offset:#x}")
    machine.tim3.read = broken
    with pytest.raises(ZeroDivisionError, match="a model's bug at offset 0x"):
        machine.run_for(1.0)
    assert machine.cpu.now < CORE_CYCLES_PER_PERIOD * 100


def test_a_second_board_is_one_folder_and_the_hil_wires_the_pins_its_table_names(firmware_image, tmp_path):
    """A board of the family with other pins: a copy of firmware/boards/stm32f407 whose
    board_pins.h moves a direction pin, the host link (USART1 to PB6/PB7) and the right
    encoder (TIM4 to PD12/PD13), built with `make firmware BOARD_DIR=...`. On the HIL
    wired from that table it boots with nothing missing and runs bit for bit; the same
    image in the robot's wiring does not even reach the host (its link is on other pins)."""
    import re
    import shutil
    from pathlib import Path

    from conftest import make
    from wmrtrack.hil.machine import board_wiring
    from wmrtrack.hil.session import run_hil
    repo = Path(__file__).resolve().parent.parent
    board = tmp_path / "boards" / "moved"
    shutil.copytree(repo / "firmware/boards/stm32f407", board)
    pins = (board / "board_pins.h").read_text()
    moved = {"NAME": '"moved-pins"', "DIR_L": "PIN('E', 13)", "LINK_TX": "PIN('B', 6)", "LINK_RX": "PIN('B', 7)",
             "ENC_R_A": "PIN('D', 12)", "ENC_R_B": "PIN('D', 13)"}
    for name, value in moved.items():
        pins, n = re.subn(rf"(#define BOARD_{name}\s+)\S+(?: \d+\))?", lambda m: m.group(1) + value, pins)
        assert n == 1, name
    (board / "board_pins.h").write_text(pins)
    out = make("firmware", f"BOARD_DIR={board}", f"BUILD={tmp_path / 'build'}")
    assert "warning" not in out.lower(), out
    image = tmp_path / "build" / "firmware" / "wmrtrack.elf"
    assert image.read_bytes() != firmware_image.read_bytes()
    wiring = board_wiring("moved", boards=tmp_path / "boards")
    assert (wiring.dir_L, wiring.link, wiring.enc_R) == (("E", 13), (("B", 6), ("B", 7)), (("D", 12), ("D", 13)))

    sc = _scenario("field", 2.0)
    r = run_hil(sc, image, machine_options={"wiring": wiring})
    assert r.fault is None and r.replay.ok, r.lines()
    assert r.hello["board"] == "moved-pins" and r.hello["missing"] == 0
    c = r.columns
    assert np.any(c["dutyL"] < -0.01) or np.any(c["dutyL"] > 0.01)

    machine, robot, link = _boot(sc, image)                  # the robot's pins: PA9/PA10 for the link
    assert link.hello(attempts=2, wait=0.5, boot_wait=0.5) is None
    assert not machine.link.pins_routed()


@pytest.mark.parametrize("name, duration", [("paper-sensors-pwm", 4.0), ("field", 4.0)])
def test_closed_loop_in_sensors_mode_is_bit_exact_with_the_c_core_fed_the_models_frames(firmware_image, name,
                                                                                         duration):
    from wmrtrack.hil.session import run_hil
    sc = _scenario(name, duration)
    r = run_hil(sc, firmware_image)
    assert r.fault is None, r.lines()
    assert r.replay.ok, r.replay
    # every period from the configuration on: the standstill while the gyro calibrates, and the run
    assert r.replay.by_digest == r.replay.steps >= sc.steps + sc.controller.frontend.gyro_calib_samples
    assert r.steps == sc.steps
    # the estimate of the cycles a period costs: more than its instructions (loads, taken
    # branches, VDIV and VSQRT cost more than one), and far from the 1.68 M of the period
    n, est = r.period_cost
    assert n < est < 3 * n < CORE_CYCLES_PER_PERIOD // 20, (n, est)
    c = r.columns
    # the robot followed the circle: the late position error is a few centimetres
    late = c["t"] > min(3.0, sc.duration / 2)
    err = np.hypot(c["x"] - c["xr"], c["y"] - c["yr"])[late]
    assert np.all(np.isfinite(err)) and err.max() < 0.5, err.max()
    assert np.any(np.abs(c["dutyL"]) > 0.05)


def test_the_hil_command_prints_the_verdict_and_metrics_and_writes_a_capture_that_replays(firmware_image, tmp_path):
    out, cap = tmp_path / "run.csv", tmp_path / "run.cap"
    p = subprocess.run([WMRTRACK, "hil", "--scenario", "paper-sensors-pwm", "--duration", "2", "--out", out,
                        "--capture", cap, "--image", firmware_image], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "HIL == SIL bit-exact" in p.stdout and "xe RMS" in p.stdout
    assert out.exists() and cap.exists()
    p = subprocess.run([WMRTRACK, "replay", cap], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "replay bit-exact" in p.stdout, p.stdout + p.stderr
    p = subprocess.run([WMRTRACK, "metrics", out], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize("args, why", [
    (["--scenario", "paper"], "raw sensors"),
    (["--scenario", "paper-sensors"], "tau_max"),
    (["--scenario", "field", "--image", "/etc/hostname"], "not an ELF"),
    (["--scenario", "field", "--image", "/nonexistent.elf"], "does not exist"),
])
def test_the_hil_refuses_what_it_cannot_run_in_one_line(args, why):
    p = subprocess.run([WMRTRACK, "hil", *args], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert why in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_an_access_no_model_covers_stops_the_machine_naming_address_instruction_and_function(firmware_image):
    from wmrtrack.hil.bus import MachineStop
    sc = _scenario("field", 1)

    def no_watchdog(machine, robot):
        del machine.bus.blocks[0x4000_3000]            # IWDG
    machine, _, link = _boot(sc, firmware_image, no_watchdog)
    with pytest.raises(MachineStop) as exc:
        machine.run_for(0.1)
    text = str(exc.value)
    assert "0x40003000" in text and "pc 0x08" in text and "board_init" in text, text


# ---- the same image, frames mode: held to QEMU -----------------------------------------------------------

@pytest.mark.qemu
def test_frames_mode_on_the_hil_agrees_with_qemu_digest_for_digest_and_instruction_for_instruction(qemu_image):
    """The same image in frames mode on both engines: every digest equal, and the core
    step's instruction count equal wherever no interrupt landed inside the step on the
    HIL (its UARTs keep a real UART's timing, QEMU's send at once, so a tick or a UART
    interrupt lands in different steps); where one did, the HIL's count is QEMU's plus
    that handler's instructions."""
    from unicorn import UC_HOOK_CODE

    from wmrtrack.boards.pil import BoardController, Qemu, _Trio
    from wmrtrack.harness.closed_loop import run
    from wmrtrack.scenario import load_scenario, with_duration
    results = {}
    for name in ("paper", "field"):
        sc = with_duration(load_scenario(name), 3.0)

        def pil_on(link):
            board = BoardController(link, timeout=5.0, results="digest")
            board.hello()
            board.streams()
            board.configure(sc)
            trio = _Trio(sc, board)
            run(sc, "c", controller=trio)
            return trio, board

        q = Qemu(qemu_image)
        try:
            with q.connect() as qlink:
                q_trio, q_board = pil_on(qlink)
        finally:
            q.stop()
        machine, _, hlink = _boot(sc, qemu_image)
        steps_at, entries = [], []
        step = machine.image.symbols["step"] & ~1
        machine.cpu.uc.hook_add(UC_HOOK_CODE, lambda uc, a, size, u: steps_at.append(machine.cpu.now),
                                begin=step, end=step)
        # every exception entry, wherever the core takes it (most inside the emulation):
        # the first instruction of each handler the vector table names
        import struct
        vectors = struct.unpack("<98I", bytes(machine.cpu.flash[:4 * 98]))
        for handler in {v & ~1 for v in vectors[2:] if v}:
            machine.cpu.uc.hook_add(UC_HOOK_CODE, lambda uc, a, size, u: entries.append(machine.cpu.now),
                                    begin=handler, end=handler)
        with hlink:
            h_trio, h_board = pil_on(hlink)
        assert q_trio.mismatch() is None and h_trio.mismatch() is None
        from wmrtrack.harness.closed_loop import calibration_steps
        assert q_trio.digested == h_trio.digested == sc.steps + calibration_steps(sc)
        assert h_board.calibration == q_board.calibration
        q_cycles, h_cycles = q_board.cycles, h_board.cycles
        assert len(q_cycles) == len(h_cycles) == len(steps_at[-len(h_cycles):])
        starts = steps_at[-len(h_cycles):]
        tick_handler = _instructions_of(machine, "systick_handler")
        equal = 0
        for j, (qc, hc, t0) in enumerate(zip(q_cycles, h_cycles, starts)):
            # the step's first counter read is its 8th instruction (stmdb, mov, sub, bl into
            # board_cycles: ldr, ldr, cbz, ldr, and the read), its window hc long from there
            interrupted = any(t0 + 8 < t < t0 + 8 + hc for t in entries)
            if not interrupted:
                # equal, or QEMU took its tick inside this step (in frames mode the only
                # interrupt it takes then: its UART sends at once, and the host waits)
                assert hc == qc or qc - hc == tick_handler, \
                    f"{name} step {j}: HIL {hc} instructions, QEMU {qc}, no interrupt in it on the HIL"
                equal += hc == qc
        results[name] = equal / len(h_cycles)
    assert min(results.values()) > 0.9, results


# ---- faults at the register level --------------------------------------------------------------------------

def _faulted(firmware_image, name, conf, duration=4.0):
    from wmrtrack.hil.session import run_hil
    r = run_hil(_scenario(name, duration), firmware_image, configure_machine=conf)
    assert r.replay.ok, r.replay                     # up to and through the fault, bit for bit
    return r


def test_the_imu_gone_nacks_and_the_robot_stops_with_stale_imu(firmware_image):
    def gone(machine, robot):
        machine.mpu.is_present = False
    r = _faulted(firmware_image, "paper-sensors-pwm", _after_start(50, gone))
    assert r.fault == "stale_imu", r.lines()
    _outputs_zero_from(r, r.fault_step)


def test_sda_held_low_at_boot_is_released_by_the_bus_recovery(firmware_image):
    def stuck(machine, robot):
        machine.i2c_bus.sda_held, machine.i2c_bus.sda_release_clocks = True, 5
    machine, _, link = _boot(_scenario("field", 1), firmware_image, stuck)
    assert _hello(link)["missing"] == 0
    assert machine.i2c_bus.scl_pulses == 5 and not machine.i2c_bus.sda_held


def test_sda_held_low_for_good_leaves_the_imu_missing_and_a_start_refused(firmware_image):
    from wmrtrack.boards.operate import BoardError
    from wmrtrack.hil.session import run_hil

    def stuck(machine, robot):
        machine.i2c_bus.sda_held, machine.i2c_bus.sda_release_clocks = True, 10 ** 9
    with pytest.raises(BoardError, match="MPU-9150"):
        run_hil(_scenario("field", 1), firmware_image, configure_machine=stuck)


def test_an_encoder_frozen_while_its_wheel_is_driven_ends_in_stale_encoder(firmware_image):
    def cut(machine, robot):
        machine.enc_L.freeze()
    r = _faulted(firmware_image, "paper-sensors-pwm", _after_start(30, cut))
    assert r.fault == "stale_encoder", r.lines()
    _outputs_zero_from(r, r.fault_step)


@pytest.mark.parametrize("wiring", [1, -1])
def test_an_encoder_wired_backwards_reads_backwards_as_the_first_run_checklist_says(firmware_image, wiring):
    """docs/hardware.md, first run: turn the left wheel forward by hand; v must go
    positive and omega negative; wired the wrong way round, both signs flip."""
    from wmrtrack.boards.operate import configure, set_streams
    sc = _scenario("field", 1)
    hand = {"angle": 0.0}

    def by_hand(machine, robot):
        machine.enc_L.sign *= wiring
        tick = robot.tick

        def turned(now):
            tick(now)
            hand["angle"] += 0.02                      # 2 rad/s forward
            machine.enc_L.angle = hand["angle"]
        machine.cpu.scs.systick.listeners[0] = turned
    machine, robot, link = _boot(sc, firmware_image, by_hand)
    _hello(link)
    set_streams(link, "sensors", "full", 0, 20, 500)
    configure(link, sc)
    results = []
    while len(results) < 30:
        m = link.recv(0.05, match=lambda m: m.name == "STEP_RESULT")
        if m is not None:
            results.append(m.values)
    v = np.array([r["meas_v"] for r in results[5:]])
    omega = np.array([r["meas_omega"] for r in results[5:]])
    assert np.all(np.sign(v) == wiring) and np.all(np.sign(omega) == -wiring), (v, omega)


@pytest.mark.parametrize("how", ["silent", "garbage"])
def test_the_uwb_module_silent_or_sending_garbage_ends_in_stale_uwb(firmware_image, how):
    def broken(machine, robot):
        if how == "silent":
            machine.uwb.silent = True
        else:
            machine.uwb.garbage = 81
    r = _faulted(firmware_image, "field-raw", _after_start(20, broken))
    assert r.fault == "stale_uwb", r.lines()
    _outputs_zero_from(r, r.fault_step)


def test_a_flood_on_the_host_link_costs_what_the_image_reports_and_a_hello_behind_it_is_answered(firmware_image):
    machine, _, link = _boot(_scenario("field", 1), firmware_image)
    _hello(link)
    rng = np.random.default_rng(3)
    flood = bytes(rng.integers(1, 256, 30_000, dtype=np.uint8))       # no frame delimiter: one long garbage span
    link.port.write(flood + b"\x00")
    h = link.hello(attempts=5, wait=1.0)
    assert h is not None, "no HELLO after the flood"
    beat = link.recv(1.0, match=lambda m: m.name == "HEARTBEAT")
    assert beat is not None
    # the overruns the USART model flagged are what the image counts (RX lost in HEARTBEAT)
    assert beat.values["rx_dropped"] == machine.link.overrun_events


def _patched_on_reset(machine, address, original):
    """Restore the flash at the first reset (the fault injected once)."""
    done = {"n": 0}

    def restore():
        if not done["n"]:
            machine.patch(address, original)
        done["n"] += 1
    machine.cpu.on_reset.append(restore)


def test_a_main_loop_that_hangs_is_reset_by_the_watchdog_and_says_so_in_the_next_hello(firmware_image):
    sc = _scenario("paper-sensors-pwm", 1)
    machine, robot, link = _boot(sc, firmware_image)
    _hello(link)
    address = machine.image.symbols["wmr_app_run_once"] & ~1
    original = machine.patch(address, b"\xfe\xe7")          # b .
    _patched_on_reset(machine, address, original)
    hung_at = machine.cpu.seconds()
    link.inbox.clear()
    h = link.recv(2.0, match=lambda m: m.name == "HELLO")
    assert h is not None, "no HELLO after the hang"
    assert h.values["reset_cause"] & 0x7F == 1              # watchdog
    (when, flags), = machine.resets
    assert flags & 1 << 29                                  # RCC_CSR IWDGRSTF
    assert 0.09 < when - hung_at < 0.12                     # (RLR + 1) x 64 / 32 kHz = 102 ms
    assert machine.wheel_duties() == (0.0, 0.0)


def test_a_hardfault_turns_the_outputs_off_and_its_record_is_in_the_next_hello(firmware_image):
    sc = _scenario("paper-sensors-pwm", 1)
    seen = {}

    def watch(machine, robot):
        def at_reset():
            seen["duties"] = machine.wheel_duties()         # before the peripherals reset
            seen["cfsr"] = machine.cpu.scs.cfsr
        machine.cpu.on_reset.insert(0, at_reset)
    machine, robot, link = _boot(sc, firmware_image, watch)
    _hello(link)
    address = machine.image.symbols["board_encoders_read"] & ~1
    original = machine.patch(address, b"\x00\xde")          # udf #0
    _patched_on_reset(machine, address, original)
    link.inbox.clear()
    h = link.recv(2.0, match=lambda m: m.name == "HELLO")
    assert h is not None
    assert h.values["fault_exception"] == 3 and h.values["fault_pc"] == address
    assert h.values["reset_cause"] & 0x7F == 2              # software (the handler's SYSRESETREQ)
    assert seen["duties"] == (0.0, 0.0)                     # board_outputs_off ran before the reset
    assert seen["cfsr"] & 1 << 16                           # UNDEFINSTR, escalated (HFSR.FORCED)


def test_a_brown_out_reset_is_reported_as_such(firmware_image):
    machine, _, link = _boot(_scenario("field", 1), firmware_image)
    _hello(link)
    machine.cpu.reset_request = 1 << 25 | 1 << 26           # RCC_CSR BORRSTF, PINRSTF
    link.inbox.clear()
    h = link.recv(2.0, match=lambda m: m.name == "HELLO")
    assert h is not None and h.values["reset_cause"] & 0x7F == 4


def test_an_image_that_never_enables_the_fpu_faults_on_its_first_vfp_instruction(firmware_image):
    """SCB CPACR (ARMv7-M B3.2.20): with CP10/CP11 off a floating-point instruction is a
    NOCP UsageFault, escalated to HardFault: the startup's write is what makes it run."""
    machine, _, link = _boot(_scenario("field", 1), firmware_image)
    # the startup's `str` of SCB_CPACR: find it as the store right after the literal 0xE000ED88 is loaded
    from elftools.elf.elffile import ELFFile
    with open(firmware_image, "rb") as fh:
        elf = ELFFile(fh)
        sym = elf.get_section_by_name(".symtab").get_symbol_by_name("reset_handler")[0]
        start, size = sym["st_value"] & ~1, sym["st_size"]
    code = bytes(machine.cpu.flash[start - 0x0800_0000:start - 0x0800_0000 + size])
    # ldr.w r3, [r2, #0xd88]; orr; str.w r3, [r2, #0xd88]: the store's encoding f8c2 3d88
    at = code.find(bytes.fromhex("c2f8883d"))
    assert at >= 0, "the CPACR store was not found in reset_handler"
    machine.patch(start + at, b"\x00\xbf\x00\xbf")          # two NOPs: the FPU stays off
    seen = []
    machine.cpu.on_reset.insert(0, lambda: seen.append((machine.cpu.scs.cfsr, machine.cpu.scs.hfsr)))
    machine.run_for(0.01)
    assert seen, "no fault, no reset"
    cfsr, hfsr = seen[0]
    assert cfsr & 1 << 19 and hfsr & 1 << 30                # NOCP, escalated (FORCED)


def test_a_crystal_that_does_not_start_runs_the_pll_from_the_hsi_and_hello_says_so(firmware_image):
    from wmrtrack.hil.session import run_hil
    r = run_hil(_scenario("field", 1.5), firmware_image, machine_options={"hse_starts": False})
    assert r.hello["reset_cause"] & 0x80                    # running on a fallback clock
    assert r.machine.rcc.sysclk_hz() == 168e6               # PLL from the 16 MHz HSI
    assert r.replay.ok and r.fault is None, r.lines()


def test_a_pll_that_never_locks_is_a_core_clock_the_hil_does_not_run_and_it_says_so(firmware_image):
    from wmrtrack.hil.bus import MachineStop
    sc = _scenario("field", 1)
    from wmrtrack.hil.session import Robot, machine_for
    machine = machine_for(sc, firmware_image, pll_locks=False)
    Robot(sc, machine, sc.seed)
    with pytest.raises(MachineStop, match="SysTick with the core at 16 MHz"):
        machine.run_for(0.1)                                # still on the HSI, as the firmware now knows


@pytest.mark.parametrize("launcher", [False, True], ids=["alone", "with-a-launch-nonce"])
def test_an_rng_with_a_seed_error_is_reported_missing_and_signed_mode_needs_a_launch_nonce(firmware_image,
                                                                                         launcher):
    """RNG_SR SECS (RM0090 24.3.2): no word. The session then comes from the fallback,
    which may repeat across boots: with a key the board refuses signed mode, naming why,
    unless a launcher wrote a nonce into no-init RAM before the core started (as QEMU's
    loader does for `board --qemu`); either way HELLO is answered and names the RNG."""
    import struct

    from wmrtrack.boards.pil import LAUNCH_NONCE_ADDRESS, LAUNCH_NONCE_MAGIC
    from wmrtrack.proto.link import LinkError
    key = bytes(range(32))

    def broken(machine, robot):
        machine.rng.seed_error = True
        if launcher:
            machine.cpu.uc.mem_write(LAUNCH_NONCE_ADDRESS, struct.pack("<II", LAUNCH_NONCE_MAGIC, 0x1234_5678))
    machine, _, link = _boot(_scenario("field", 1), firmware_image, broken, key=key)
    h = _hello(link)
    assert h["missing"] == 32                               # rng: only that
    assert h["session"] != 0
    if launcher:
        assert link.command("SET_MODE", mode=0).name == "ACK"
    else:
        with pytest.raises(LinkError, match="no fresh session"):
            link.command("SET_MODE", mode=0)


def test_a_provisioned_key_signs_the_whole_run_bit_for_bit(firmware_image):
    from wmrtrack.hil.session import run_hil
    key = bytes(range(32))
    r = run_hil(_scenario("field", 1.5), firmware_image, key=key)
    assert r.replay.ok and r.fault is None, r.lines()


def test_a_uwb_report_that_names_too_few_anchors_is_malformed_and_ends_in_stale_uwb(firmware_image):
    def two(machine, robot):
        machine.uwb.anchors_heard = 2
    r = _faulted(firmware_image, "field-raw", _after_start(20, two))
    assert r.fault == "stale_uwb", r.lines()
    _outputs_zero_from(r, r.fault_step)


def test_a_main_loop_stalled_behind_a_flood_overruns_the_uart_and_counts_exactly_what_was_lost(firmware_image):
    """The link's ring (1024 bytes) fills while the main loop is stalled for 40 ms (a
    fault injected into its loop), the receive interrupt is masked, the UART overruns;
    the image's HEARTBEAT counts the overruns as the USART model flagged them (ORE, once
    per overrun however many bytes it loses: the bytes themselves cannot be counted),
    and it answers again once the loop runs."""
    machine, _, link = _boot(_scenario("field", 1), firmware_image)
    _hello(link)
    address = machine.image.symbols["wmr_app_run_once"] & ~1
    original = machine.patch(address, b"\xfe\xe7")          # b .: the loop stops taking bytes
    link.port.write(bytes([0x55]) * 3000 + b"\x00")         # 65 ms of bytes at 460800 baud
    machine.run_for(0.04)
    machine.patch(address, original)
    link.inbox.clear()
    h = link.hello(attempts=5, wait=1.0)
    assert h is not None, "no HELLO after the stall"
    beat = link.recv(1.0, match=lambda m: m.name == "HEARTBEAT")
    # 40 ms of bytes at 21.7 us each is about 1840; the ring takes 1023 and DR one
    byte_s = machine.link.byte_cycles() / 168e6
    arrived = 0.04 / byte_s
    assert abs(machine.link.overruns - (arrived - 1024)) < 30, (machine.link.overruns, arrived)
    assert beat.values["rx_dropped"] == machine.link.overrun_events >= 1     # ...and flagged per overrun
    assert not machine.resets                               # 40 ms: within the watchdog's 100 ms


def test_board_hil_serves_the_machine_on_a_pty_and_run_with_its_own_sensors_rehearses_the_robot(firmware_image):
    """`board --hil` as a user starts it: hello sees every peripheral, and `run --input
    sensors` configures, waits out the gyro's calibration, runs the robot on its own
    sensors and stops it with the outputs confirmed at zero."""
    import signal
    board = subprocess.Popen([str(WMRTRACK), "board", "--hil", "--scenario", "paper-sensors-pwm", "--image",
                              str(firmware_image)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = board.stdout.readline().strip()
        assert port.startswith("/dev/pts/"), board.stderr.read()
        p = subprocess.run([str(WMRTRACK), "hello", "--port", port], capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "missing          none" in p.stdout and "reset cause      power-on" in p.stdout, p.stdout
        p = subprocess.run([str(WMRTRACK), "run", "--port", port, "--scenario", "paper-sensors-pwm", "--duration",
                            "1.5", "--input", "sensors"], capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "stopped, outputs at zero" in p.stdout, p.stdout
    finally:
        board.send_signal(signal.SIGINT)
        board.wait(10)


def test_hil_live_streams_the_images_frames_and_its_telemetry_follows_the_run(firmware_image, tmp_path):
    from test_live import Listener
    listener = Listener()
    out = tmp_path / "run.csv"
    try:
        p = subprocess.run([WMRTRACK, "hil", "--scenario", "paper-sensors-pwm", "--duration", "2", "--quiet",
                            "--image", firmware_image, "--out", out, "--live", listener.url],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        docs = listener.docs()
    finally:
        listener.close()
    tele = [d["TELEMETRY"] for d in docs if "TELEMETRY" in d]
    run = [d for d in tele if d["mode"] == 1]                  # RUN
    assert len(run) >= 95                                   # every other period of 200 (UDP may drop a few)
    assert any("STEP_DIGEST" in d for d in docs) and any("HEARTBEAT" in d for d in docs)
    from wmrtrack.analysis.runio import read_run
    cols = read_run(out)
    # the image's own estimate in its TELEMETRY is the run file's meas_x at that step (the
    # replayed core's, which the digests vouch for), to TELEMETRY's millimetre
    last = run[-1]
    j = int(last["k"]) - int(run[0]["k"])
    assert min(abs(float(cols["meas_x"][i]) - last["x"]) for i in (j, j + 1)) <= 0.0006


def test_the_magnetometer_behind_the_bypass_corrects_the_heading_on_the_robot_as_in_frames_mode(firmware_image):
    """mag_gain > 0: the board reads the AK8975 through the MPU-9150's bypass every
    period (a single measurement started each period, read the next), the run is bit
    for bit the C core's on those bytes, and the front-end used them (MAG_USED)."""
    from dataclasses import replace

    from wmrtrack.hil.session import run_hil
    sc = _scenario("field-raw", 3.0)
    sc = replace(sc, controller=replace(sc.controller, frontend=replace(sc.controller.frontend, mag_gain=0.02)))
    r = run_hil(sc, firmware_image)
    assert r.fault is None and r.replay.ok, r.lines()
    assert r.machine.mag.data_reads >= r.replay.steps - 1          # one measurement read a period
    used = np.asarray(r.columns["sensor_flags"]) & 0x200            # WMR_SF_MAG_USED
    assert used.any(), "the front-end never used a magnetometer sample"


def test_the_robot_put_down_anywhere_and_lifted_is_found_by_the_image_itself(firmware_image):
    """field-unplaced on the image in sensors mode: no prior pose, the EKF starts from the
    UWB module's reports (the image refuses START until its first fix, which comes during
    the gyro's standstill), the outer loop holds the reference until the heading is
    measured and converged, and the lift at 4 s restarts the filter; bit for bit the C
    core on the models' frames throughout, no fault."""
    from dataclasses import replace

    from wmrtrack.golden.frontend import SF_EST_RESTART, SF_EST_STARTING
    from wmrtrack.hil.session import run_hil
    from wmrtrack.sim.events import Lift
    sc = replace(_scenario("field-unplaced", 9.0), events=(Lift(t=4.0, dx=1.0),))
    r = run_hil(sc, firmware_image)
    assert r.fault is None and r.replay.ok, r.lines()
    c = r.columns
    flags, t = np.asarray(c["sensor_flags"]), np.asarray(c["t"])
    assert flags[0] & SF_EST_STARTING and not flags[t < 3.9][-1] & SF_EST_STARTING
    restarts = t[(flags & SF_EST_RESTART) != 0]
    assert len(restarts) == 1 and 4.0 < restarts[0] < 4.5, restarts
    err = np.hypot(c["x"] - c["meas_x"], c["y"] - c["meas_y"])
    assert err[-1] < 0.02, err[-1]

"""`wmrtrack hil`: the flashed image in sensors mode on the virtual HIL, in closed loop
with the simulator.

Per control period, at the SysTick wrap that starts it (:class:`Robot`)::

    plant advanced over the period just ended, with the duty each motor driver got
    (the PWM pin's active fraction and the direction pin, read from TIM1 and GPIO)
      -> wheel angles -> encoder edges (TIM3, TIM4 count them)
      -> yaw rate (with the scenario's gyro bias and noise) -> MPU-9150 sample
      -> each UWB fix (the scenario's rate, noise, dropouts) -> the module's report on USART2

with the sensor models and seeds of `sim`. The plant is held still until the controller
starts, as `sim` holds it while the gyro calibrates. Two differences from `sim` are
physical and stated: a UWB report takes about 7 ms on its 115200-baud UART, so it is
sent one period before `sim` delivers the fix and a latency below one period becomes
one period; and the duty is the compare value over ARR + 1 the timer really applies
(quantised to 1/8400, the PWM deadband compensation included).

The host drives the image as `wmrtrack run --input sensors` drives a robot: HELLO (every
peripheral answering), SET_STREAMS (a STEP_DIGEST every period), SET_PARAMS and
SET_TRAJECTORY from the scenario, GET_PARAMS, the start once the gyro has calibrated,
HEARTBEATs as liveness, the stop with the outputs confirmed at zero. Everything is
captured, with each period's SENSOR_FRAME of what the models gave the image; `replay`
then steps the host's C core with those frames and compares every STEP_DIGEST bit for
bit; the run file's columns are the replayed outputs those digests vouch for, beside the
plant's true state.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..boards.capture import CaptureWriter, read_capture
from ..boards.pil import cost_lines
from ..boards.operate import MODE_START, MODE_STOP, BoardError, check_protocol, configure, outputs_at_zero, read_params, set_streams
from ..boards.replay import replay
from ..golden.controller import FLOAT_FIELDS, INT_FIELDS
from ..golden.frontend import RAW_FIELDS
from ..proto import codec
from ..proto.link import Link, LinkError, bits_named
from ..proto.messages import ENUM_MEMBERS
from ..scenario import Scenario
from ..sim.actuators import IdealTorque
from ..sim.cplant import make_plant
from ..sim.events import EventClock
from ..sim.plant import STATE_FIELDS
from ..sim.sensors import RawSensors
from .bus import CORE_HZ, MachineStop
from .machine import Machine
from .port import HilPort

#: fault code -> its name in the schema (stale_imu, ...)
ENUM_NAMES = {enum: {v: k for k, v in members.items()} for enum, members in ENUM_MEMBERS.items()}

#: TIM1's compare beyond which a wheel counts as driven (the application's rule,
#: firmware/app/wmr_app.c encoders_counting: a quarter of full duty)
ENC_DRIVEN_FRACTION = 4


class HilError(RuntimeError):
    """A scenario or image the HIL cannot run, or a board that did not behave."""


def check_scenario(sc: Scenario) -> None:
    """One line naming why the HIL cannot run ``sc``, or nothing."""
    if sc.sensors.kind != "raw":
        raise HilError(f"scenario {sc.name}: the HIL feeds the image's sensors, and its [sensors] kind is "
                       f"{sc.sensors.kind!r}: use a scenario with raw sensors (paper-sensors-pwm, field-raw, field)")
    if isinstance(sc.actuator, IdealTorque) and not math.isfinite(sc.controller.tau_max):
        raise HilError(f"scenario {sc.name}: the motors get the PWM duty tau / tau_max, and tau_max is "
                       f"{sc.controller.tau_max}: every duty is 0; set [controller] tau_max (paper-sensors-pwm does)")
    for name in ("enc_dropout", "imu_dropout"):
        if getattr(sc.sensors, name):
            raise HilError(f"scenario {sc.name}: sensors.{name} = {getattr(sc.sensors, name)} drops a sample the "
                           f"firmware reads over a wire; the HIL has no such fault at that level (its own fault "
                           f"tests cut the wire instead)")


class Robot:
    """The plant and its sensors behind the machine's pins (see the module's docstring),
    and the record of what the image was given: one SENSOR_FRAME per period (``on_frame``)."""

    def __init__(self, sc: Scenario, machine: Machine, seed: int, held: bool = True, record: bool = True,
                 release_on_drive: bool = False):
        self.sc, self.machine = sc, machine
        self.record = record
        # (a robot nobody releases: standing still until its motors are first driven, as
        # the plant has no static friction to keep it still against the disturbances)
        self.release_on_drive = release_on_drive
        self.Ts = sc.controller.Ts
        f = sc.controller.frontend
        init = np.array([[getattr(sc.initial, s)] for s in STATE_FIELDS], float)
        self.plant = make_plant("c", [sc.plant], init, sc.actuator, sc.disturbances, sc.substeps, sc.plant)
        # a report goes out one period before `sim` delivers its fix (module docstring)
        sensors = replace(sc.sensors, uwb_latency=max(0.0, sc.sensors.uwb_latency - self.Ts))
        self.sensors = RawSensors(sensors, sc.controller, [seed], self.Ts)
        self.events = EventClock(sc.events, self.Ts)
        machine.enc_L.sign, machine.enc_R.sign = int(f.enc_sign_L), int(f.enc_sign_R)
        machine.enc_L.edges_per_rev = machine.enc_R.edges_per_rev = float(f.cpr)
        self.tau_max = float(sc.controller.tau_max)
        self.ticks = 0                       # SysTick wraps since boot = the image's period k
        self.held = held                     # the plant is held until the controller starts
        self._release_next = False
        self.started_at: int | None = None   # the tick of the first period in RUN
        self.states: list[np.ndarray] = []   # the plant's state at each tick, from the start
        self.marks: list[tuple[int, int]] = []   # (instructions, estimated cycles) at each tick, from the start
        self.duties: list[tuple[float, float]] = []
        self.on_frame = None                 # fn(k, frame): the capture's SENSOR_FRAME
        self._open: dict | None = None       # the frame of the period running now
        self._bursts_at_open = 0
        self._last_counts = (0, 0)
        self._uwb_on_wire: tuple | None = None
        machine.cpu.scs.systick.listeners.append(self.tick)

    def release(self) -> None:
        """The controller has started: the plant moves from the next period on."""
        self._release_next = True

    def _command(self, duties) -> dict[str, np.ndarray]:
        dL, dR = duties
        return {"tauL": np.array([dL * self.tau_max]), "tauR": np.array([dR * self.tau_max]),
                "dutyL": np.array([dL]), "dutyR": np.array([dR])}

    def tick(self, now: int) -> None:
        """A period ends and the next begins (before the SysTick interrupt is taken)."""
        m = self.machine
        if self._open is not None:           # the period just ended: did its reads go through?
            self._open["imu_fresh"] = int(m.mpu.bursts > self._bursts_at_open)
            if m.mag.data_reads > self._mag_reads_at_open:
                self._open["mag_fresh"] = 1
                self._open["mag_xl"], self._open["mag_xh"], self._open["mag_yl"], self._open["mag_yh"] = \
                    self._mag_at_open
            if self.on_frame is not None:
                self.on_frame(self.ticks - 1, self._open)
        if not self.held:
            duties = m.wheel_duties(now)
            self.plant.advance(self.ticks, self.Ts, self._command(duties), None)
            if self.record:
                self.duties.append(duties)
        if self.held and self.release_on_drive and any(m.wheel_duties(now)):
            self._release_next = True
        if self._release_next:
            self._release_next, self.held = False, False
            self.started_at = self.ticks
        if self.started_at is not None:      # the scenario's events, by the run's period (as `sim`)
            self.events.due(self.ticks - self.started_at, self.plant, self.sensors)
        if not self.held and self.record:
            self.states.append(self.plant.state[:, 0].copy())
            c = m.cpu.c
            self.marks.append((int(c.instructions), int(c.est_cycles)))
        measured = self.sensors.measure(self.ticks, self.plant.state)
        m.enc_L.angle, m.enc_R.angle = float(self.plant.state[5, 0]), float(self.plant.state[6, 0])
        m.mpu.sample(gyro_dps=(0.0, 0.0, float(self.sensors.gyro_dps[0])))
        m.mag.field_lsb = (float(self.sensors.mag_lsb[0][0]), float(self.sensors.mag_lsb[1][0]), 0.0)
        self._open = self._inputs(now)
        if measured["uwb_fresh"][0]:
            ranges = tuple(int(r[0]) for r in measured["uwb_range_mm"])
            m.uwb.fix(ranges)
            # a report whose bytes all arrive within the period (7 ms of 10) is the next one's fix
            whole = not (m.uwb.silent or m.uwb.garbage) and m.uwb.anchors_heard >= 3
            self._uwb_on_wire = ranges if whole else None
        self.ticks += 1

    def _inputs(self, now: int) -> dict:
        """This period's inputs as the image reads them right after the tick: the counters,
        the gyro registers, the report completed before the tick, and the application's
        documented rule for a frozen encoder (driven above a quarter of full duty, count
        unchanged)."""
        m = self.machine
        frame = dict.fromkeys(RAW_FIELDS, 0)
        counts = (m.tim3.cnt(now) & 0xFFFF, m.tim4.cnt(now) & 0xFFFF)
        frame["enc_L"], frame["enc_R"] = counts
        driven = m.tim1.arr // ENC_DRIVEN_FRACTION
        frozen = any(m.tim1.ccr[i] > driven and counts[i] == self._last_counts[i] for i in (0, 1))
        frame["enc_fresh"] = 0 if frozen else 1
        self._last_counts = counts
        frame["gyro_zout_h"], frame["gyro_zout_l"] = m.mpu.regs[0x47], m.mpu.regs[0x48]
        if self._uwb_on_wire is not None:
            frame["uwb_fresh"] = 1
            for i in range(3):
                frame[f"uwb_range_mm{i}"] = self._uwb_on_wire[i]
            self._uwb_on_wire = None
        self._bursts_at_open = m.mpu.bursts
        # the measurement the image reads this period is the one it started in the last
        self._mag_at_open = tuple(m.mag.regs[0x03:0x07])
        self._mag_reads_at_open = m.mag.data_reads
        return frame


@dataclass
class HilResult:
    scenario: str
    steps: int
    columns: dict
    replay: object
    calibration: tuple[int, int] | None
    hello: dict
    cycles: list[int] = field(default_factory=list)
    cycles_total: list[int] = field(default_factory=list)
    seconds: float = 0.0
    simulated: float = 0.0
    fault: str | None = None          # the FAULT the image reported (its name), if any
    fault_step: int | None = None
    started_at: int | None = None     # the image's period k of the run's first step
    duties: list = field(default_factory=list)    # what the motors got, per period from the start
    period_cost: tuple[int, int] | None = None    # median (instructions, estimated cycles) of a period
    machine: object = None
    machine_stats: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.replay.ok and self.fault is None

    def lines(self) -> list[str]:
        out = [str(self.replay).replace("replay bit-exact", "HIL == SIL bit-exact")
               + " (the image's STEP_DIGESTs against the C core fed the models' SENSOR_FRAMEs)"]
        if self.fault:
            out.append(f"the image faulted: {self.fault} at step {self.fault_step - (self.started_at or 0)}")
        out += cost_lines(self.calibration, self.cycles, self.cycles_total, "sensors read, step, digest sent")
        if self.period_cost:
            n, est = self.period_cost
            out.append(f"a whole period ({self.scenario}: tick, sensors, step, link, idle loop): median {n} instructions, "
                       f"an estimated {est} Cortex-M4 cycles ({100 * est / (CORE_HZ * 0.01):.2f} % of the 10 ms period; "
                       f"estimate from the instruction mix with the TRM's timings, flash wait states left out)")
        if self.seconds:
            out.append(f"real-time factor {self.simulated / self.seconds:.1f} ({self.simulated:.1f} s of the machine "
                       f"in {self.seconds:.1f} s)")
        return out


def machine_for(sc: Scenario, image: Path, key: bytes | None = None, **options) -> Machine:
    """The board for ``sc``'s robot: its encoders' CPR and the UWB anchors from the
    controller's front-end (the hardware the firmware is configured for), the signing
    key in its sector as `make provision` writes it, the RNG unpredictable (a new session
    every power-on, as on the chip); ``options`` are Machine's (hse_starts, pll_locks: a
    board whose clocks fail; seed: RNG words that repeat)."""
    f = sc.controller.frontend
    return Machine(image, cpr=float(f.cpr), anchors=tuple(tuple(a) for a in f.anchors), key=key,
                   **options)


def run_hil(sc: Scenario, image: Path, capture: Path | None = None, key: bytes | None = None,
            progress=None, configure_machine=None, results: str = "digest",
            machine_options: dict | None = None, live=None, on_step=None) -> HilResult:
    """Run ``sc`` on the HIL (see the module's docstring); ``configure_machine(machine, robot)``
    may arrange faults before the boot; ``results`` "digest" (a STEP_DIGEST per period)
    or "full" (the whole STEP_RESULT: a mismatch then names its field); ``live`` (a
    live.LiveStream) is given every frame the image sends, with its TELEMETRY on every
    other period, as fast as the machine runs; ``on_step(t, row)`` (with ``results``
    "full") each step's row of the run file as it comes, the true state beside the
    image's STEP_RESULT (a live view: the replay checks them after the run)."""
    check_scenario(sc)
    t0 = time.monotonic()
    f = sc.controller.frontend
    machine = machine_for(sc, image, key, **(machine_options or {}))
    robot = Robot(sc, machine, sc.seed)
    tmp = None
    if capture is None:
        tmp = tempfile.TemporaryDirectory(prefix="wmrtrack-hil-")
        capture = Path(tmp.name) / "hil.cap"
    recorder = CaptureWriter.for_link(capture, "hil", scenario=sc.name, image=str(image))
    port = HilPort(machine, recorder=recorder)

    blank_frame = codec.values("SENSOR_FRAME")

    def on_frame(k, frame):
        values = dict(blank_frame)
        values["k"], values["kind"] = k, 1
        for name, v in frame.items():
            values["raw_" + name] = v
        port.record_models(codec.encode("SENSOR_FRAME", values, 0)[:-1])
    robot.on_frame = on_frame
    if configure_machine is not None:
        configure_machine(machine, robot)
    link = Link("hil", port=port, key=key, timeout=0.01, ack_timeout=0.5,
                observer=live.message if live is not None else None)
    fault = fault_step = None
    try:
        with machine.cpu.ctrl_c_deferred():     # (Ctrl-C still stops the run at once)
            h = link.hello(attempts=3, wait=0.5, boot_wait=0.5)
            if h is None:
                raise BoardError("the image sent no HELLO on the HIL")
            check_protocol(h)
            calibration = _calibration(link)
            if h.values["missing"]:
                raise BoardError(f"the image reports missing peripherals on the HIL: "
                                 f"{bits_named('peripheral', h.values['missing'])}")
            set_streams(link, "sensors", results, 2 if live is not None else 0, 20, 500)
            configure(link, sc)
            read_params(link)
            _start(link, robot, f.gyro_calib_samples)
            end = robot.started_at + sc.steps
            next_beat = machine.cpu.now
            digests: dict[int, codec.Message] = {}
            while robot.ticks <= end:
                if machine.cpu.now >= next_beat:
                    link.send("HEARTBEAT", **codec.values("HEARTBEAT", uptime_ms=int(machine.cpu.seconds() * 1000)))
                    next_beat = machine.cpu.now + int(0.1 * CORE_HZ)
                machine.cpu.run(machine.cpu.now + int(0.01 * CORE_HZ))
                for m in link.drain():
                    if m.name in ("STEP_DIGEST", "STEP_RESULT"):
                        digests[m.values["k"]] = m
                        if progress is not None and m.values["k"] >= robot.started_at:
                            progress(1)
                        if on_step is not None and m.name == "STEP_RESULT":
                            row = _live_row(sc, robot, m)
                            if row is not None:
                                on_step(row["t"], row)
                    elif m.name == "FAULT":
                        fault = ENUM_NAMES["fault"].get(m.values["code"], str(m.values["code"]))
                        fault_step = m.values["step"]
                if fault:
                    machine.cpu.run(machine.cpu.now + int(0.02 * CORE_HZ))     # the outputs after it, on record
                    break
            link.command("SET_MODE", mode=MODE_STOP)
            outputs_at_zero(link)
    except MachineStop:
        raise
    except LinkError as exc:
        raise BoardError(f"the image on the HIL: {exc}") from None
    finally:
        recorder.close()
    result = replay(read_capture(capture), keep=True)
    if tmp is not None:
        tmp.cleanup()
    columns = _columns(sc, robot, result)
    marks = np.array(robot.marks, np.int64)
    period_cost = tuple(int(v) for v in np.median(np.diff(marks, axis=0), axis=0)) if len(marks) > 2 else None
    steps = len(columns["k"])
    cycles = [digests[k].values["cycles"] for k in sorted(digests) if k >= robot.started_at]
    totals = [digests[k].values["cycles_total"] for k in sorted(digests) if k >= robot.started_at]
    return HilResult(sc.name, steps, columns, result, calibration, dict(h.values), cycles, totals,
                     time.monotonic() - t0, machine.cpu.seconds(), fault, fault_step, robot.started_at,
                     robot.duties, period_cost, machine,
                     {"instructions": int(machine.cpu.c.instructions), "cycles": int(machine.cpu.now),
                      "usart1_garbled": machine.link.garbled, "usart2_overruns": machine.uwb_uart.overruns,
                      "mpu_sample_rate_hz": machine.mpu.sample_rate_hz(), "i2c_scl_hz": machine.i2c.scl_hz()})


def _calibration(link: Link) -> tuple[int, int] | None:
    import re
    m = link.recv(0.2, match=lambda m: m.name == "LOG" and m.values["text"].startswith("calibration"))
    found = re.match(r"calibration: (\d+) instructions = (\d+) counts", m.values["text"]) if m else None
    return (int(found.group(1)), int(found.group(2))) if found else None


def _start(link: Link, robot: Robot, calib_samples: int) -> None:
    """The start once the gyro has calibrated (the image refuses it before: not ready)."""
    first = robot.ticks
    while robot.ticks < first + calib_samples + 1:
        robot.machine.cpu.run(robot.machine.cpu.now + int(0.01 * CORE_HZ))
        link.drain()                        # (the capture has them; nothing here waits for one)
    link.command("SET_MODE", mode=MODE_START)
    robot.release()
    while robot.started_at is None:
        robot.machine.cpu.run(robot.machine.cpu.now + int(0.001 * CORE_HZ))


def _live_row(sc: Scenario, robot: Robot, m) -> dict | None:
    """The run file's row of the step a STEP_RESULT reports: the plant's state at its tick
    and the image's outputs (mode and fault by name), as `_columns` makes it after the run."""
    from ..analysis.runio import COLUMNS, FAULT_NAMES, MODE_NAMES
    j = m.values["k"] - (robot.started_at if robot.started_at is not None else 1 << 40)
    if not 0 <= j < len(robot.states):
        return None
    row = {"k": j, "t": j * sc.controller.Ts}
    row.update({f: float(v) for f, v in zip(STATE_FIELDS, robot.states[j])})
    for c in COLUMNS[2 + len(STATE_FIELDS):]:
        v = m.values[c]
        row[c] = MODE_NAMES.get(int(v), str(v)) if c == "mode" else FAULT_NAMES.get(int(v), str(v)) \
            if c == "fault" else v
    return row


def _columns(sc: Scenario, robot: Robot, result) -> dict[str, np.ndarray]:
    """The run file: step j = the image's period started_at + j; the plant's state at its
    tick and the outputs the replay computed (which the image's digest vouches for)."""
    k0 = robot.started_at
    ks = [k for k in range(k0, k0 + sc.steps) if k in result.results and k - k0 < len(robot.states)]
    n = len(ks)
    cols: dict[str, np.ndarray] = {"k": np.arange(n, dtype=np.int64), "t": np.arange(n) * sc.controller.Ts}
    for i, f in enumerate(STATE_FIELDS):
        cols[f] = np.array([robot.states[k - k0][i] for k in ks], float)
    replayed = result.columns(ks)
    for f in FLOAT_FIELDS:
        cols[f] = replayed[f].astype(np.float32)
    for f, t in INT_FIELDS.items():
        cols[f] = replayed[f].astype(t)
    return cols

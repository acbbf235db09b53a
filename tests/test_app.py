"""The portable firmware application on the host board: boot, commands, and every
failsafe, each asserting the period in which the outputs reach zero."""

import struct

import numpy as np
import pytest

from wmrtrack.sil import load
from wmrtrack.golden.controller import Fault, Mode
from wmrtrack.boards.host_app import HostApp
from wmrtrack.proto import budget, codec
from wmrtrack.boards.cframes import default_config, values_from_c
from wmrtrack.config import SAFETY_LIMITS, TIMEOUT_LIMITS
from wmrtrack.params import PARAMS, RANGES
from wmrtrack.proto.messages import MESSAGES
from test_params import beyond
from wmrtrack.proto.messages import PROTO_VERSION

lib = load().lib


def params(**changes):
    """SET_PARAMS values of the C default configuration, with changes."""
    v = values_from_c("SET_PARAMS", default_config())
    v.update(changes)
    return v


def names(msgs):
    return [m.name for m in msgs]


def dwm_ranges(mm):
    """A DWM1001-style range report: type 0x49, count, 20-byte anchor entries."""
    body = bytes([len(mm)]) + b"".join(struct.pack("<HIB", 0x1000 + i, d, 100) + bytes(13) for i, d in enumerate(mm))
    return bytes([0x49, len(body)]) + body


ROBOT_RANGES = [3606, 5385, 6708]      # the robot at (3, 2) with the default anchors


def test_boot_is_idle_with_outputs_at_rest_and_says_hello():
    b = HostApp()
    b.lib.host_set_reset_cause(1)
    b.lib.host_set_fault_record(3, 0x08001234, 0x08004321)
    b.boot()
    out = b.output()
    assert names(out) == ["HELLO", "LOG"]
    assert out[0].values["reset_cause"] == 1 and out[0].values["proto_version"] == PROTO_VERSION
    assert "hardfault pc=08001234 lr=08004321" in out[1].values["text"]
    assert b.pwm() == (0, 0, 0, 0) and b.app.ctx.mode == Mode.IDLE
    b.tick(5)
    assert b.pwm() == (0, 0, 0, 0)
    assert b.lib.host_watchdog_kicks() == 5


@pytest.mark.parametrize("exception, what", [(3, "hardfault"), (2, "nmi"), (16 + 6, "irq 6"), (11, "exception 11")])
def test_a_fault_record_is_reported_once_naming_its_exception(exception, what):
    b = HostApp()
    b.lib.host_set_fault_record(exception, 0x0800ABCD, 0x08004321)
    b.boot()
    (log,) = [m for m in b.output() if m.name == "LOG"]
    assert log.values["level"] == 3
    assert log.values["text"] == (f"{what} pc=0800abcd lr=08004321 xpsr=01000000 cfsr=00000400 hfsr=40000000 "
                                  "bfar=00000000")
    b.boot()
    assert not [m for m in b.output() if m.name == "LOG"]


def test_commands_are_acknowledged_or_refused_naming_the_parameter():
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    b.output()
    b.send("SET_PARAMS", 1, **params(v_alpha2=1.0))
    b.drain()
    (nack,) = b.output()
    assert nack.name == "NACK" and nack.values["reason"] == 1 and nack.values["detail"] == lib.WMR_P_V_ALPHA2
    b.send("SET_PARAMS", 2, **params(kx=3.0))
    b.send("GET_PARAMS", 3)
    b.drain()
    out = b.output()
    assert names(out) == ["ACK", "PARAMS", "ACK"] and out[1].values["kx"] == np.float32(3.0)
    assert [m.values["seq"] for m in out if m.name == "ACK"] == [2, 3]
    b.send("SET_MODE", 4, mode=1)
    b.poll()
    assert names(b.output()) == ["ACK"] and b.app.ctx.mode == Mode.RUN
    b.send("SET_PARAMS", 5, **params())              # not while running
    b.drain()
    (nack,) = b.output()
    assert nack.name == "NACK" and nack.values["reason"] == 2


@pytest.mark.parametrize("change, param", [
    ({"Ts": 1e-6}, "WMR_P_TS"), ({"Ts": 1e-38}, "WMR_P_TS"), ({"Ts": 0.099}, "WMR_P_TS"),
    ({"Ts": 0.0101}, "WMR_P_TS"), ({"pwm_arr": 65535}, "WMR_P_PWM_ARR"), ({"pwm_arr": 4199}, "WMR_P_PWM_ARR"),
])
def test_the_board_owns_its_period_and_pwm_scale(change, param):
    """The board runs a fixed 10 ms tick and TIM1 ARR 8399: a configuration that disagrees
    is refused by name, so Ts = 1e-38 cannot make the link timeout 2^30 periods long and
    ARR 65535 cannot turn a duty of 0.128 into full drive past tau_max. HELLO says what
    the board runs; its own values are accepted."""
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    (hello,) = b.output()
    assert hello.values["period_us"] == 10_000 and hello.values["pwm_arr"] == 8399
    b.send("SET_PARAMS", 1, **params(**change))
    b.drain()
    (nack,) = b.output()
    assert nack.name == "NACK" and nack.values["reason"] == 1 and nack.values["detail"] == getattr(lib, param)
    assert b.app.cfg.Ts == np.float32(0.01) and b.app.cfg.pwm.arr == 8399 and b.app.link_timeout_steps == 50
    b.send("SET_PARAMS", 2, **params(Ts=0.01, pwm_arr=8399))
    b.drain()
    assert names(b.output()) == ["ACK"]


FAILSAFE_BOUNDS = [f"safety.{n}" for n in SAFETY_LIMITS] + [f"frontend.{n}" for n in TIMEOUT_LIMITS]


@pytest.mark.parametrize("name", FAILSAFE_BOUNDS)
@pytest.mark.parametrize("how", ["twice the bound", "inf", "nan", "zero"])
def test_no_set_params_switches_a_failsafe_off(name, how):
    """Every divergence bound and sensor timeout has an upper bound in the parameter
    table (params.RANGES, with its reason): SET_PARAMS beyond it, at inf, nan or 0 is
    NACKed naming the parameter, and the board keeps the configuration it had."""
    top = {**SAFETY_LIMITS, **TIMEOUT_LIMITS}[name.partition(".")[2]][0]
    value = {"twice the bound": 2.0 * top, "inf": float("inf"), "nan": float("nan"), "zero": 0.0}[how]
    field = PARAMS[name].c.replace(".", "_")
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    b.output()
    ffi = load().ffi
    before = bytes(ffi.buffer(ffi.addressof(b.app.cfg)))
    b.send("SET_PARAMS", 1, **params(**{field: value}))
    b.drain()
    (nack,) = b.output()
    assert nack.name == "NACK" and nack.values["reason"] == 1 and nack.values["detail"] == PARAMS[name].id
    assert bytes(ffi.buffer(ffi.addressof(b.app.cfg))) == before
    b.send("SET_PARAMS", 2, **params(**{field: top}))          # the bound itself is accepted
    b.drain()
    assert names(b.output()) == ["ACK"]


WIRE_INTEGERS = {"u8": 0xFF, "u16": 0xFFFF, "u32": 0xFFFFFFFF}


def field_of(name: str):
    """(message, field) that carries a parameter: SET_TRAJECTORY the reference's, SET_PARAMS the rest."""
    msg = "SET_TRAJECTORY" if name.startswith("reference.") else "SET_PARAMS"
    (f,) = [f for f in MESSAGES[msg].fields if f.map == PARAMS[name].c]
    return msg, f


@pytest.mark.parametrize("name", sorted(RANGES))
def test_the_board_refuses_every_value_beyond_its_range_and_keeps_its_configuration(name):
    """Issue 30 §5: tau_max = 1e-40, v.b0 = 1e-40, v.k3 = 3e38 and v.phi = 3e38 were
    accepted and the board ran at full duty with no fault. On the board (the firmware
    application on the host board), every value just beyond a range, NaN and the
    infinities are NACKed naming the parameter, with the last configuration kept; the
    EKF's ranges are tried with the EKF on (they are its rules)."""
    msg, f = field_of(name)
    field = f.name
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    b.output()
    ekf = {"frontend_estimator": 1, "frontend_odometry": 1}
    b.send("SET_PARAMS", 1, **params(**ekf))
    b.drain()
    assert names(b.output()) == ["ACK"]
    ffi = load().ffi
    before = bytes(ffi.buffer(ffi.addressof(b.app.cfg)))
    values = [v for v in beyond(name, RANGES[name])      # what the wire's type can carry
              if f.type not in WIRE_INTEGERS or 0 <= v <= WIRE_INTEGERS[f.type]]
    assert values
    for seq, value in enumerate(values, start=2):
        if msg == "SET_PARAMS":
            b.send(msg, seq, **params(**ekf, **{field: value}))
        else:
            b.send(msg, seq, **{**values_from_c(msg, default_config()), field: value})
        b.drain()
        (nack,) = b.output()
        assert nack.name == "NACK" and nack.values["detail"] == PARAMS[name].id, (value, nack)
        assert bytes(ffi.buffer(ffi.addressof(b.app.cfg))) == before, value


def test_the_board_refuses_a_bool_that_is_neither_0_nor_1():
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    b.output()
    for seq, value in enumerate((2, 255), start=1):
        b.send("SET_PARAMS", seq, **params(frontend_odometry=value))
        b.drain()
        (nack,) = b.output()
        assert nack.name == "NACK" and nack.values["detail"] == PARAMS["frontend.odometry"].id
    b.send("GET_PARAMS", 3)
    b.drain()
    out = b.output()
    assert names(out) == ["PARAMS", "ACK"] and out[0].values["frontend_odometry"] == 0


def running_on_sensors(**app):
    """A board reading its own sensors (gyro calibrated in 5 samples), in RUN, with the
    host sending heartbeats."""
    b = HostApp(telemetry_every=0, heartbeat_every=0, **app).boot()
    b.send("SET_PARAMS", 1, **params(frontend_gyro_calib_samples=5, frontend_x0=3.0, frontend_y0=2.0,
                                     tau_max=5.0))
    b.drain()
    for k in range(10):                  # standstill: calibration, UWB fixes
        if k % 5 == 0:
            b.lib.host_uwb_push(dwm_ranges(ROBOT_RANGES), len(dwm_ranges(ROBOT_RANGES)))
        b.tick()
    b.send("SET_MODE", 2, mode=1)
    b.poll()
    assert names(b.output())[-1] == "ACK" and b.app.ctx.mode == Mode.RUN
    return b


def turn_wheels(b):
    """The wheels turn as driven: counts advance by compare / 200 per period (84 counts a
    period at 100 % duty), backwards when the direction bit is set."""
    pL, dL, pR, dR = b.pwm()
    enc = getattr(b.app, "in").raw                  # the counts read last period
    step = lambda p, d: (-(p // 200) if d else p // 200)
    b.lib.host_set_encoders((enc.enc_L + step(pL, dL)) % 65536, (enc.enc_R + step(pR, dR)) % 65536)


def drive(b, periods, heartbeat=True, uwb=True, imu=True, encoders=True, start=0):
    """Periods of normal operation; returns the PWM of each."""
    pwm = []
    for i in range(start, start + periods):
        if encoders:
            turn_wheels(b)
        if heartbeat and i % 10 == 0:
            b.send("HEARTBEAT", 100 + i, **codec.values("HEARTBEAT", uptime_ms=i, mode=1))
        if uwb and i % 10 == 0:
            b.lib.host_uwb_push(dwm_ranges(ROBOT_RANGES), len(dwm_ranges(ROBOT_RANGES)))
        b.lib.host_set_gyro(0, 0, int(imu))
        b.tick()
        pwm.append(b.pwm())
    return pwm


def test_raw_sensors_drive_the_controller():
    b = running_on_sensors()
    pwm = drive(b, 30)
    assert b.app.ctx.mode == Mode.RUN and any(p[0] or p[2] for p in pwm)
    # the DWM reports were parsed and their fix is the robot's position (3, 2)
    assert b.app.uwb.reports >= 5 and b.app.uwb.malformed == 0
    assert abs(b.app.out.uwb_x - 3.0) < 2e-3 and abs(b.app.out.uwb_y - 2.0) < 2e-3


def test_link_loss_while_running_faults_after_the_timeout():
    b = running_on_sensors()
    drive(b, 30)                                        # heartbeats at periods 0, 10, 20
    b.output()
    # silence from the host: the last frame was polled in period 20 (link age 0, then 1 in
    # that period's tick); the age exceeds 50 periods (0.5 s) in period 70, whose step
    # outputs zero
    pwm = drive(b, 80, heartbeat=False, start=30)
    zero = next(i for i, p in enumerate(pwm) if p[0] == 0 and p[2] == 0)
    assert 30 + zero == 20 + 50
    assert b.app.ctx.mode == Mode.FAULT and b.app.ctx.fault == Fault.LINK_LOST
    assert all(p == (0, 0, 0, 0) for p in pwm[zero:])
    fault = [m for m in b.output() if m.name == "FAULT"]
    assert len(fault) == 1 and fault[0].values["code"] == Fault.LINK_LOST


def test_a_dead_imu_faults_after_its_timeout_with_outputs_zero():
    b = running_on_sensors()
    drive(b, 20)
    pwm = drive(b, 20, imu=False, start=20)
    zero = next(i for i, p in enumerate(pwm) if p == (0, 0, 0, 0))
    assert zero == 5                                    # 0.05 s = 5 periods: the 6th silent one
    assert b.app.ctx.fault == Fault.STALE_IMU


def test_a_driven_wheel_whose_encoder_stops_counting_faults_stale_encoder():
    """The encoder cannot say it died: a wheel driven above a quarter of full duty whose
    count does not change in a period makes that sample stale, and enc_timeout (0.05 s:
    5 periods) of them fault stale_encoder with the outputs at zero."""
    b = running_on_sensors()
    pwm = drive(b, 20)
    assert pwm[-1][0] > 8399 // 4 and b.app.ctx.mode == Mode.RUN        # driven, counting
    pwm = drive(b, 20, encoders=False, start=20)
    zero = next(i for i, p in enumerate(pwm) if p == (0, 0, 0, 0))
    assert zero == 5 and b.app.ctx.fault == Fault.STALE_ENCODER


def test_a_wheel_at_rest_may_keep_its_count():
    """Below a quarter of full duty an unchanged count is a wheel at rest, not a dead
    encoder: in IDLE (outputs 0) the counts never change and the samples stay fresh."""
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    for _ in range(50):
        b.tick()
        assert getattr(b.app, "in").raw.enc_fresh == 1
    assert b.app.ctx.fault == Fault.NONE


def test_lost_uwb_faults_after_its_timeout():
    b = running_on_sensors()
    drive(b, 20)
    pwm = drive(b, 80, uwb=False, start=20)
    zero = next(i for i, p in enumerate(pwm) if p == (0, 0, 0, 0))
    assert b.app.ctx.fault == Fault.STALE_UWB
    assert 20 + zero == 10 + 51                         # last fix at period 10, timeout 50 periods


def frames_board():
    b = HostApp(frames_drive=1, step_results=1, telemetry_every=0, heartbeat_every=0).boot()
    b.send("SET_PARAMS", 0, **params(tau_max=5.0))     # finite torque: the duty is non-zero
    b.send("SET_MODE", 1, mode=1)
    b.drain()
    b.output()
    return b


def measured_frame(k, **kw):
    v = {"k": k, "kind": 0, **{f"measured_{f}": kw.get(f, d) for f, d in
                               (("x", 2.41), ("y", 1.76), ("theta", 0.0), ("v", 0.0), ("omega", 0.0))}}
    for name, t in (("enc_L", 0), ("enc_R", 0), ("enc_fresh", 0), ("imu_fresh", 0), ("mag_fresh", 0),
                    ("uwb_fresh", 0), ("gyro_zout_h", 0), ("gyro_zout_l", 0), ("mag_xl", 0), ("mag_xh", 0),
                    ("mag_yl", 0), ("mag_yh", 0), ("uwb_age_ms", 0), ("uwb_range_mm0", 0), ("uwb_range_mm1", 0),
                    ("uwb_range_mm2", 0)):
        v["raw_" + name] = t
    return v


def send_measured(b, seq, frame, message):
    """A measured_frame sent as it is (SENSOR_FRAME) or as its MEASURED_FRAME."""
    if message == "SENSOR_FRAME":
        b.send("SENSOR_FRAME", seq, **frame)
    else:
        b.send("MEASURED_FRAME", seq, k=frame["k"],
               **{f: frame["measured_" + f] for f in ("x", "y", "theta", "v", "omega")})


@pytest.mark.parametrize("message", ["SENSOR_FRAME", "MEASURED_FRAME"])
@pytest.mark.parametrize("bad, fault", [({"x": float("nan")}, Fault.BAD_INPUT), ({"x": -4.0}, Fault.DIVERGENCE)])
def test_bad_frames_fault_in_the_step_that_sees_them(bad, fault, message):
    b = frames_board()
    for k in range(5):
        send_measured(b, 10 + k, measured_frame(k), message)
        b.poll()
    assert b.pwm()[0] != 0
    send_measured(b, 20, measured_frame(5, **bad), message)
    b.poll()
    assert b.pwm() == (0, 0, 0, 0)
    results = [m for m in b.output() if m.name == "STEP_RESULT"]
    assert results[-1].values["k"] == 5 and results[-1].values["fault"] == fault
    assert results[-1].values["tauL"] == 0.0


def test_a_step_digest_is_the_digest_of_the_step_result_a_full_board_sends():
    """A board sending STEP_RESULTs, then one sending STEP_DIGESTs, on the same frames
    (one host board at a time: it is one set of registers): each digest is
    codec.step_result_digest of the other's STEP_RESULT, its k, mode and fault the same;
    GET_STEP_RESULT on the digest board sends that very STEP_RESULT (then ACK); before
    any step it is all zeros. The HELLO reports the mode."""
    frames = [measured_frame(k, x=2.41 + 0.01 * k, theta=0.02 * k) for k in range(30)]
    full = frames_board()
    results = []
    for k, frame in enumerate(frames):
        full.send("SENSOR_FRAME", 10 + k, **frame)
        full.poll()
        results += [m for m in full.output() if m.name == "STEP_RESULT"]
    dig = HostApp(frames_drive=1, step_results=2, telemetry_every=0, heartbeat_every=0).boot()
    (hello,) = [m for m in dig.output() if m.name == "HELLO"]
    assert hello.values["step_results"] == 2 and hello.values["capabilities"] & 32
    dig.send("GET_STEP_RESULT", 1)
    dig.poll()
    before, ack = dig.output()
    assert before.name == "STEP_RESULT" and ack.name == "ACK" and ack.values["seq"] == 1
    assert all(v == 0 for v in before.values.values())
    dig.send("SET_PARAMS", 0, **params(tau_max=5.0))
    dig.send("SET_MODE", 1, mode=1)
    dig.drain()
    dig.output()
    for k, (frame, sr) in enumerate(zip(frames, results, strict=True)):
        dig.send("SENSOR_FRAME", 10 + k, **frame)
        dig.poll()
        (sd,) = [m for m in dig.output() if m.name == "STEP_DIGEST"]
        assert sd.values["digest_hi"] << 32 | sd.values["digest_lo"] == codec.step_result_digest(sr.values)
        assert [sd.values[f] for f in ("k", "mode", "fault")] == [sr.values[f] for f in ("k", "mode", "fault")]
        assert sd.values["k"] == k and sr.values["tauL"] != 0.0
    dig.send("GET_STEP_RESULT", 99)
    dig.poll()
    whole, ack = dig.output()
    assert whole.name == "STEP_RESULT" and ack.values["seq"] == 99
    assert {f: v for f, v in whole.values.items() if not f.startswith("cycles")} == \
           {f: v for f, v in sr.values.items() if not f.startswith("cycles")}


def test_a_measured_frame_steps_as_the_sensor_frame_of_kind_measured():
    """MEASURED_FRAME is SENSOR_FRAME of kind 0 with its raw fields zero, in fewer bytes: the
    same frames sent either way give the same STEP_RESULTs bit for bit (cycles aside). One
    poll of each board also carries a raw SENSOR_FRAME before its last frame: it is counted
    as skipped on both, and the MEASURED_FRAME after it steps a measured state (kind and
    raw fields its own, not the raw frame's). In sensors mode a MEASURED_FRAME steps
    nothing, as a SENSOR_FRAME does not."""
    frames = [measured_frame(k, x=2.41 + 0.01 * k, theta=0.02 * k, v=0.01 * k) for k in range(20)]
    raw = {**measured_frame(7), "kind": 1, "raw_enc_L": 1234, "raw_enc_fresh": 1, "raw_uwb_fresh": 1,
           "raw_uwb_range_mm0": 3606, "raw_uwb_range_mm1": 5385, "raw_uwb_range_mm2": 6708}
    assert budget.frame_bytes("MEASURED_FRAME") < budget.frame_bytes("SENSOR_FRAME")
    results, skipped = {}, {}
    for way in ("SENSOR_FRAME", "MEASURED_FRAME"):
        b = frames_board()
        out = []
        for k, frame in enumerate(frames):
            if k == 7:
                b.send("SENSOR_FRAME", 100, **raw)
            send_measured(b, 10 + k, frame, way)
            b.poll()
            out += [m for m in b.output() if m.name == "STEP_RESULT"]
        results[way] = [codec.pack("STEP_RESULT", {**m.values, "cycles": 0, "cycles_total": 0}) for m in out]
        skipped[way] = b.app.frames_skipped
    assert len(results["SENSOR_FRAME"]) == len(frames)
    assert results["MEASURED_FRAME"] == results["SENSOR_FRAME"]
    assert skipped == {"SENSOR_FRAME": 1, "MEASURED_FRAME": 1}
    s = HostApp(frames_drive=0, step_results=1, telemetry_every=0, heartbeat_every=0).boot()
    s.send("MEASURED_FRAME", 1, k=0, x=2.41, y=1.76, theta=0.0, v=0.0, omega=0.0)
    s.poll()
    assert "STEP_RESULT" not in names(s.output())


def test_frames_mode_link_loss_zeroes_outputs_without_a_step():
    b = frames_board()
    b.send("SENSOR_FRAME", 10, **measured_frame(0))
    b.poll()
    assert b.pwm()[0] != 0
    for i in range(60):
        b.tick()
        if b.pwm() == (0, 0, 0, 0):
            break
    assert i == 50 and b.app.ctx.fault == Fault.LINK_LOST


def test_overrun_is_counted_reported_and_starves_the_watchdog():
    b = HostApp(telemetry_every=0, heartbeat_every=1).boot()
    b.tick(3)
    kicks = b.lib.host_watchdog_kicks()
    b.lib.host_set_slow_step(1)
    b.tick(4)
    assert b.app.overruns == 4 and b.lib.host_watchdog_kicks() == kicks
    beats = [m for m in b.output() if m.name == "HEARTBEAT"]
    assert beats[-1].values["overruns"] == 4


def test_telemetry_and_heartbeat_rates_and_the_step_cost():
    b = HostApp(telemetry_every=2, heartbeat_every=20).boot()
    b.output()
    b.lib.host_set_cycles(12345)
    b.tick(40)
    out = b.output()
    assert names(out).count("TELEMETRY") == 20 and names(out).count("HEARTBEAT") == 2
    assert {m.values["cycles"] for m in out if m.name == "TELEMETRY"} == {12345}


@pytest.mark.parametrize("mode", [0, 2], ids=["stop", "reset"])
def test_frames_mode_stop_and_reset_zero_the_outputs_at_once(mode):
    """No step follows a SET_MODE in frames mode: the PWM must go to zero in the command
    itself, not at the next SENSOR_FRAME that may never come."""
    b = frames_board()
    for k in range(3):
        b.send("SENSOR_FRAME", 10 + k, **measured_frame(k))
        b.poll()
    assert b.pwm()[0] != 0
    b.send("SET_MODE", 20, mode=mode)
    b.poll()
    assert names(b.output())[-1] == "ACK"
    assert b.pwm() == (0, 0, 0, 0)


def test_heartbeats_without_sensor_frames_fault_as_stale_input():
    """A host that keeps the link alive with HEARTBEATs but sends no SENSOR_FRAME: RUN
    must not keep the last step's PWM; it faults stale_input one period past the link
    timeout (50 periods) and the outputs are zero in that period."""
    b = frames_board()
    b.send("SENSOR_FRAME", 10, **measured_frame(0))
    b.poll()
    assert b.pwm()[0] != 0
    hb = codec.values("HEARTBEAT", mode=1)
    periods = None
    for i in range(1, 80):
        b.send("HEARTBEAT", 100 + i, **hb)
        b.tick()
        if b.pwm() == (0, 0, 0, 0):
            periods = i
            break
    assert periods == 51, periods
    assert b.app.ctx.fault == Fault.STALE_INPUT and b.app.ctx.mode == Mode.FAULT


def test_heartbeat_reports_the_mode_and_the_pwm_the_motors_get():
    b = HostApp(frames_drive=1, step_results=1, telemetry_every=0, heartbeat_every=5).boot()
    b.send("SET_PARAMS", 0, **params(tau_max=5.0))
    b.send("SET_MODE", 1, mode=1)
    b.drain()
    b.send("SENSOR_FRAME", 10, **measured_frame(0))
    b.poll()
    b.output()
    b.tick(5)
    (hb,) = [m for m in b.output() if m.name == "HEARTBEAT"]
    cl, dl, cr, dr = b.pwm()
    assert cl != 0 and hb.values["mode"] == Mode.RUN
    assert (hb.values["pwm_L"], hb.values["pwm_R"], hb.values["dir"]) == (cl, cr, dl | (dr << 1))
    b.send("SET_MODE", 2, mode=0)
    b.poll()
    b.tick(5)
    (hb,) = [m for m in b.output() if m.name == "HEARTBEAT"]
    assert hb.values["mode"] == Mode.IDLE and (hb.values["pwm_L"], hb.values["pwm_R"]) == (0, 0)


def test_heartbeat_counts_the_frames_the_decoder_refused():
    """Corrupted frames are refused, counted (HEARTBEAT rx_refused) and are no liveness."""
    b = HostApp(telemetry_every=0, heartbeat_every=5).boot()
    good = codec.encode("HELLO", codec.values("HELLO"), 3)
    bad = bytearray(good)
    bad[3] ^= 0x01                                   # a flipped bit: CRC
    garbage = bytes([0x05, 0x00])                    # COBS: a code byte promising more than came
    for data in (bytes(bad), garbage, bytes(bad)):
        b.lib.host_link_push(data, len(data))
    b.tick(5)
    (hb,) = [m for m in b.output() if m.name == "HEARTBEAT"]
    assert hb.values["rx_refused"] == 3 and hb.values["rx_dropped"] == 0
    assert b.app.link_age == 5                       # refused frames did not reset the link timer


def test_start_while_a_fault_is_latched_is_refused_by_name():
    """SET_MODE start in FAULT used to be acknowledged while the board stayed in FAULT."""
    b = frames_board()
    b.send("SENSOR_FRAME", 10, **measured_frame(0, x=float("nan")))
    b.poll()
    assert b.app.ctx.mode == Mode.FAULT
    b.output()
    b.send("SET_MODE", 11, mode=1)
    b.poll()
    (nack,) = [m for m in b.output() if m.name in ("ACK", "NACK")]
    assert nack.name == "NACK" and nack.values["reason"] == 6 and nack.values["detail"] == Fault.BAD_INPUT
    from wmrtrack.proto.link import NACK_REASONS
    assert NACK_REASONS[6] == "fault latched: reset first"
    b.send("SET_MODE", 12, mode=2)
    b.send("SET_MODE", 13, mode=1)
    b.poll()
    assert [m.name for m in b.output() if m.name in ("ACK", "NACK")] == ["ACK", "ACK"]
    assert b.app.ctx.mode == Mode.RUN


STREAMS = {"input": 0, "step_results": 0, "telemetry_every": 2, "heartbeat_every": 20, "link_timeout_ms": 500}


@pytest.mark.parametrize("change, field", [
    ({"input": 2}, 0), ({"step_results": 3}, 1), ({"heartbeat_every": 0}, 3), ({"heartbeat_every": 101}, 3),
    ({"link_timeout_ms": 0}, 4), ({"link_timeout_ms": 9}, 4), ({"link_timeout_ms": 2001}, 4),
    ({"link_timeout_ms": 65535}, 4),
])
def test_set_streams_out_of_bounds_is_refused_by_field_and_changes_nothing(change, field):
    """No stream setting switches the link-loss failsafe off or stretches it past 2 s:
    0 ms, one under the 10 ms period, 2001 ms and 65535 ms are refused, each naming the
    field (its index in SET_STREAMS), and the board keeps what it had."""
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    b.output()
    before = (b.app.acfg.frames_drive, b.app.acfg.heartbeat_every, b.app.link_timeout_steps)
    b.send("SET_STREAMS", 1, **{**STREAMS, **change})
    b.poll()
    (nack,) = b.output()
    assert nack.name == "NACK" and nack.values["reason"] == 8 and nack.values["detail"] == field
    assert (b.app.acfg.frames_drive, b.app.acfg.heartbeat_every, b.app.link_timeout_steps) == before


def test_set_streams_in_idle_only_and_the_longest_timeout_still_faults():
    """Frames mode with the longest link timeout the image allows (2 s = 200 periods):
    acknowledged in IDLE and reported by HELLO; refused while running; and a silent host
    still faults link_lost, with the outputs at zero, 200 periods later."""
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    b.output()
    b.send("SET_STREAMS", 1, **{**STREAMS, "input": 1, "step_results": 1, "link_timeout_ms": 2000})
    b.send("HELLO", 2, **codec.values("HELLO"))
    b.poll()
    ack, hello = b.output()
    assert ack.name == "ACK" and hello.values["input"] == 1 and hello.values["link_timeout_ms"] == 2000
    assert b.app.link_timeout_steps == 200
    b.send("SET_MODE", 3, mode=1)
    b.send("SENSOR_FRAME", 4, **codec.values("SENSOR_FRAME", k=0, measured_x=np.float32(2.41),
                                             measured_y=np.float32(1.76)))
    b.poll()
    assert b.app.ctx.mode == Mode.RUN
    b.send("SET_STREAMS", 5, **STREAMS)
    b.poll()
    nack = [m for m in b.output() if m.name == "NACK"]
    assert nack and nack[0].values["reason"] == 2 and b.app.acfg.frames_drive == 1      # wrong mode
    b.tick(199)
    assert b.app.ctx.mode == Mode.RUN
    b.tick(3)
    assert b.app.ctx.mode == Mode.FAULT and b.app.ctx.fault == Fault.LINK_LOST and b.pwm()[::2] == (0, 0)


def test_set_streams_needs_a_signature_when_the_board_has_a_key():
    b = HostApp(bytes(range(32)), telemetry_every=0, heartbeat_every=0).boot()
    b.output()
    b.send("SET_STREAMS", 1, **{**STREAMS, "input": 1})
    b.poll()
    (nack,) = b.output()
    assert nack.name == "NACK" and nack.values["reason"] == 7 and b.app.acfg.frames_drive == 0


@pytest.mark.parametrize("missing, frames, started", [
    (0, 0, True), (4, 0, False), (8, 0, False), (16, 0, False), (1 | 2 | 32, 0, True), (4 | 8 | 16, 1, True),
])
def test_a_start_on_the_boards_sensors_needs_imu_encoders_and_pwm(missing, frames, started):
    """Without the IMU (4), the encoders (8) or the PWM timer (16) a start with the
    board's sensors is refused, naming them in the NACK's detail; a missing clock control,
    cycle counter or RNG does not stop it, and frames mode needs none of them."""
    b = HostApp(frames_drive=frames, telemetry_every=0, heartbeat_every=0)
    b.lib.host_set_missing(missing)
    b.boot()
    b.output()
    b.send("SET_MODE", 1, mode=1)
    b.poll()
    (reply,) = [m for m in b.output() if m.name in ("ACK", "NACK")]
    if started:
        assert reply.name == "ACK" and b.app.ctx.mode == Mode.RUN
    else:
        assert reply.name == "NACK" and reply.values["reason"] == 3 and reply.values["detail"] == missing
        assert b.app.ctx.mode == Mode.IDLE and b.pwm()[::2] == (0, 0)

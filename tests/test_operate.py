"""Operating a board as a user does, command by command: hello, params, configure,
start, stop, reset, run with a capture, info, export of every type, replay. Against
the virtual board on a pseudo-terminal (`wmrtrack board --pty`) and against the
STM32F407 image on QEMU (`wmrtrack board --qemu`): each command is its own process
opening the port anew, and the board keeps its state between them, as a flashed
board does."""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

import wmrtrack

from conftest import WMRTRACK, require_tool
from wmrtrack.analysis.runio import read_run
from wmrtrack.sil import load, make_config
from wmrtrack.boards.capture import read_capture
from wmrtrack.boards.cframes import values_from_c
from wmrtrack.proto.messages import MESSAGES
from wmrtrack.scenario import load_scenario


def wmr(*args, timeout=300, check=None):
    p = subprocess.run([str(WMRTRACK), *map(str, args)], capture_output=True, text=True, timeout=timeout)
    if check is not None:
        assert p.returncode == check, f"{args}: rc {p.returncode}\n{p.stdout}\n{p.stderr}"
    return p


@pytest.fixture(scope="module", params=["pty", pytest.param("qemu", marks=[pytest.mark.qemu, pytest.mark.arm])])
def board(request):
    """(kind, port) of a running board: `wmrtrack board --pty` or `--qemu`."""
    if request.param == "qemu":
        require_tool("qemu-system-arm")
        require_tool("arm-none-eabi-gcc")
    proc = subprocess.Popen([str(WMRTRACK), "board", f"--{request.param}"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    port = proc.stdout.readline().strip()
    assert port, proc.stderr.read()
    if request.param == "pty":
        assert Path(port).exists() and port.startswith("/dev/pts/")
    else:
        assert port.startswith("socket://127.0.0.1:")
    yield request.param, port
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def test_hello_describes_the_board(board):
    kind, port = board
    out = wmr("hello", "--port", port, check=0).stdout
    assert "protocol 5" in out and "same as this host" in out and "period           10000 us (100 Hz)" in out
    # the firmware's version in HELLO is the package's (`wmrtrack --version`), not a number of its own
    assert f"firmware         version {wmrtrack.__version__}, protocol 5" in out
    assert "this host is wmrtrack" not in out
    missing = next(line for line in out.splitlines() if line.startswith("missing"))
    assert "MPU-9150 not answering on I2C" in missing
    if kind == "qemu":
        # the image users flash, on an emulator that models none of these
        assert "board            stm32f407" in out and "460800 baud" in out
        for what in ("clock control (RCC)", "DWT cycle counter", "encoder timers", "PWM timer (TIM1)", "RNG"):
            assert what in missing, what
        assert "input board sensors at the board's tick" in out       # the image boots as on the robot
    else:
        assert "board            host" in out and "no UART" in out


def test_params_is_a_scenario_file_that_reads_back_to_the_same_bits(board, tmp_path):
    _, port = board
    wmr("configure", "--port", port, "--scenario", "figure8", check=0)
    out = tmp_path / "board.toml"
    assert "wrote" in wmr("params", "--port", port, "--out", out, check=0).stdout
    sc = load_scenario(out)
    want = values_from_c("PARAMS", make_config(load(), load_scenario("figure8").controller,
                                               load_scenario("figure8").reference))
    got = values_from_c("PARAMS", make_config(load(), sc.controller, sc.reference))
    for f in MESSAGES["PARAMS"].fields:
        a, b = np.asarray(want[f.name]), np.asarray(got[f.name])
        assert a.tobytes() == b.tobytes(), f.name
    assert wmr("sim", "--scenario", out, "--duration", "1", "--quiet", check=0).returncode == 0


def test_configure_names_the_parameter_the_board_refuses(board, tmp_path):
    """A scenario the host accepts but the board does not: a control period other than
    the board's 10 ms."""
    _, port = board
    s = tmp_path / "fast.toml"
    s.write_text('[scenario]\nextends = "paper"\n[controller]\nTs = 0.005\n')
    p = wmr("configure", "--port", port, "--scenario", s, check=1)
    assert "SET_PARAMS refused: invalid parameter (Ts" in p.stderr


def test_start_stop_reset_and_a_refused_start(board):
    kind, port = board
    wmr("configure", "--port", port, "--scenario", "paper", check=0)
    if kind == "qemu":
        # the image boots with the board's sensors: without IMU, encoders and PWM it refuses
        p = wmr("start", "--port", port, check=1)
        assert "not ready (missing: MPU-9150" in p.stderr and "PWM timer (TIM1)" in p.stderr
    p = wmr("stop", "--port", port, check=0)
    assert "stopped: ACK, and HEARTBEAT reports PWM 0 / 0" in p.stdout
    assert "fault cleared" in wmr("reset", "--port", port, check=0).stdout


@pytest.mark.slow
def test_run_with_a_capture_then_info_export_and_replay(board, tmp_path):
    kind, port = board
    cap = tmp_path / "run.cap"
    p = wmr("run", "--port", port, "--scenario", "paper", "--duration", "3", "--input", "sensors", check=1)
    assert "not ready (missing: MPU-9150" in p.stderr            # nothing feeds its sensors
    p = wmr("run", "--port", port, "--scenario", "paper-sensors", "--duration", "3", "--input", "frames",
            "--link-timeout", "2000", "--capture", cap, check=0)
    assert "stopped, outputs at zero (HEARTBEAT)" in p.stdout and "position error" in p.stderr
    info = wmr("info", cap, check=0).stdout
    assert "SENSOR_FRAME 400" in info and "STEP_RESULT 400" in info       # 100 calibration + 300 steps
    assert "HELLO (the board's last)" in info and "PARAMS (the last of" in info
    assert "undecodable frames: none" in info
    assert "lost by sequence numbers 0" in info
    p = wmr("replay", cap, check=0)
    assert "replay bit-exact: 400 steps x 48 fields" in p.stdout
    cols = read_run(Path(wmr("export", cap, "--out", tmp_path / "r.csv", check=0).stdout.split()[1].rstrip(":")))
    assert len(cols["k"]) == 400
    capture = read_capture(cap)
    for name in ("HELLO", "HEARTBEAT", "PARAMS", "SENSOR_FRAME", "STEP_RESULT", "ACK", "SET_PARAMS"):
        for suffix in ("csv", "npz"):
            out = tmp_path / f"{name}.{suffix}"
            p = wmr("export", cap, "--type", name, "--frames", "--out", out, check=0)
            assert f"{name} frames" in p.stdout
        a = np.load(tmp_path / f"{name}.npz")
        assert list(a) == ["t", "origin", "frame_seq", *(f.name for f in MESSAGES[name].fields)]
        assert len(a["t"]) > 0 and np.all(np.diff(a["t"]) >= 0)
    hb = np.load(tmp_path / "HEARTBEAT.npz")
    assert set(hb["mode"]) <= {"IDLE", "RUN", "FAULT"} and hb["origin"][0] == "board"
    sf = np.load(tmp_path / "SENSOR_FRAME.npz")
    assert set(sf["origin"]) == {"host"} and len(sf["t"]) == 400
    assert capture.meta["port"] == port
    p = wmr("export", cap, "--type", "FAULT", "--out", tmp_path / "f.csv", check=2)
    assert "no FAULT frames" in p.stderr
    _check_capture_as_mcap(cap, capture, tmp_path)


def _check_capture_as_mcap(cap, capture, tmp_path):
    """`export --format mcap`: every frame that decodes on its type's topic by side, read
    back with the mcap reader and mcap_ros2's decoder, each field equal to the frame's."""
    from wmrtrack.analysis.mcap_log import read_messages, ros_name
    from wmrtrack.boards.capture import decoded, message_columns
    p = wmr("export", cap, "--out", tmp_path / "all.mcap", check=0)
    assert p.stdout.startswith(f"wrote {tmp_path / 'all.mcap'}:")
    got: dict[str, list] = {}
    for topic, schema, t, m in read_messages(tmp_path / "all.mcap"):
        got.setdefault(topic, []).append((schema, t, m))
    want: dict[str, int] = {}
    for _, origin, m in decoded(capture):
        if not isinstance(m, Exception):
            want[f"/{origin}/{m.name.lower()}"] = want.get(f"/{origin}/{m.name.lower()}", 0) + 1
    assert {t: len(v) for t, v in got.items() if t.startswith(("/board/", "/host/"))} == want
    sr = message_columns(capture, "STEP_RESULT")
    board = sr["origin"] == "board"
    msgs = [m for _, _, m in got["/board/step_result"]]
    assert len(msgs) == int(board.sum()) == 400
    for f in MESSAGES["STEP_RESULT"].fields:
        mine = np.array([getattr(m, ros_name(f.name)) for m in msgs])
        theirs = sr[f.name][board]
        if theirs.dtype == np.float32:      # float32 in, float64 on the wire, the same bits back
            assert np.array_equal(mine.astype(np.float32).view(np.uint32), theirs.view(np.uint32)), f.name
        else:
            assert np.array_equal(mine, theirs), f.name
    assert [m.pose.pose.position.x for _, _, m in got["/estimate"]] == [float(v) for v in sr["meas_x"][board]]
    assert len(got["/cmd_vel"]) == 400 and "/odom" not in got     # a board's link has no true pose
    # /tf: the estimate (no true pose on the link), odom -> base_link
    tf = [m.transforms for _, _, m in got["/tf"]]
    assert all(len(t) == 1 and t[0].header.frame_id == "odom" and t[0].child_frame_id == "base_link" for t in tf)
    assert [t[0].transform.translation.x for t in tf] == [float(v) for v in sr["meas_x"][board]]
    stamps = [t for _, t, _ in got["/board/step_result"]]
    assert stamps == sorted(stamps) and stamps[0] >= min(t for t, _, _ in capture.records)
    # the run's view too, so that metrics (and plot, compare) read the export as they read a run
    assert [t for _, t, _ in got["/wmrtrack/step"]] == stamps
    export = tmp_path / "run.npz"
    wmr("export", cap, "--out", export, check=0)
    both = json.loads(wmr("metrics", tmp_path / "all.mcap", export, "--json", check=0).stdout)
    assert both["all"] == both["run"] and both["all"]["steps"] == 400


def test_a_fault_ends_the_run_by_name_and_the_capture_is_kept(board, tmp_path):
    """A divergence bound the standing robot already breaks (1.2 m from its reference):
    the board faults at the first step; `run` stops, says which fault, exits 1, and the
    capture holds the FAULT; a start is then refused until `reset`."""
    kind, port = board
    s = tmp_path / "tight.toml"
    s.write_text('[scenario]\nextends = "paper"\n[controller.safety]\nmax_position_error = 0.5\n')
    cap = tmp_path / "fault.cap"
    p = wmr("run", "--port", port, "--scenario", s, "--duration", "2", "--input", "frames", "--link-timeout", "2000",
            "--capture", cap, check=1)
    assert "the board faulted at step 0: divergence; stopped, outputs at zero" in p.stderr
    info = wmr("info", cap, check=0).stdout
    assert "FAULT at step 0: divergence" in info
    p = wmr("run", "--port", port, "--scenario", "paper", "--duration", "1", "--input", "frames", check=1)
    assert "the board is in FAULT (divergence): `wmrtrack stop` or `wmrtrack reset` it first" in p.stderr
    p = wmr("start", "--port", port, check=1)
    assert "fault latched: reset first (divergence)" in p.stderr
    wmr("reset", "--port", port, check=0)


def test_ctrl_c_stops_the_board_and_keeps_the_capture(board, tmp_path):
    _, port = board
    cap = tmp_path / "int.cap"
    proc = subprocess.Popen([str(WMRTRACK), "run", "--port", port, "--scenario", "paper", "--duration", "60",
                             "--input", "frames", "--link-timeout", "2000", "--capture", str(cap)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not cap.exists() or cap.stat().st_size < 20_000):
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "stopped, outputs at zero (HEARTBEAT)" in out
    assert "replay bit-exact" in wmr("replay", cap, check=0).stdout
    os.remove(cap)


def test_export_gives_every_type_in_physical_units(tmp_path):
    """A capture of the host board's own output (sensors mode, a fault record from the
    boot before): TELEMETRY's fixed-point fields come out in metres and radians equal to
    the board's float32 values to their scale, LOG's text and FAULT's reason as text,
    enumerations by name; STEP_RESULT floats with their float32 bits."""
    from wmrtrack.boards.host_app import HostApp
    from wmrtrack.proto import codec
    from wmrtrack.boards.capture import CaptureWriter, message_columns
    b = HostApp(step_results=1)
    b.lib.host_set_fault_record(3, 0x0800_1234, 0x0800_0101)
    b.boot()
    b.tick(30)
    b.send("SET_MODE", mode=1)          # a start without a calibrated gyro: refused, or a fault
    b.tick(10)
    path = tmp_path / "host.cap"
    buf = b.ffi.new("uint8_t[]", 1 << 20)
    n = b.lib.host_link_pop(buf, 1 << 20)
    data = bytes(b.ffi.buffer(buf, n))
    frames, _ = codec.Splitter().feed(data)
    with CaptureWriter(path, {"port": "host board"}) as w:
        for i, f in enumerate(frames):
            w.write(1_000_000 * i, f)
    cap = read_capture(path)
    log = message_columns(cap, "LOG")
    assert str(log["text"][0]).startswith("hardfault pc=08001234") and log["origin"][0] == "board"
    tel = message_columns(cap, "TELEMETRY")
    res = {int(k): i for i, k in enumerate(message_columns(cap, "STEP_RESULT")["k"])}
    sr = message_columns(cap, "STEP_RESULT")
    assert len(tel["k"]) >= 10 and set(tel["mode"]) <= {"IDLE", "RUN", "FAULT"}
    for i, k in enumerate(tel["k"]):
        j = res[int(k)]
        assert abs(tel["v"][i] - sr["meas_v"][j]) <= 0.0005 + 1e-7           # scale 1 mm/s
        assert abs(tel["theta"][i] - sr["meas_theta"][j]) <= 0.00005 + 1e-7  # scale 1e-4 rad
    assert sr["xr"].dtype == np.float32
    for name in ("TELEMETRY", "LOG", "HELLO", "HEARTBEAT", "STEP_RESULT"):
        out = tmp_path / f"{name}.csv"
        wmr("export", path, "--type", name, "--frames", "--out", out, check=0)
        header = out.read_text().splitlines()[0].split(",")
        assert header == ["t", "origin", "frame_seq", *(f.name for f in MESSAGES[name].fields)]
    rows = (tmp_path / "STEP_RESULT.csv").read_text().splitlines()
    xr = [np.float32(r.split(",")[3 + [f.name for f in MESSAGES["STEP_RESULT"].fields].index("xr")]) for r in rows[1:]]
    assert np.array_equal(np.array(xr, np.float32).view(np.uint32), sr["xr"].view(np.uint32))   # bit for bit


@pytest.mark.arm
@pytest.mark.qemu
def test_a_pil_capture_replays_bit_for_bit(tmp_path):
    """`wmrtrack pil --capture` on QEMU records both directions; `replay` re-runs the
    host's SENSOR_FRAMEs through the C core against the image's STEP_DIGESTs."""
    require_tool("qemu-system-arm")
    require_tool("arm-none-eabi-gcc")
    cap = tmp_path / "pil.cap"
    p = wmr("pil", "--scenario", "paper-sensors", "--duration", "2", "--capture", cap, check=0)
    assert "bit-exact: 300 steps" in p.stdout
    assert "replay bit-exact: 300 steps x 48 fields (300 by their STEP_DIGEST)" in wmr("replay", cap, check=0).stdout
    info = wmr("info", cap, check=0).stdout
    assert "board            stm32f407" in info and "LOG 1" in info          # the calibration LOG at boot
    assert "sent by the host:" in info and "SENSOR_FRAME 300" in info

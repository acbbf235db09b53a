"""MCAP files (ROS 2 profile) of runs and sweeps, read back with the `mcap` reader and
mcap_ros2's decoder: an implementation independent of the encoder that wrote them.
(Captures exported as MCAP: tests/test_operate.py, on the host board and on QEMU.)"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import wmrtrack
from conftest import WMRTRACK
from wmrtrack.analysis.mcap_log import (MSGDEFS, ODOMETRY, TWIST, McapFileError, Table, metadata, read_messages,
                                        ros_name)
from wmrtrack.analysis.runio import COLUMNS, RunFileError, read_run


def wmr(*args):
    p = subprocess.run([str(WMRTRACK), *map(str, args)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return p


def _yaw(q) -> float:
    return 2.0 * np.arctan2(q.z, q.w)


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """The same 3 s run as NPZ (the reference) and as MCAP."""
    d = tmp_path_factory.mktemp("mcap")
    for suffix in ("npz", "mcap"):
        wmr("sim", "--scenario", "field", "--duration", "3", "--out", d / f"run.{suffix}", "--quiet")
    return read_run(d / "run.npz"), d / "run.mcap"


@pytest.mark.slow
def test_a_run_reads_back_column_for_column_bit_for_bit(paper_run):
    npz, mcap = paper_run
    back = read_run(mcap)
    assert tuple(back) == COLUMNS
    for c in COLUMNS:
        a, b = np.asarray(npz[c]), np.asarray(back[c])
        if a.dtype.kind == "f":
            assert np.array_equal(a.view(np.uint64), b.view(np.uint64)), c       # the bit patterns
        else:
            assert np.array_equal(a, b), c


def test_a_run_holds_the_pose_the_reference_and_the_command_as_ros2_messages(paper_run):
    npz, mcap = paper_run
    by_topic: dict[str, list] = {}
    for topic, schema, t, m in read_messages(mcap):
        by_topic.setdefault(topic, []).append((schema, t, m))
    assert sorted(by_topic) == ["/cmd_vel", "/estimate", "/odom", "/reference", "/tf", "/wmrtrack/step"]
    n = len(npz["k"])
    assert all(len(v) == n for v in by_topic.values())
    assert {s for s, _, _ in by_topic["/odom"]} == {"nav_msgs/msg/Odometry"}
    assert {s for s, _, _ in by_topic["/cmd_vel"]} == {"geometry_msgs/msg/Twist"}
    assert {s for s, _, _ in by_topic["/reference"]} == {"geometry_msgs/msg/PoseStamped"}
    ns = np.round(npz["t"] * 1e9).astype(np.int64)
    for i, (_, t, m) in enumerate(by_topic["/odom"]):
        assert t == ns[i] and m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == ns[i]
        assert m.header.frame_id == "odom" and m.child_frame_id == "base_link"
        assert m.pose.pose.position.x == npz["x"][i] and m.pose.pose.position.y == npz["y"][i]
        assert abs(_yaw(m.pose.pose.orientation) - npz["theta"][i]) < 1e-12
        assert m.twist.twist.linear.x == npz["v"][i] and m.twist.twist.angular.z == npz["omega"][i]
    for i, (_, _, m) in enumerate(by_topic["/estimate"]):
        assert m.pose.pose.position.x == npz["meas_x"][i] and m.twist.twist.linear.x == npz["meas_v"][i]
    for i, (_, _, m) in enumerate(by_topic["/cmd_vel"]):
        assert m.linear.x == npz["vK"][i] and m.angular.z == npz["omegaK"][i]
    for i, (_, _, m) in enumerate(by_topic["/reference"]):
        assert m.pose.position.x == npz["xr"][i] and abs(_yaw(m.pose.orientation) - npz["thetar"][i]) < 1e-6
    # /tf: the true pose, odom -> base_link, for a 3D panel without configuration
    assert {s for s, _, _ in by_topic["/tf"]} == {"tf2_msgs/msg/TFMessage"}
    for i, (_, t, m) in enumerate(by_topic["/tf"]):
        (tr,) = m.transforms
        assert t == ns[i] and tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec == ns[i]
        assert (tr.header.frame_id, tr.child_frame_id) == ("odom", "base_link")
        assert (tr.transform.translation.x, tr.transform.translation.y) == (npz["x"][i], npz["y"][i])
        assert abs(_yaw(tr.transform.rotation) - npz["theta"][i]) < 1e-12
    meta = metadata(mcap)
    assert meta == {"version": wmrtrack.__version__, "kind": "run", "scenario": "field", "model": "f32",
                    "start_ns": "0"}


def test_the_estimate_carries_the_ekfs_covariance_of_the_pose_where_odometry_puts_it(paper_run):
    """/estimate's pose.covariance (6 x 6 row-major: x, y, z, roll, pitch, yaw) holds the
    EKF's P of x, y and theta, symmetric, at the entries geometry_msgs/PoseWithCovariance defines; the
    values are the controller's own P after each step (the same run, in this process)."""
    from wmrtrack.harness.closed_loop import run
    from wmrtrack.scenario import load_scenario, with_duration
    npz, mcap = paper_run
    cov = np.array([m.pose.covariance for topic, _, _, m in read_messages(mcap) if topic == "/estimate"])
    rec = run(with_duration(load_scenario("field"), 3.0), "f32").robot(0)
    assert np.array_equal(cov[:, 0], rec["cov_xx"]) and np.array_equal(cov[:, 7], rec["cov_yy"])
    assert np.array_equal(cov[:, 35], rec["cov_thetatheta"])
    for a, b, c in ((1, 6, "cov_xy"), (5, 30, "cov_xtheta"), (11, 31, "cov_ytheta")):
        assert np.array_equal(cov[:, a], rec[c]) and np.array_equal(cov[:, b], rec[c])
    unused = [i for i in range(36) if i not in (0, 1, 5, 6, 7, 11, 30, 31, 35)]
    assert not cov[:, unused].any()
    late = cov[len(cov) // 2:]
    # a filter that has fused UWB fixes: positive variances, below the one it gives each fix
    # (frontend.ekf_uwb_sd, 0.05 m by default and in field)
    assert np.all(late[:, [0, 7, 35]] > 0) and np.all(late[:, [0, 7]] < 0.05 ** 2)
    odom = np.array([m.pose.covariance for topic, _, _, m in read_messages(mcap) if topic == "/odom"])
    assert not odom.any()                            # the true pose: no uncertainty given


def test_a_run_starts_at_the_documented_epoch_or_at_the_start_time_given(tmp_path):
    from datetime import datetime, timezone
    wmr("sim", "--scenario", "paper", "--duration", "0.5", "--model", "c", "--out", tmp_path / "a.mcap",
        "--start-time", "2026-12-23T10:00:00+01:00", "--quiet")
    start = int(datetime(2026, 12, 23, 9, 0, 0, tzinfo=timezone.utc).timestamp()) * 10**9
    odom = [(t, m) for topic, _, t, m in read_messages(tmp_path / "a.mcap") if topic == "/odom"]
    assert odom[0][0] == start and odom[1][0] == start + 10_000_000            # t = 0, then Ts later
    assert odom[0][1].header.stamp.sec == start // 10**9
    assert metadata(tmp_path / "a.mcap")["start_ns"] == str(start)
    for bad, words in (("yesterday", "expected ISO 8601"), ("2026-12-23T10:00:00", "give the zone")):
        p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "0.5", "--out",
                            str(tmp_path / "b.mcap"), "--start-time", bad], capture_output=True, text=True)
        assert p.returncode == 2 and words in p.stderr, p.stderr
    p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "0.5", "--out",
                        str(tmp_path / "b.csv"), "--start-time", "now"], capture_output=True, text=True)
    assert p.returncode == 2 and "give --out FILE.mcap" in p.stderr


def test_the_file_is_of_the_ros2_profile(paper_run):
    from mcap.reader import make_reader
    _, mcap = paper_run
    with open(mcap, "rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert summary.statistics.message_count == 6 * 300


def test_metrics_of_the_mcap_run_are_those_of_the_npz(paper_run, tmp_path):
    _, mcap = paper_run
    npz = mcap.with_suffix(".npz")
    both = json.loads(wmr("metrics", mcap, npz, "--json").stdout)
    assert both["run"] == both["run'"] and both["run"]["steps"] == 300


def _library_encoding(type_name: str, msgdef: str, message: dict) -> bytes:
    """mcap_ros2's own CDR encoding of ``message``: the reference for ours."""
    from mcap_ros2._dynamic import serialize_dynamic
    return serialize_dynamic(type_name, msgdef)[type_name](message)


def test_our_cdr_is_byte_for_byte_the_library_encoders():
    rng = np.random.default_rng(17)
    ns = np.array([0, 10_000_000, 1_234_567_890_123], np.int64)
    vals = {p: rng.standard_normal(3) for p in ("pose.pose.position.x", "pose.pose.orientation.w",
                                                "twist.twist.angular.z")}
    cov = rng.standard_normal((3, 36))
    ours = ODOMETRY.encode(3, {"header.stamp.sec": ns // 10**9, "header.stamp.nanosec": ns % 10**9,
                               "pose.covariance": cov, **vals})
    for i in range(3):
        ref = _library_encoding("nav_msgs/msg/Odometry", MSGDEFS["nav_msgs/msg/Odometry"], {
            "header": {"stamp": {"sec": int(ns[i] // 10**9), "nanosec": int(ns[i] % 10**9)}, "frame_id": "odom"},
            "child_frame_id": "base_link",
            "pose": {"pose": {"position": {"x": vals["pose.pose.position.x"][i], "y": 0.0, "z": 0.0},
                              "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": vals["pose.pose.orientation.w"][i]}},
                     "covariance": cov[i].tolist()},
            "twist": {"twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                                "angular": {"x": 0.0, "y": 0.0, "z": vals["twist.twist.angular.z"][i]}},
                      "covariance": [0.0] * 36}})
        assert ours[i] == ref, i
    twist = TWIST.encode(1, {"linear.x": np.array([0.25]), "angular.z": np.array([-1.5])})[0]
    assert twist == _library_encoding("geometry_msgs/msg/Twist", MSGDEFS["geometry_msgs/msg/Twist"],
                                      {"linear": {"x": 0.25, "y": 0.0, "z": 0.0},
                                       "angular": {"x": 0.0, "y": 0.0, "z": -1.5}})
    # a table: integers, floats, then strings of every length mod 4 (the padding between them)
    cols = {"k": np.array([1, -2, 3, 4]), "dutyL": np.array([0.5, np.nan, -0.0, 1e-300]),
            "mode": np.array(["RUN", "IDLE", "", "FAULT"]), "fault": np.array(["", "ab", "abc", "divergence"])}
    table = Table(cols)
    assert [n for _, n, _ in table.fields] == ["k", "duty_l", "mode", "fault"]
    stamps = np.array([5, 6, 7, 8], np.int64)
    for i, msg in enumerate(table.encode(cols, stamps)):
        ref = _library_encoding("wmrtrack_msgs/msg/T", table.msgdef, {
            "header": {"stamp": {"sec": 0, "nanosec": int(stamps[i])}, "frame_id": "odom"},
            "k": int(cols["k"][i]), "duty_l": float(cols["dutyL"][i]), "mode": str(cols["mode"][i]),
            "fault": str(cols["fault"][i])})
        assert msg == ref, i


def test_ros_names_are_lower_snake_case_and_refuse_what_cannot_be_one():
    assert [ros_name(c) for c in ("omegaK", "dutyL", "w_z1", "meas_theta", "Ts", "fe_P00")] == \
        ["omega_k", "duty_l", "w_z1", "meas_theta", "ts", "fe_p00"]
    for bad in ("_x", "a__b", "1x", "x-y"):
        with pytest.raises(ValueError):
            ros_name(bad)
    assert len({ros_name(c) for c in COLUMNS}) == len(COLUMNS)     # no two columns collide


def test_a_sweep_as_mcap_has_a_topic_per_controller_with_every_run(tmp_path):
    out, js = tmp_path / "s.mcap", tmp_path / "s.json"
    args = ["sweep", "--scenario", "paper", "--runs", "3", "--duration", "0.5", "--vary", "m=±10%,seed",
            "--controllers", "dcl,kin-pi", "--executor", "serial", "--quiet"]
    wmr(*args, "--out", out)
    wmr(*args, "--out", js)
    doc = json.loads(js.read_text())
    got: dict[str, list] = {}
    for topic, schema, t, m in read_messages(out):
        assert schema == "wmrtrack_msgs/msg/SweepRun"
        got.setdefault(topic, []).append((t, m))
    assert sorted(got) == ["/sweep/dcl", "/sweep/kin-pi"]
    for ctrl in ("dcl", "kin-pi"):
        assert [t for t, _ in got[f"/sweep/{ctrl}"]] == [0, 10**9, 2 * 10**9]
        for (_, m), draw, metric in zip(got[f"/sweep/{ctrl}"], doc["draws"], doc["metrics"][ctrl]):
            assert m.run == draw["index"] and m.m == draw["m"] and m.sensor_seed == draw["sensor_seed"]
            assert m.final_mode == metric["final_mode"] and m.steps == metric["steps"]
            assert m.true_xe_std == metric["true_xe_std"]
            assert np.isnan(m.xe_std_late) and metric["xe_std_late"] is None     # no late window in 0.5 s
    assert metadata(out)["kind"] == "sweep" and metadata(out)["runs"] == "3"


def test_a_damaged_mcap_is_refused_by_name(paper_run, tmp_path):
    _, mcap = paper_run
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(mcap.read_bytes()[: len(mcap.read_bytes()) // 2])
    with pytest.raises(RunFileError, match="cut.mcap"):
        read_run(bad)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(McapFileError, match="junk.mcap: not a readable MCAP file"):
        list(read_messages(junk))


def test_every_kind_of_file_reads_whole_in_the_mcap_projects_reader_and_foxgloves_decoder(tmp_path, mcap_check):
    """Beyond the Python reader and decoder: the MCAP project's TypeScript library (the one
    Foxglove is built on) reads each kind of file as a stream, every CRC checked, and by
    its index; Foxglove's own ROS 2 parser and CDR deserializer decode every message.
    A run, a sweep and a capture's export: no problem found, the counts the Python
    reader's, and the first and last messages' values the file's own."""
    from wmrtrack.boards.capture import CaptureWriter
    from wmrtrack.boards.cframes import board_stream
    from wmrtrack.proto import codec
    from wmrtrack.scenario import load_scenario
    run = tmp_path / "run.mcap"
    wmr("sim", "--scenario", "field", "--duration", "1", "--model", "c", "--out", run, "--quiet")
    sweep = tmp_path / "sweep.mcap"
    wmr("sweep", "--scenario", "paper", "--runs", "2", "--duration", "0.5", "--controller", "dcl,kin-pi",
        "--executor", "serial", "--quiet", "--out", sweep)
    cap = tmp_path / "c.cap"
    with CaptureWriter(cap, {"port": "test"}) as w:
        for i, f in enumerate(codec.Splitter().feed(board_stream(load_scenario("paper"), steps=30))[0]):
            w.write(1_000_000_000 + i * 10_000_000, f)
    export = tmp_path / "capture.mcap"
    wmr("export", cap, "--out", export)
    reports = {}
    for path in (run, sweep, export):
        p = subprocess.run([*mcap_check, str(path)], capture_output=True, text=True, timeout=120)
        report = json.loads(p.stdout)
        assert p.returncode == 0 and report["problems"] == [], (path.name, report["problems"], p.stderr)
        assert report["header"]["profile"] == "ros2"
        counts: dict[str, int] = {}
        for topic, _, _, _ in read_messages(path):
            counts[topic] = counts.get(topic, 0) + 1
        assert {t: v["count"] for t, v in report["topics"].items()} == counts, path.name
        reports[path.name] = report["topics"]
    cols = read_run(run)
    odom = reports["run.mcap"]["/odom"]
    assert odom["first"]["message"]["pose"]["pose"]["position"]["x"] == cols["x"][0]
    assert odom["last"]["message"]["twist"]["twist"]["linear"]["x"] == cols["v"][-1]
    assert int(odom["last"]["logTime"]) == round(cols["t"][-1] * 1e9)
    tf = reports["run.mcap"]["/tf"]["last"]["message"]["transforms"][0]
    assert (tf["child_frame_id"], tf["transform"]["translation"]["y"]) == ("base_link", cols["y"][-1])
    step = reports["run.mcap"]["/wmrtrack/step"]["last"]["message"]
    assert int(step["k"]) == cols["k"][-1] and step["duty_l"] == cols["dutyL"][-1] and step["mode"] == cols["mode"][-1]
    assert set(reports["sweep.mcap"]) == {"/sweep/dcl", "/sweep/kin-pi"}
    assert reports["sweep.mcap"]["/sweep/dcl"]["count"] == 2
    assert reports["capture.mcap"]["/wmrtrack/step"]["count"] == reports["capture.mcap"]["/board/step_result"]["count"]

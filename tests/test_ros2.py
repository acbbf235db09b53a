"""ROS 2 over DDS without ROS: `sim --ros2` publishes rt/odom, rt/tf, rt/cmd_vel and
rt/wmrtrack/step under ROS 2's names and types; a Cyclone DDS subscriber here, with the
same IDL types, takes every sample and holds it to the run file the same command wrote.
Cyclone is configured for the loopback interface alone, without multicast (the peer
127.0.0.1), on a domain of the test's own: nothing leaves this machine."""

from __future__ import annotations

import os
import subprocess
import time

import numpy as np
import pytest

from conftest import WMRTRACK
from wmrtrack.analysis.runio import read_run

LOOPBACK = ("<CycloneDDS><Domain><General><Interfaces><NetworkInterface name='lo'/></Interfaces>"
            "<AllowMulticast>false</AllowMulticast></General><Discovery><Peers><Peer address='127.0.0.1'/></Peers>"
            "<ParticipantIndex>auto</ParticipantIndex></Discovery></Domain></CycloneDDS>")
DOMAIN = 97                                # (not 0: a ROS 2 machine's default)


@pytest.fixture(scope="module")
def dds():
    os.environ["CYCLONEDDS_URI"] = LOOPBACK          # before this process's first participant
    from cyclonedds.domain import DomainParticipant
    return DomainParticipant(DOMAIN)


def _reader_qos():
    """The publishers' QoS (ROS 2's default: reliable, keep last 10) on the subscriber's
    side but a deep history of its own: DDS delivers into it on its own threads, so how
    often the test's loop takes the samples does not decide what it gets (with 10, a test
    process slowed by a loaded machine lost samples: 54 of 100 in one CI run)."""
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.util import duration
    return Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.Durability.Volatile,
               Policy.History.KeepLast(10000))


def test_sim_publishes_ros2_topics_whose_samples_are_the_run_file_in_the_mcap_files_cdr(dds, tmp_path):
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from wmrtrack.analysis.mcap_log import _odometry
    from wmrtrack.analysis.runio import blank_row
    from wmrtrack.live.ros2 import _idl, ros2_qos, step_type
    T = _idl()
    template = {c: np.asarray([v]) for c, v in blank_row().items()}
    readers = {name: DataReader(dds, Topic(dds, name, typ, qos=ros2_qos()), qos=_reader_qos())
               for name, typ in (("rt/odom", T["Odometry_"]), ("rt/tf", T["TFMessage_"]), ("rt/cmd_vel", T["Twist_"]),
                                 ("rt/wmrtrack/step", step_type(template)))}
    out = tmp_path / "run.npz"
    env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK, ROS_DOMAIN_ID=str(DOMAIN))
    sim = subprocess.Popen([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "1", "--model", "c", "--out",
                            str(out), "--ros2", "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    got: dict[str, list] = {name: [] for name in readers}
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            for name, r in readers.items():
                got[name] += r.take(N=100)
            if sim.poll() is not None and all(len(v) >= 100 for v in got.values()):
                break
            time.sleep(0.01)
        for name, r in readers.items():
            got[name] += r.take(N=1000)
        _, stderr = sim.communicate(timeout=30)
    finally:
        sim.kill()
    from cyclonedds.internal import InvalidSample
    # (the writers' end reaches a reader as an invalid sample, a change of the instance's state)
    got = {name: [s for s in v if not isinstance(s, InvalidSample)] for name, v in got.items()}
    assert sim.returncode == 0, stderr
    assert "publishing on ROS 2 over DDS (domain 97" in stderr and "streamed 100 steps to ROS 2" in stderr
    cols = read_run(out)
    n = len(cols["k"])
    assert {name: len(v) for name, v in got.items()} == {name: n for name in readers}   # reliable: every one
    odom = got["rt/odom"]
    assert [o.pose.pose.position.x for o in odom] == list(cols["x"])
    assert [o.twist.twist.angular.z for o in odom] == list(cols["omega"])
    assert all(o.header.frame_id == "odom" and o.child_frame_id == "base_link" for o in odom)
    stamps = np.array([o.header.stamp.sec * 10**9 + o.header.stamp.nanosec for o in odom], np.int64)
    assert np.all(np.diff(stamps) == 10_000_000)
    assert [tf.transforms[0].transform.translation.y for tf in got["rt/tf"]] == list(cols["y"])
    assert [c.linear.x for c in got["rt/cmd_vel"]] == list(cols["vK"])
    steps = got["rt/wmrtrack/step"]
    assert [s.k for s in steps] == list(cols["k"]) and [s.duty_r for s in steps] == list(cols["dutyR"])
    # the bytes on the wire are the MCAP files' CDR for the same message
    o = odom[-1]
    ns = o.header.stamp.sec * 10**9 + o.header.stamp.nanosec
    theta = 2 * np.arctan2(o.pose.pose.orientation.z, o.pose.pose.orientation.w)
    mcap = _odometry(np.array([ns]), np.array([o.pose.pose.position.x]), np.array([o.pose.pose.position.y]),
                     np.array([theta]), np.array([o.twist.twist.linear.x]), np.array([o.twist.twist.angular.z]))[0]
    o.pose.pose.orientation.z, o.pose.pose.orientation.w = np.sin(theta / 2), np.cos(theta / 2)
    assert o.serialize() == mcap


def test_a_domain_outside_ros2s_range_is_refused_by_name():
    env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK, ROS_DOMAIN_ID="500")
    p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "0.1", "--ros2"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "ROS_DOMAIN_ID='500': expected 0 .. 232" in p.stderr, p.stderr


def test_run_publishes_a_boards_step_results_as_the_estimate(dds, tmp_path):
    """`run --ros2` against the host board: rt/odom is the pose its STEP_RESULTs carry (the
    estimate: no true pose on a link), equal to the capture the same run recorded."""
    from cyclonedds.internal import InvalidSample
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from conftest import virtual_board
    from wmrtrack.boards.capture import message_columns, read_capture
    from wmrtrack.live.ros2 import _idl, ros2_qos
    T = _idl()
    reader = DataReader(dds, Topic(dds, "rt/odom", T["Odometry_"], qos=ros2_qos()), qos=_reader_qos())
    cap = tmp_path / "run.cap"
    env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK, ROS_DOMAIN_ID=str(DOMAIN))
    got = []
    with virtual_board() as (port, _):
        # 3 s of results: what a late match loses (DDS discovery, slower on a loaded
        # machine) is a small part of them, the rest arrives whole into the deep history
        run = subprocess.Popen([str(WMRTRACK), "run", "--port", f"socket://127.0.0.1:{port}", "--scenario", "paper",
                                "--duration", "3", "--input", "frames", "--capture", str(cap), "--ros2"], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 60
            while run.poll() is None and time.monotonic() < deadline:
                got += reader.take(N=100)
                time.sleep(0.01)
            _, stderr = run.communicate(timeout=30)
            got += reader.take(N=1000)
        finally:
            run.kill()
    assert run.returncode == 0, stderr
    odom = [o for o in got if not isinstance(o, InvalidSample)]
    sr = message_columns(read_capture(cap), "STEP_RESULT")
    board = sr["meas_x"][sr["origin"] == "board"]
    # a run waits for nobody, and ROS 2's default QoS keeps the last 10: what a subscriber
    # that matched a moment after the start takes is the capture's results, in their order
    # (a subsequence: exactly their values), most of them
    want = iter(float(v) for v in board)
    assert all(any(o.pose.pose.position.x == v for v in want) for o in odom), "not the capture's, in order"
    assert len(odom) > 0.8 * len(board), (len(odom), len(board))

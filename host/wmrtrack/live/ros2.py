"""ROS 2, live, without ROS on the host: `--ros2` on `sim`, `hil`, `run` and `board`
publishes on DDS (Eclipse Cyclone DDS, PyPI's ``cyclonedds``) under ROS 2's naming, so
that ``ros2 topic echo /odom`` on a ROS 2 machine of the same network and domain sees it:

    rt/odom            nav_msgs::msg::dds_::Odometry_         the true pose (sim), else the estimate
    rt/tf              tf2_msgs::msg::dds_::TFMessage_        odom -> base_link, the same pose
    rt/cmd_vel         geometry_msgs::msg::dds_::Twist_       the outer loop's command
    rt/wmrtrack/step   wmrtrack_msgs::msg::dds_::Step_        every column of the run file

The types are the standard ROS 2 messages (the ``rmw`` DDS names: topic ``rt/`` + the
ROS name, type ``pkg::msg::dds_::Type_``) written here as IDL structs, serialized by
Cyclone as XCDR1, little-endian: the same CDR bytes as the MCAP files' messages (which
tests/test_ros2.py checks against mcap_ros2's decoder). The QoS is ROS 2's default for
topics: reliable, volatile, keep last 10. Written for ROS 2 Humble and Jazzy with
rmw_cyclonedds_cpp (the names and types are the same with rmw_fastrtps_cpp, which
interoperates over DDS); no ROS 2 machine has checked it here: the tests subscribe with
the same IDL types over the loopback interface only.

The domain is ROS_DOMAIN_ID's (0 by default), and Cyclone's configuration is the user's
own (CYCLONEDDS_URI: which interfaces, multicast or peers). A simulation waits for a
subscriber to match before it runs (a late one would miss the start), then keeps the
pace of real time; a board's frames are published as they come.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from types import new_class

import numpy as np

from ..config import ConfigError

_types: dict = {}


def _idl():
    """The standard ROS 2 types as IDL (ros2_idl.py: module-level, as cyclonedds resolves them)."""
    if not _types:
        from . import ros2_idl
        _types.update({k: getattr(ros2_idl, k) for k in dir(ros2_idl) if k.endswith("_")})
    return _types


def step_type(cols: dict):
    """wmrtrack_msgs::msg::dds_::Step_: a Header, then one field per column, as the MCAP
    files' wmrtrack_msgs/msg/Step (analysis/mcap_log.Table: numbers first, then names)."""
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl import types as t

    from ..analysis.mcap_log import Table
    key = "Step_"
    if key not in _types:
        from . import ros2_idl
        idl = {"float64": t.float64, "int64": t.int64, "string": str}
        fields = [("header", ros2_idl.Header_, field(default_factory=ros2_idl.Header_))]
        fields += [(name, idl[typ], field(default=0 if typ != "string" else ""))
                   for _, name, typ in Table(cols).fields]
        def body(ns):
            # (in ros2_idl's namespace, where cyclonedds looks a field's type up)
            ns["__module__"] = ros2_idl.__name__
            ns["__annotations__"] = {name: typ for name, typ, _ in fields}
            ns.update({name: default for name, _, default in fields})
        _types[key] = dataclass(new_class("Step_", (IdlStruct,), {"typename": "wmrtrack_msgs::msg::dds_::Step_"},
                                          body))
    return _types[key]


def ros2_qos():
    """ROS 2's default QoS for topics (rmw_qos_profile_default): reliable, volatile, keep last 10."""
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.util import duration
    return Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.Durability.Volatile,
               Policy.History.KeepLast(10))


def _stamp(types, ns: int):
    return types["Header_"](stamp=types["Time_"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)),
                            frame_id="odom")


def _yaw(types, theta: float):
    return types["Quaternion_"](z=float(np.sin(theta / 2)), w=float(np.cos(theta / 2)))


class Ros2Stream:
    """DDS writers under ROS 2's names; ``step`` and ``message`` as `live.LiveStream`'s."""

    #: a board's STEP_RESULTs published as the pose (off where the steps publish it: `hil`)
    board_poses = True

    def __init__(self):
        try:
            from cyclonedds.domain import DomainParticipant
        except ImportError as exc:              # (a declared dependency: a broken install)
            raise ConfigError(f"--ros2: Cyclone DDS's Python binding does not load ({exc})") from None
        domain = os.environ.get("ROS_DOMAIN_ID", "0")
        if not domain.isdigit() or not 0 <= int(domain) <= 232:
            raise ConfigError(f"ROS_DOMAIN_ID={domain!r}: expected 0 .. 232 (ROS 2's domains)")
        self.domain = int(domain)
        self.participant = DomainParticipant(self.domain)
        self.where = f"ROS 2 over DDS (domain {self.domain}: rt/odom, rt/tf, rt/cmd_vel, rt/wmrtrack/step)"
        self.announcement = f"publishing on {self.where}"
        self.types = _idl()
        self._writers: dict[str, object] = {}
        self.epoch_ns = time.time_ns()
        self.sent = 0

    def _writer(self, topic: str, typ):
        w = self._writers.get(topic)
        if w is None:
            from cyclonedds.pub import DataWriter
            from cyclonedds.topic import Topic
            w = self._writers[topic] = DataWriter(self.participant, Topic(self.participant, topic, typ,
                                                                            qos=ros2_qos()), qos=ros2_qos())
        return w

    def announce_run(self) -> None:
        """The run's writers made before its first step, so subscribers can match them."""
        from ..analysis.runio import COLUMNS, blank_row
        row = blank_row()
        for topic, typ in (("rt/odom", self.types["Odometry_"]), ("rt/tf", self.types["TFMessage_"]),
                           ("rt/cmd_vel", self.types["Twist_"])):
            self._writer(topic, typ)
        self._writer("rt/wmrtrack/step", step_type({c: np.asarray([row[c]]) for c in COLUMNS}))

    def wait_for_subscriber(self, timeout: float | None = None) -> bool:
        """Until a reader matches one of the run's writers."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while deadline is None or time.monotonic() < deadline:
            if any(w.get_publication_matched_status().current_count for w in self._writers.values()):
                return True
            time.sleep(0.02)
        return False

    def start_run(self, started: float, epoch_ns: int) -> None:
        """The run's clock (``Streams.start_run``): a step is stamped epoch_ns + t."""
        self.epoch_ns = epoch_ns

    def _pose(self, ns: int, x, y, theta, v, omega, vK, omegaK) -> None:
        T = self.types
        odom = T["Odometry_"](header=_stamp(T, ns), child_frame_id="base_link")
        odom.pose.pose.position = T["Point_"](x=float(x), y=float(y))
        odom.pose.pose.orientation = _yaw(T, float(theta))
        odom.twist.twist.linear = T["Vector3_"](x=float(v))
        odom.twist.twist.angular = T["Vector3_"](z=float(omega))
        self._writer("rt/odom", T["Odometry_"]).write(odom)
        tf = T["TransformStamped_"](header=_stamp(T, ns), child_frame_id="base_link",
                                    transform=T["Transform_"](translation=T["Vector3_"](x=float(x), y=float(y)),
                                                              rotation=_yaw(T, float(theta))))
        self._writer("rt/tf", T["TFMessage_"]).write(T["TFMessage_"](transforms=[tf]))
        self._writer("rt/cmd_vel", T["Twist_"]).write(T["Twist_"](linear=T["Vector3_"](x=float(vK)),
                                                                  angular=T["Vector3_"](z=float(omegaK))))

    def step(self, t: float, values: dict) -> None:
        """One simulated step at run time ``t`` (the run file's columns, mode and fault by name)."""
        from ..analysis.mcap_log import Table
        from ..analysis.runio import COLUMNS
        ns = self.epoch_ns + int(round(t * 1e9))
        self._pose(ns, *(values[c] for c in ("x", "y", "theta", "v", "omega", "vK", "omegaK")))
        cols = {c: np.asarray([values[c]]) for c in COLUMNS}
        typ = step_type(cols)
        row = {name: (str(values[c]) if kind == "string" else int(values[c]) if kind == "int64" else float(values[c]))
               for c, name, kind in Table(cols).fields}
        self._writer("rt/wmrtrack/step", typ).write(typ(header=_stamp(self.types, ns), **row))
        self.sent += 1

    def message(self, m) -> None:
        """A board's frame: its STEP_RESULTs as the pose (the estimate) and the command."""
        if m.name != "STEP_RESULT" or not self.board_poses:
            return
        v = m.values
        self._pose(time.time_ns(), v["meas_x"], v["meas_y"], v["meas_theta"], v["meas_v"], v["meas_omega"],
                   v["vK"], v["omegaK"])
        self.sent += 1

    def close(self) -> None:
        from cyclonedds.core import DDSException
        from cyclonedds.util import duration
        for w in self._writers.values():
            try:
                w.wait_for_acks(duration(seconds=1))    # (reliable: what was written reaches the readers)
            except DDSException:                 # (a reader gone before it acknowledged: not ours to fix)
                pass
        self._writers.clear()
        self.participant = None

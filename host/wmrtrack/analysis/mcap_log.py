"""Runs, captures and sweeps as MCAP files of the ROS 2 profile (CDR messages, ``ros2msg``
schemas), the log format Foxglove opens and ``ros2 bag`` reads.

Where a standard ROS 2 message fits, it is used; the rest are wmrtrack's own message
types, one field per column, whose definitions travel in the file (Foxglove decodes
them from there; ROS 2 tools list them, and decode them given the definitions)::

    /odom             nav_msgs/msg/Odometry        the robot's true pose and velocity (simulator)
    /estimate         nav_msgs/msg/Odometry        the pose and velocity the controller used (meas_*),
                                                   with the estimator's covariance of the pose where
                                                   the run has it (x, y, yaw; a board's link has not)
    /reference        geometry_msgs/msg/PoseStamped the reference pose
    /cmd_vel          geometry_msgs/msg/Twist      the outer loop's command (vK, omegaK)
    /tf               tf2_msgs/msg/TFMessage       odom -> base_link: the true pose (a simulated
                                                   run), else the estimate (a board's capture), so
                                                   a 3D panel shows the robot without configuration
    /wmrtrack/step    wmrtrack_msgs/msg/Step       every column of the run file

Time: a run's messages are stamped with its time t from ``start_ns`` (default 0, that is
1970-01-01T00:00:00 UTC plus t: the run's own clock; `sim --start-time` and `hil
--start-time` give another start); a capture's with the host's clock when they were
recorded.

A capture's frames go to ``/board/<type>`` and ``/host/<type>`` by who sent them
(``wmrtrack_msgs/msg/<Type>``, the fields in physical units as `export` writes them),
stamped with the time they were recorded; a sweep's runs to ``/sweep/<controller>``
(``wmrtrack_msgs/msg/SweepRun``: the run's draw and its metrics), one message per run
at t = run index seconds, so a plot over time is a plot over runs.

ROS field names are lower case: a column's camelCase becomes snake_case (``dutyL`` is
``duty_l``); floats are float64 (a float32 value is exact in it and reads back to the
same bits), integers int64, names strings. The file's metadata record ``wmrtrack``
holds what the run was (scenario, model, version).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import numpy as np

from ..version import __version__

FRAME = "odom"            # the world frame of the poses
CHILD = "base_link"       # the robot's frame

_SEP = "\n" + "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id"
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w"
_VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z"
_POSE = "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation"
_TWIST = "MSG: geometry_msgs/Twist\ngeometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular"

#: the standard definitions, with their dependencies as ROS 2 concatenates them
MSGDEFS = {
    "nav_msgs/msg/Odometry": _SEP.join([
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist",
        _HEADER, _TIME,
        "MSG: geometry_msgs/PoseWithCovariance\ngeometry_msgs/Pose pose\nfloat64[36] covariance",
        _POSE, _POINT, _QUAT,
        "MSG: geometry_msgs/TwistWithCovariance\ngeometry_msgs/Twist twist\nfloat64[36] covariance",
        _TWIST, _VECTOR3]),
    "geometry_msgs/msg/PoseStamped": _SEP.join([
        "std_msgs/Header header\ngeometry_msgs/Pose pose", _HEADER, _TIME, _POSE, _POINT, _QUAT]),
    "geometry_msgs/msg/Twist": _SEP.join([
        "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular", _VECTOR3]),
    "tf2_msgs/msg/TFMessage": _SEP.join([
        "geometry_msgs/TransformStamped[] transforms",
        "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/Transform transform",
        _HEADER, _TIME,
        "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
        _VECTOR3, _QUAT]),
}


class McapFileError(ValueError):
    """An MCAP file that is not one of wmrtrack's, or is damaged; names the file."""


def ros_name(column: str) -> str:
    """A column's ROS field name: snake_case, lower case (``omegaK`` -> ``omega_k``)."""
    name = re.sub(r"(?<=[a-z0-9])([A-Z])", r"_\1", column).lower()
    if not re.fullmatch(r"[a-z][a-z0-9_]*", name) or "__" in name or name.endswith("_"):
        raise ValueError(f"column {column!r} has no ROS field name ({name!r})")
    return name


def _ros_type(a: np.ndarray) -> str:
    if a.dtype.kind in "US":
        return "string"
    if a.dtype.kind in "iub":
        return "int64"
    if a.dtype.kind == "f":
        return "float64"
    raise TypeError(f"no ROS type for a column of {a.dtype}")


# ---- CDR ------------------------------------------------------------------------------
# ROS 2 messages are little-endian CDR: a 4-byte encapsulation header, then each field
# aligned to its own size counted from the end of that header. mcap_ros2's encoder does
# this field by field in Python (measured 0.18-0.21 ms a message: about 4 s for the five
# topics of one 40 s run, against 0.5 s in all with this one); the messages here are flat (scalars, fixed arrays, constant strings, and variable strings
# only at the end), so their fixed part is a numpy structured array that encodes every
# message of a table at once. Reading uses mcap_ros2's decoder, an independent
# implementation: the tests' read-back checks this encoder too.

_ENCAPSULATION = b"\x00\x01\x00\x00"       # CDR, little-endian, no options
_NUMERIC = {"float64": "<f8", "int64": "<i8", "int32": "<i4", "uint32": "<u4", "float64[36]": ("<f8", (36,))}


def _align(offset: int, size: int) -> int:
    return -(-offset // size) * size


def _cdr_string(text: str) -> bytes:
    data = text.encode() + b"\0"
    return len(data).to_bytes(4, "little") + data


class FlatCdr:
    """The CDR encoder of a flat message: ``fields`` are (path, ROS type, constant), the
    constant given for the strings of the fixed part (frame ids) and None otherwise;
    strings without a constant must come last (their length varies by message)."""

    def __init__(self, fields: list[tuple[str, str, str | None]]):
        names, formats, offsets, self.tail, self._consts = [], [], [], [], {}
        off = 0
        for path, typ, const in fields:
            if typ == "string" and const is None:
                self.tail.append(path)
                continue
            if self.tail:
                raise ValueError(f"{path}: a fixed field after the variable strings {self.tail}")
            if typ == "string":
                off = _align(off, 4)
                self._consts[path] = _cdr_string(const)
                fmt, size = f"V{len(self._consts[path])}", len(self._consts[path])
            else:
                fmt = _NUMERIC[typ]
                size = np.dtype(fmt).itemsize
                off = _align(off, np.dtype(fmt).base.itemsize)
            names.append(path)
            formats.append(fmt)
            offsets.append(off)
            off += size
        self.fixed_size = off
        self.dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": off})

    def encode(self, n: int, values: dict[str, np.ndarray]) -> list[bytes]:
        """``n`` messages; ``values`` maps a path to its n values (absent numbers are 0)."""
        rows = np.zeros(n, self.dtype)
        for path, const in self._consts.items():
            rows[path] = np.frombuffer(const, dtype=self.dtype[path])[0]
        for path, v in values.items():
            if path not in self.tail:
                rows[path] = v
        fixed = rows.tobytes()
        size = self.fixed_size
        out = []
        for i in range(n):
            msg = bytearray(_ENCAPSULATION)
            msg += fixed[i * size:(i + 1) * size]
            for path in self.tail:
                msg += bytes(_align(len(msg) - 4, 4) - (len(msg) - 4))
                msg += _cdr_string(str(values[path][i]))
            out.append(bytes(msg))
        return out


def _stamp_fields() -> list:
    return [("header.stamp.sec", "int32", None), ("header.stamp.nanosec", "uint32", None),
            ("header.frame_id", "string", FRAME)]


_POSE_FIELDS = [(f"position.{a}", "float64", None) for a in "xyz"] + \
    [(f"orientation.{a}", "float64", None) for a in "xyzw"]
_XYZ = [(f"linear.{a}", "float64", None) for a in "xyz"] + [(f"angular.{a}", "float64", None) for a in "xyz"]
ODOMETRY = FlatCdr(_stamp_fields() + [("child_frame_id", "string", CHILD)]
                   + [(f"pose.pose.{p}", t, c) for p, t, c in _POSE_FIELDS] + [("pose.covariance", "float64[36]", None)]
                   + [(f"twist.twist.{p}", t, c) for p, t, c in _XYZ] + [("twist.covariance", "float64[36]", None)])
POSE_STAMPED = FlatCdr(_stamp_fields() + [(f"pose.{p}", t, c) for p, t, c in _POSE_FIELDS])
# one transform a message: the sequence's length (always 1), then its element, flat
TF_MESSAGE = FlatCdr([("transforms.length", "uint32", None)]
                     + [(f"transforms.0.{p}", t, c) for p, t, c in _stamp_fields()]
                     + [("transforms.0.child_frame_id", "string", CHILD)]
                     + [(f"transforms.0.transform.translation.{a}", "float64", None) for a in "xyz"]
                     + [(f"transforms.0.transform.rotation.{a}", "float64", None) for a in "xyzw"])
TWIST = FlatCdr(list(_XYZ))


def _stamps(ns: np.ndarray) -> dict[str, np.ndarray]:
    return {"header.stamp.sec": ns // 1_000_000_000, "header.stamp.nanosec": ns % 1_000_000_000}


class Table:
    """A message type of one field per column: numbers first (in column order), then the
    names (strings), after a std_msgs/Header."""

    def __init__(self, cols: dict[str, np.ndarray]):
        order = [c for c in cols if _ros_type(cols[c]) != "string"] + [c for c in cols if _ros_type(cols[c]) == "string"]
        self.fields = [(c, ros_name(c), _ros_type(np.asarray(cols[c]))) for c in order]
        if len({n for _, n, _ in self.fields}) != len(self.fields):
            raise ValueError(f"columns {list(cols)} map to the same ROS field names")
        self.msgdef = _SEP.join(["\n".join(["std_msgs/Header header"] + [f"{t} {n}" for _, n, t in self.fields]),
                                 _HEADER, _TIME])
        self.cdr = FlatCdr(_stamp_fields() + [(n, t, None) for _, n, t in self.fields])

    def encode(self, cols: dict[str, np.ndarray], ns: np.ndarray) -> list[bytes]:
        return self.cdr.encode(len(ns), {**_stamps(ns), **{n: np.asarray(cols[c]) for c, n, _ in self.fields}})


class McapLog:
    """An MCAP file being written (ROS 2 profile); leaving the ``with`` finishes it. Give
    it the temporary file of ``runio.atomic_write``, so that an interrupted write leaves
    no file that looks complete."""

    def __init__(self, path: Path, meta: dict[str, str]):
        from mcap.writer import Writer
        self._fh = open(path, "wb")
        self._writer = Writer(self._fh)
        self._writer.start(profile="ros2", library=f"wmrtrack {__version__}")
        self._schemas: dict[str, tuple[int, str]] = {}
        self._writer.add_metadata("wmrtrack", {"version": __version__, **{k: str(v) for k, v in meta.items()}})

    def messages(self, topic: str, type_name: str, msgdef: str, encoded: list[bytes], ns: np.ndarray) -> None:
        """Encoded messages of ``type_name`` on ``topic``, stamped ``ns`` (log and publish time)."""
        if type_name not in self._schemas:
            self._schemas[type_name] = (self._writer.register_schema(type_name, "ros2msg", msgdef.encode()), msgdef)
        schema, defined = self._schemas[type_name]
        if msgdef != defined:
            raise ValueError(f"{type_name}: a second definition in one file ({topic})")
        channel = self._writer.register_channel(topic, "cdr", schema)
        for i, (data, t) in enumerate(zip(encoded, ns)):
            self._writer.add_message(channel, log_time=int(t), data=data, publish_time=int(t), sequence=i)

    def table(self, topic: str, type_name: str, cols: dict[str, np.ndarray], ns: np.ndarray) -> None:
        """One message of ``type_name`` (one field per column) per row, stamped ``ns``."""
        t = Table(cols)
        self.messages(topic, type_name, t.msgdef, t.encode(cols, ns), ns)

    def __enter__(self) -> "McapLog":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._writer.finish()
        finally:
            self._fh.close()


def _yaw(prefix: str, theta) -> dict[str, np.ndarray]:
    """The quaternion fields of a rotation by ``theta`` about z, under ``prefix``."""
    theta = np.asarray(theta, float)
    return {f"{prefix}.z": np.sin(theta / 2), f"{prefix}.w": np.cos(theta / 2)}


#: where the pose covariance's entries go in Odometry's 6 x 6 row-major pose.covariance
#: (x, y, z, roll, pitch, yaw): the planar pose's x, y and yaw; z, roll and pitch 0
_COVARIANCE_AT = {"cov_xx": (0,), "cov_xy": (1, 6), "cov_xtheta": (5, 30), "cov_yy": (7,), "cov_ytheta": (11, 31),
                  "cov_thetatheta": (35,)}


def pose_covariance_matrix(cols: dict[str, np.ndarray], n: int) -> np.ndarray | None:
    """The n x 36 pose.covariance from a record's cov_* columns, or None without them."""
    if not all(c in cols for c in _COVARIANCE_AT):
        return None
    out = np.zeros((n, 36))
    for c, places in _COVARIANCE_AT.items():
        for i in places:
            out[:, i] = np.asarray(cols[c], float)
    return out


def _odometry(ns, x, y, theta, v, omega, covariance=None) -> list[bytes]:
    values = {**_stamps(ns), "pose.pose.position.x": x, "pose.pose.position.y": y,
              **_yaw("pose.pose.orientation", theta), "twist.twist.linear.x": v, "twist.twist.angular.z": omega}
    if covariance is not None:
        values["pose.covariance"] = covariance
    return ODOMETRY.encode(len(ns), values)


def _tf(ns, x, y, theta) -> list[bytes]:
    stamps = _stamps(ns)
    return TF_MESSAGE.encode(len(ns), {"transforms.length": np.ones(len(ns), np.uint32),
                                       "transforms.0.header.stamp.sec": stamps["header.stamp.sec"],
                                       "transforms.0.header.stamp.nanosec": stamps["header.stamp.nanosec"],
                                       "transforms.0.transform.translation.x": x,
                                       "transforms.0.transform.translation.y": y,
                                       **_yaw("transforms.0.transform.rotation", theta)})


def pose_topics(log: McapLog, cols: dict[str, np.ndarray], ns: np.ndarray, truth: bool = True) -> None:
    """/estimate, /reference, /cmd_vel and /tf of a run's (or STEP_RESULTs') columns; /odom
    too when ``truth`` (a simulated run has the true state; a board's link does not), and
    /tf is then the true pose, else the estimate."""
    f = {c: np.asarray(cols[c], float) for c in ("meas_x", "meas_y", "meas_theta", "meas_v", "meas_omega",
                                                   "xr", "yr", "thetar", "vK", "omegaK")}
    odometry = MSGDEFS["nav_msgs/msg/Odometry"]
    if truth:
        log.messages("/odom", "nav_msgs/msg/Odometry", odometry,
                     _odometry(ns, *(np.asarray(cols[c], float) for c in ("x", "y", "theta", "v", "omega"))), ns)
    log.messages("/estimate", "nav_msgs/msg/Odometry", odometry,
                 _odometry(ns, f["meas_x"], f["meas_y"], f["meas_theta"], f["meas_v"], f["meas_omega"],
                           pose_covariance_matrix(cols, len(ns))), ns)
    log.messages("/reference", "geometry_msgs/msg/PoseStamped", MSGDEFS["geometry_msgs/msg/PoseStamped"],
                 POSE_STAMPED.encode(len(ns), {**_stamps(ns), "pose.position.x": f["xr"], "pose.position.y": f["yr"],
                                               **_yaw("pose.orientation", f["thetar"])}), ns)
    log.messages("/cmd_vel", "geometry_msgs/msg/Twist", MSGDEFS["geometry_msgs/msg/Twist"],
                 TWIST.encode(len(ns), {"linear.x": f["vK"], "angular.z": f["omegaK"]}), ns)
    pose = [np.asarray(cols[c], float) for c in ("x", "y", "theta")] if truth else \
        [f["meas_x"], f["meas_y"], f["meas_theta"]]
    log.messages("/tf", "tf2_msgs/msg/TFMessage", MSGDEFS["tf2_msgs/msg/TFMessage"], _tf(ns, *pose), ns)


def write_run_mcap(path: Path, cols: dict[str, np.ndarray], scenario: str, model: str, columns: tuple,
                   start_ns: int = 0) -> None:
    """One robot's run (the run file's ``columns``, mode and fault as names), stamped
    with the run's time t from ``start_ns`` (ns since the Unix epoch; 0 by default)."""
    ns = int(start_ns) + np.round(np.asarray(cols["t"], float) * 1e9).astype(np.int64)
    with McapLog(path, {"kind": "run", "scenario": scenario, "model": model, "start_ns": str(int(start_ns))}) as log:
        pose_topics(log, cols, ns)
        log.table("/wmrtrack/step", "wmrtrack_msgs/msg/Step", {c: np.asarray(cols[c]) for c in columns}, ns)


def type_name(message: str) -> str:
    """wmrtrack's ROS type of a protocol message: STEP_RESULT -> wmrtrack_msgs/msg/StepResult."""
    return "wmrtrack_msgs/msg/" + "".join(w.capitalize() for w in message.lower().split("_"))


def read_messages(path: Path, topics: list[str] | None = None) -> Iterator[tuple[str, str, int, object]]:
    """The messages of an MCAP file (on ``topics``, default all), decoded: (topic, schema
    name, log time ns, message)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
                yield channel.topic, schema.name if schema else "", message.log_time, decoded
    except (McapError, EOFError, ValueError, KeyError) as exc:
        raise McapFileError(f"{path}: not a readable MCAP file ({type(exc).__name__}: {exc})") from None


def metadata(path: Path) -> dict[str, str]:
    """The file's ``wmrtrack`` metadata record ({} when it has none)."""
    from mcap.reader import make_reader
    with open(path, "rb") as fh:
        for record in make_reader(fh).iter_metadata():
            if record.name == "wmrtrack":
                return dict(record.metadata)
    return {}


def read_table(path: Path, topic: str, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The ``columns`` of every message on ``topic`` (written by ``McapLog.table``), as
    arrays: floats float64, integers int64, names str."""
    names = {c: ros_name(c) for c in columns}
    rows = [m for _, _, _, m in read_messages(path, [topic])]
    if not rows:
        raise McapFileError(f"{path}: no messages on {topic}")
    out = {}
    for c, n in names.items():
        try:
            vals = [getattr(m, n) for m in rows]
        except AttributeError:
            raise McapFileError(f"{path}: {topic} has no field {n} (column {c})") from None
        out[c] = np.array(vals, dtype=str if isinstance(vals[0], str) else
                          np.int64 if isinstance(vals[0], int) else np.float64)
    return out

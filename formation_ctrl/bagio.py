"""Bag input/output shared by the recorder node, the offline simulator and the evaluation.

ROS-free: only ``rosbags`` (typestore, rosbag2 MCAP writer) and numpy. Three parts:

* :func:`typestore` — the rosbags ROS 2 Jazzy typestore plus the ``msg_defs`` types, registered
  from the ``.msg`` text (same RIHS01 hashes and CDR bytes as rclpy's generated code).
* :class:`BagRecorder` — a crash-safe rosbag2 writer (MCAP storage, ``metadata.yaml``), and
  :func:`write_offline_bag`, which writes an offline-simulation result in the exact layout the
  DDS recorder produces, so one evaluation tool serves both.
* Message conversion helpers between the array conventions of :mod:`formation_ctrl.pose`
  (pose ``(7,)`` in ``map``, twist ``(6,)`` body frame) and message objects. They work on rosbags
  message classes and on any duck-typed object with the same fields (rclpy messages), plus fast
  CDR encoders/decoders for the fixed-layout types (``PoseStamped``, ``TwistStamped``,
  ``Odometry``, ``Clock``) used by the writer and the evaluation.

Bag layout (see the project README): ``/clock``, ``/<v>/pose``, ``/<v>/odom``, ``/<f>/cmd_vel``,
``/<f>/status``, ``/formation/run_info`` (YAML, once, first) and ``/formation/summary`` (YAML,
once, last). Header stamps are ROS time ``k * round(dt * 1e9)`` ns for step k; scenario time is
``t_start + stamp``. Bag log times are receive times (ns).

Crash safety (issue 7): rosbags' MCAP writer keeps the open chunk in memory and closes a chunk
only at 1 MiB, and writes the summary and ``metadata.yaml`` only at ``close()``. A SIGKILL would
lose everything since the last 1 MiB. :class:`BagRecorder` therefore closes the pending chunk and
flushes the file to the OS every ``flush_period_s`` (from a background thread, so an idle writer
flushes too, and on writes). A killed process leaves a valid MCAP data section without summary or
footer; every complete chunk (all data up to at most ``flush_period_s`` before the kill) is
readable by a linear scan (``mcap`` stream reader; :mod:`formation_ctrl.evaluation` does this), but
there is no ``metadata.yaml``, so rosbags' ``AnyReader`` cannot open such a directory. Chunks are
uncompressed (compression would cost CPU in the recorder; bags are small). ``os.fsync`` is not
called: a SIGKILL does not lose the OS page cache; only a power loss would.
"""

from __future__ import annotations

import array
import math
import os
import struct
import sys
import threading
import time
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import yaml

from formation_ctrl import pose as posemod

CDR_LE = b"\x00\x01\x00\x00"
STATUS_TYPE = "msg_defs/msg/FollowerStatus"
SPEC_TYPE = "msg_defs/msg/FormationSpec"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
DRIVE_TYPE = "msg_defs/msg/DriveCommand"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
NEIGHBORS_TYPE = "msg_defs/msg/Neighbors"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
MARKERS_TOPIC = "/formation/markers"
# command kind -> (topic suffix, type); the array packing is in formation_ctrl.commands
COMMAND_TOPICS = {"twist": ("cmd_vel", TWIST_TYPE), "drive": ("cmd_drive", DRIVE_TYPE),
                  "wrench": ("cmd_wrench", WRENCH_TYPE)}
ODOM_TYPE = "nav_msgs/msg/Odometry"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
STRING_TYPE = "std_msgs/msg/String"
RUN_INFO_TOPIC = "/formation/run_info"
SUMMARY_TOPIC = "/formation/summary"
SPEC_KINDS = {"DISTANCE_BEARING": 0, "VIRTUAL_LEADER": 1, "BODY_OFFSET": 2}


class BagError(RuntimeError):
    """A bag cannot be written or a message cannot be converted; the message says why."""


# --------------------------------------------------------------------------------------------
# typestore


def _msg_dir_candidates() -> list[Path]:
    here = Path(__file__).resolve().parent
    out = []
    if os.environ.get("FORMATION_MSG_DIR"):
        out.append(Path(os.environ["FORMATION_MSG_DIR"]))
    out.append(here.parent / "msg_defs" / "msg")                       # source tree
    out.append(Path(sys.prefix) / "share" / "msg_defs" / "msg")        # venv install
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            out.append(Path(prefix) / "share" / "msg_defs" / "msg")
    return out


def msg_dir() -> Path:
    """Directory holding ``FollowerStatus.msg`` and ``FormationSpec.msg``.

    Searched in order: ``$FORMATION_MSG_DIR``, the source tree beside the package,
    ``<sys.prefix>/share/msg_defs/msg``, then every ``$AMENT_PREFIX_PATH`` entry.
    """
    for cand in _msg_dir_candidates():
        if (cand / "FollowerStatus.msg").is_file():
            return cand
    raise BagError("cannot find msg_defs/msg/FollowerStatus.msg; searched: "
                   + ", ".join(str(c) for c in _msg_dir_candidates()))


@lru_cache(maxsize=1)
def typestore():
    """The rosbags Jazzy typestore with the ``msg_defs`` messages registered (cached)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted(msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"msg_defs/msg/{path.stem}"))
    store.register(types)
    return store


def msg_class(msgtype: str):
    """rosbags message class of a type name such as ``geometry_msgs/msg/PoseStamped``."""
    try:
        return typestore().types[msgtype]
    except KeyError:
        raise BagError(f"unknown message type {msgtype!r}") from None


# --------------------------------------------------------------------------------------------
# time


def stamp_ns(k: int | np.ndarray, dt: float) -> int | np.ndarray:
    """ROS stamp (ns) of world step k: ``k * round(dt * 1e9)``."""
    return k * int(round(dt * 1e9))


def split_ns(ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a time in ns (floor division, so nanosec is in [0, 1e9))."""
    ns = int(ns)
    return ns // 1_000_000_000, ns % 1_000_000_000


def stamp_of(msg: Any) -> int:
    """Header stamp (ns) of a stamped message (``msg.header.stamp``) or a Time/Clock."""
    st = msg.header.stamp if hasattr(msg, "header") else getattr(msg, "clock", msg)
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


# --------------------------------------------------------------------------------------------
# conversions (rosbags classes or duck-typed rclpy messages)


def pose_from_msg(msg: Any) -> np.ndarray:
    """``(7,)`` [x, y, z, qx, qy, qz, qw] of a PoseStamped, Pose, Odometry or PoseWithCovariance."""
    p = msg
    while not hasattr(p, "position"):
        p = p.pose
    pos, q = p.position, p.orientation
    return np.array([pos.x, pos.y, pos.z, q.x, q.y, q.z, q.w], dtype=float)


def fill_pose(msg: Any, pose: np.ndarray) -> Any:
    """Write a ``(7,)`` pose into ``msg`` (PoseStamped, Pose or Odometry) in place; returns msg."""
    p = msg
    while not hasattr(p, "position"):
        p = p.pose
    v = [float(a) for a in np.asarray(pose, dtype=float).reshape(7)]
    p.position.x, p.position.y, p.position.z = v[0], v[1], v[2]
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = v[3], v[4], v[5], v[6]
    return msg


def twist_from_msg(msg: Any) -> np.ndarray:
    """``(6,)`` [vx, vy, vz, wx, wy, wz] of a TwistStamped, Twist or Odometry (body frame)."""
    t = msg
    while not hasattr(t, "linear"):
        t = t.twist
    return np.array([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z],
                    dtype=float)


def fill_twist(msg: Any, twist: np.ndarray) -> Any:
    """Write a ``(6,)`` body twist into ``msg`` (TwistStamped, Twist or Odometry); returns msg."""
    t = msg
    while not hasattr(t, "linear"):
        t = t.twist
    v = [float(a) for a in np.asarray(twist, dtype=float).reshape(6)]
    t.linear.x, t.linear.y, t.linear.z = v[0], v[1], v[2]
    t.angular.x, t.angular.y, t.angular.z = v[3], v[4], v[5]
    return msg


def fill_header(msg: Any, ns: int, frame_id: str = "map") -> Any:
    """Set ``msg.header`` stamp (ns) and frame_id in place; returns msg."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(ns)
    msg.header.frame_id = frame_id
    return msg


_SPEC_DEFAULT = {"kind": 0, "reference": "", "distance": 0.0, "bearing": 0.0, "elevation": 0.0,
                 "offset": [0.0, 0.0, 0.0]}
_STATUS_FLOATS = ("position_error", "adaptive_gain", "commanded_speed", "commanded_heading",
                  "commanded_yaw_rate", "commanded_acceleration", "commanded_steering",
                  "safety_correction")
_STATUS_ARRAYS = ("formation_error", "leader_term_estimate", "leader_term_true")
_STATUS_BOOLS = ("speed_saturated", "yaw_rate_saturated", "steering_saturated",
                 "distance_clamped", "heading_flip", "leader_stale", "input_rejected",
                 "safety_active")
_STATUS_SPECS = ("commanded", "desired", "measured")


def spec_fields(spec: Mapping[str, Any] | None) -> dict[str, Any]:
    """A FormationSpec dict with defaults filled and types normalised.

    ``kind`` may be the int constant or its name (``"DISTANCE_BEARING"``, case-insensitive);
    ``reference`` a string or a list of names (joined with ``,``); ``offset`` 3 floats (m).
    """
    out = dict(_SPEC_DEFAULT)
    for key, value in (spec or {}).items():
        if key not in out:
            raise BagError(f"unknown FormationSpec field {key!r}")
        out[key] = value
    kind = out["kind"]
    if isinstance(kind, str):
        try:
            kind = SPEC_KINDS[kind.upper()]
        except KeyError:
            raise BagError(f"unknown FormationSpec kind {kind!r}") from None
    ref = out["reference"]
    if not isinstance(ref, str):
        ref = ",".join(str(r) for r in ref)
    offset = [float(v) for v in np.asarray(out["offset"], dtype=float).reshape(3)]
    return {"kind": int(kind), "reference": ref, "distance": float(out["distance"]),
            "bearing": float(out["bearing"]), "elevation": float(out["elevation"]),
            "offset": offset}


def status_fields(status: Mapping[str, Any]) -> dict[str, Any]:
    """FollowerStatus fields (without header) from a controller's ``status()`` dict.

    Missing keys get defaults (0, False, empty, NaN-free); arrays become float lists; unknown
    keys are an error (they would be silently dropped on the wire otherwise).
    """
    known = set(_STATUS_FLOATS + _STATUS_ARRAYS + _STATUS_BOOLS + _STATUS_SPECS
                + ("vehicle", "controller", "missed_inputs"))
    unknown = sorted(set(status) - known)
    if unknown:
        raise BagError(f"unknown FollowerStatus field(s): {', '.join(unknown)}")
    out: dict[str, Any] = {"vehicle": str(status.get("vehicle", "")),
                           "controller": str(status.get("controller", ""))}
    for key in _STATUS_SPECS:
        out[key] = spec_fields(status.get(key))
    for key in _STATUS_ARRAYS:
        out[key] = [float(v) for v in np.asarray(status.get(key, ()), dtype=float).ravel()]
    for key in _STATUS_FLOATS:
        out[key] = float(status.get(key, 0.0))
    for key in _STATUS_BOOLS:
        out[key] = bool(status.get(key, False))
    out["missed_inputs"] = int(status.get("missed_inputs", 0))
    return out


def _set_float_seq(msg: Any, name: str, values: list[float]) -> None:
    current = getattr(msg, name, None)
    if isinstance(current, np.ndarray):          # rosbags
        setattr(msg, name, np.asarray(values, dtype=np.float64))
    else:                                        # rclpy: array.array('d') passes its checks
        setattr(msg, name, array.array("d", values))


def fill_spec(msg: Any, spec: Mapping[str, Any] | None) -> Any:
    """Write a FormationSpec dict (see :func:`spec_fields`) into ``msg`` in place."""
    f = spec_fields(spec)
    msg.kind, msg.reference = f["kind"], f["reference"]
    msg.distance, msg.bearing, msg.elevation = f["distance"], f["bearing"], f["elevation"]
    msg.offset.x, msg.offset.y, msg.offset.z = f["offset"]
    return msg


def fill_status(msg: Any, status: Mapping[str, Any]) -> Any:
    """Write a controller ``status()`` dict into a FollowerStatus ``msg`` in place (not header)."""
    f = status_fields(status)
    for key, value in f.items():
        if key in _STATUS_SPECS:
            fill_spec(getattr(msg, key), value)
        elif key in _STATUS_ARRAYS:
            _set_float_seq(msg, key, value)
        else:
            setattr(msg, key, value)
    return msg


def spec_from_msg(msg: Any) -> dict[str, Any]:
    """FormationSpec message -> dict (inverse of :func:`fill_spec`)."""
    return {"kind": int(msg.kind), "reference": str(msg.reference),
            "distance": float(msg.distance), "bearing": float(msg.bearing),
            "elevation": float(msg.elevation),
            "offset": [float(msg.offset.x), float(msg.offset.y), float(msg.offset.z)]}


def status_from_msg(msg: Any) -> dict[str, Any]:
    """FollowerStatus message -> dict of plain values (plus ``stamp_ns``)."""
    out: dict[str, Any] = {"stamp_ns": stamp_of(msg), "vehicle": str(msg.vehicle),
                           "controller": str(msg.controller)}
    for key in _STATUS_SPECS:
        out[key] = spec_from_msg(getattr(msg, key))
    for key in _STATUS_ARRAYS:
        out[key] = [float(v) for v in getattr(msg, key)]
    for key in _STATUS_FLOATS:
        out[key] = float(getattr(msg, key))
    for key in _STATUS_BOOLS:
        out[key] = bool(getattr(msg, key))
    out["missed_inputs"] = int(msg.missed_inputs)
    return out


def _time(ns: int):
    sec, nsec = split_ns(ns)
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nsec)


def _header(ns: int, frame_id: str = "map"):
    return msg_class("std_msgs/msg/Header")(stamp=_time(ns), frame_id=frame_id)


def make_pose_stamped(pose: np.ndarray, ns: int, frame_id: str = "map"):
    """rosbags ``PoseStamped`` of a ``(7,)`` pose with stamp ns."""
    v = [float(a) for a in np.asarray(pose, dtype=float).reshape(7)]
    t = typestore().types
    return t[POSE_TYPE](header=_header(ns, frame_id), pose=t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
        orientation=t["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6])))


def _vec3(x: float, y: float, z: float):
    return msg_class("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def make_twist_stamped(twist: np.ndarray, ns: int, frame_id: str = "base_link"):
    """rosbags ``TwistStamped`` of a ``(6,)`` body twist with stamp ns."""
    v = np.asarray(twist, dtype=float).reshape(6)
    return msg_class(TWIST_TYPE)(header=_header(ns, frame_id), twist=msg_class(
        "geometry_msgs/msg/Twist")(linear=_vec3(*v[:3]), angular=_vec3(*v[3:])))


def make_spec(spec: Mapping[str, Any] | None):
    """rosbags ``FormationSpec`` of a spec dict."""
    f = spec_fields(spec)
    return msg_class(SPEC_TYPE)(kind=f["kind"], reference=f["reference"], distance=f["distance"],
                                bearing=f["bearing"], elevation=f["elevation"],
                                offset=_vec3(*f["offset"]))


def make_status(status: Mapping[str, Any], ns: int, frame_id: str = "map"):
    """rosbags ``FollowerStatus`` of a controller ``status()`` dict with stamp ns."""
    f = status_fields(status)
    kw: dict[str, Any] = {}
    for key, value in f.items():
        if key in _STATUS_SPECS:
            kw[key] = make_spec(value)
        elif key in _STATUS_ARRAYS:
            kw[key] = np.asarray(value, dtype=np.float64)
        else:
            kw[key] = value
    return msg_class(STATUS_TYPE)(header=_header(ns, frame_id), **kw)


def make_string(text: str):
    """rosbags ``std_msgs/String``."""
    return msg_class(STRING_TYPE)(data=text)


# --------------------------------------------------------------------------------------------
# fast CDR (little-endian) for the fixed-layout types


def _cdr_string(text: str, pos: int) -> tuple[bytes, int]:
    """CDR bytes of a string starting at payload offset ``pos`` (4-aligned), and the new pos."""
    raw = text.encode() + b"\x00"
    pad = (-pos) % 4
    return b"\x00" * pad + struct.pack("<I", len(raw)) + raw, pos + pad + 4 + len(raw)


def _cdr_header(ns: int, frame_id: str) -> tuple[bytes, int]:
    sec, nsec = split_ns(ns)
    s, pos = _cdr_string(frame_id, 8)
    return struct.pack("<iI", sec, nsec) + s, pos


def _pad8(pos: int) -> bytes:
    return b"\x00" * ((-pos) % 8)


def encode_pose_stamped(pose: np.ndarray, ns: int, frame_id: str = "map") -> bytes:
    """CDR of a PoseStamped (byte-identical to rosbags/rclpy serialization)."""
    head, pos = _cdr_header(ns, frame_id)
    return CDR_LE + head + _pad8(pos) + struct.pack("<7d", *np.asarray(pose, float).reshape(7))


def encode_header_doubles(values: np.ndarray, ns: int, frame_id: str) -> bytes:
    """CDR of a message made of a std_msgs/Header and float64 fields only."""
    values = np.asarray(values, float).ravel()
    head, pos = _cdr_header(ns, frame_id)
    return CDR_LE + head + _pad8(pos) + struct.pack(f"<{len(values)}d", *values)


def encode_twist_stamped(twist: np.ndarray, ns: int, frame_id: str = "base_link") -> bytes:
    """CDR of a TwistStamped."""
    return encode_header_doubles(np.asarray(twist, float).reshape(6), ns, frame_id)


def encode_command(kind: str, command: np.ndarray, ns: int, frame_id: str) -> bytes:
    """CDR of the command message of ``kind`` (see :mod:`formation_ctrl.commands` packing)."""
    c = np.asarray(command, float).reshape(6)
    if kind == "drive":   # steering_angle, steering_angle_velocity, speed, acceleration, jerk
        return encode_header_doubles([c[1], 0.0, 0.0, c[0], 0.0], ns, frame_id)
    return encode_header_doubles(c, ns, frame_id)   # TwistStamped / WrenchStamped


def encode_odometry(pose: np.ndarray, twist: np.ndarray, ns: int, frame_id: str = "map",
                    child_frame_id: str = "base_link") -> bytes:
    """CDR of an Odometry with zero covariances (pose in frame_id, twist in child frame)."""
    head, pos = _cdr_header(ns, frame_id)
    child, pos = _cdr_string(child_frame_id, pos)
    zeros36 = b"\x00" * (36 * 8)
    return (CDR_LE + head + child + _pad8(pos)
            + struct.pack("<7d", *np.asarray(pose, float).reshape(7)) + zeros36
            + struct.pack("<6d", *np.asarray(twist, float).reshape(6)) + zeros36)


def encode_clock(ns: int) -> bytes:
    """CDR of a rosgraph_msgs/Clock."""
    return CDR_LE + struct.pack("<iI", *split_ns(ns))


def encode_string(text: str) -> bytes:
    """CDR of a std_msgs/String."""
    return CDR_LE + _cdr_string(text, 0)[0]


def _rows(raws: Sequence[bytes]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Group messages by length: list of (indices, (n, size) uint8 array)."""
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=len(raws))
    out = []
    for size in np.unique(lengths):
        idx = np.flatnonzero(lengths == size)
        buf = b"".join(raws[i] for i in idx)
        out.append((idx, np.frombuffer(buf, dtype=np.uint8).reshape(len(idx), int(size))))
    return out


def _u32(rows: np.ndarray, off: int | np.ndarray) -> np.ndarray:
    if np.isscalar(off):
        return np.ascontiguousarray(rows[:, off:off + 4]).view("<u4")[:, 0].astype(np.int64)
    r = np.arange(rows.shape[0])[:, None]
    cols = np.asarray(off)[:, None] + np.arange(4)[None, :]
    return np.ascontiguousarray(rows[r, cols]).view("<u4")[:, 0].astype(np.int64)


def _f64(rows: np.ndarray, off: np.ndarray, n: int) -> np.ndarray:
    """``(m, n)`` float64 read at per-row byte offsets ``off`` (``(m,)``)."""
    out = np.empty((rows.shape[0], n))
    for o in np.unique(off):
        sel = off == o
        out[sel] = np.ascontiguousarray(rows[sel, o:o + 8 * n]).view("<f8")
    return out


def decode_stamped(raws: Sequence[bytes], n_doubles: int, child_frame: bool = False,
                   skip_doubles: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Bulk decode of little-endian CDR messages ``Header [string] float64[...]``.

    Args:
        raws: serialized messages (with the 4-byte encapsulation header).
        n_doubles: number of float64 to return after the header (7 pose, 6 twist).
        child_frame: a second string follows the header (Odometry's child_frame_id).
        skip_doubles: float64 to skip before them (Odometry twist: 7 + 36).

    Returns:
        ``(stamps_ns (m,) int64, values (m, n_doubles))``.

    Raises:
        BagError: big-endian or truncated messages.
    """
    m = len(raws)
    stamps = np.empty(m, dtype=np.int64)
    values = np.empty((m, n_doubles))
    for idx, rows in _rows(raws):
        if rows.shape[1] < 16 or np.any(rows[:, 1] != 1):
            raise BagError("message is not little-endian CDR or is truncated")
        sec = np.ascontiguousarray(rows[:, 4:8]).view("<i4")[:, 0].astype(np.int64)
        nsec = _u32(rows, 8)
        pos = 8 + 4 + _u32(rows, 12)                  # payload offset after frame_id
        if child_frame:
            pos = pos + (-pos) % 4
            if np.any(pos + 8 > rows.shape[1]):
                raise BagError("truncated message (child_frame_id)")
            pos = pos + 4 + _u32(rows, pos + 4)
        pos = pos + (-pos) % 8 + 8 * skip_doubles
        off = pos + 4
        if np.any(off + 8 * n_doubles > rows.shape[1]):
            raise BagError("truncated message (shorter than its fixed fields)")
        stamps[idx] = sec * 1_000_000_000 + nsec
        values[idx] = _f64(rows, off, n_doubles)
    return stamps, values


def decode_clock(raws: Sequence[bytes]) -> np.ndarray:
    """Stamps (ns, int64 ``(m,)``) of Clock messages."""
    stamps = np.empty(len(raws), dtype=np.int64)
    for idx, rows in _rows(raws):
        if rows.shape[1] < 12 or np.any(rows[:, 1] != 1):
            raise BagError("Clock message is not little-endian CDR or is truncated")
        sec = np.ascontiguousarray(rows[:, 4:8]).view("<i4")[:, 0].astype(np.int64)
        stamps[idx] = sec * 1_000_000_000 + _u32(rows, 8)
    return stamps


# --------------------------------------------------------------------------------------------
# writer


class BagRecorder:
    """Crash-safe rosbag2 writer (MCAP storage), usable as a context manager.

    Args:
        path: bag directory to create (must not exist); the MCAP file is ``<path>/<name>.mcap``.
        topics: ``{topic: msgtype}`` registered at open (more with :meth:`add_topic`).
        flush_period_s: maximum age (s) of data held only in memory; the pending chunk is closed
            and the file flushed to the OS at least this often (background thread). ``0`` or
            ``None`` disables the periodic flush (only chunks of 1 MiB and close()).

    Thread-safe: writes, flushes and close hold one lock.
    """

    def __init__(self, path: str | Path, topics: Mapping[str, str] | None = None,
                 flush_period_s: float | None = 1.0) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError

        self.path = Path(path)
        self.flush_period_s = flush_period_s
        self._lock = threading.Lock()
        self._closed = False
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._dirty = False
        self.n_written = 0
        self.n_flushes = 0
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
        except (WriterError, OSError) as err:
            raise BagError(f"cannot create bag {self.path}: {err}") from err
        for topic, msgtype in (topics or {}).items():
            self.add_topic(topic, msgtype)
        self._stop = threading.Event()
        self._thread = None
        if flush_period_s:
            self._thread = threading.Thread(target=self._flush_loop, name="bag-flush",
                                            daemon=True)
            self._thread.start()

    @property
    def mcap_path(self) -> Path:
        """Path of the MCAP file inside the bag directory."""
        return self.path / f"{self.path.name}.mcap"

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register a topic (no-op if already registered with the same type)."""
        with self._lock:
            self._check_open()
            if topic in self._types:
                if self._types[topic] != msgtype:
                    raise BagError(f"topic {topic} already registered as {self._types[topic]}, "
                                   f"not {msgtype}")
                return
            msg_class(msgtype)
            self._connections[topic] = self._writer.add_connection(topic, msgtype,
                                                                   typestore=typestore())
            self._types[topic] = msgtype
            self._dirty = True

    def topics(self) -> dict[str, str]:
        """``{topic: msgtype}`` registered so far."""
        return dict(self._types)

    def write_raw(self, topic: str, timestamp_ns: int, cdr: bytes | memoryview) -> None:
        """Append serialized CDR (with encapsulation header) at log time ``timestamp_ns``."""
        with self._lock:
            self._check_open()
            try:
                conn = self._connections[topic]
            except KeyError:
                raise BagError(f"topic {topic} is not registered (add_topic first)") from None
            self._writer.write(conn, int(timestamp_ns), cdr)
            self._dirty = True
            self.n_written += 1

    def write(self, topic: str, timestamp_ns: int, msg: Any) -> None:
        """Serialize a rosbags message object and append it (see :meth:`write_raw`)."""
        msgtype = self._types.get(topic)
        if msgtype is None:
            raise BagError(f"topic {topic} is not registered (add_topic first)")
        self.write_raw(topic, timestamp_ns, bytes(typestore().serialize_cdr(msg, msgtype)))

    def flush(self) -> None:
        """Close the pending MCAP chunk and flush the file to the OS (crash-safe point)."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        storage = self._writer.storage
        if storage is None or not self._dirty:
            return
        # rosbags (<0.12) McapWriter internals: the open chunk lives in memory until 1 MiB.
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        self._dirty = False
        self.n_flushes += 1

    def _flush_loop(self) -> None:
        assert self.flush_period_s
        while not self._stop.wait(self.flush_period_s):
            try:
                self.flush()
            except Exception:  # noqa: BLE001 - a failed flush must not kill the writer thread
                pass

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    def close(self) -> None:
        """Finish the bag (summary, footer, metadata.yaml). Idempotent."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.close()

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            if not self._closed and self._thread is not None:
                self._stop.set()
        except Exception:  # noqa: BLE001
            pass


def layout_topics(world_vehicles: Iterable[str], follower_names: Iterable[str],
                  extra_pose_vehicles: Iterable[str] = (), command_kind: str = "twist",
                  sensing: bool = False, markers: bool = False) -> dict[str, str]:
    """``{topic: msgtype}`` of the project bag layout (see the module docstring).

    The one definition of what a run records: used by formation-run for the recorder and by
    :func:`write_offline_bag`.
    """
    topics = {"/clock": CLOCK_TYPE, RUN_INFO_TOPIC: STRING_TYPE}
    for v in list(world_vehicles):
        topics[f"/{v}/pose"] = POSE_TYPE
        topics[f"/{v}/odom"] = ODOM_TYPE
    for v in extra_pose_vehicles:
        topics[f"/{v}/pose"] = POSE_TYPE
    suffix, cmd_type = COMMAND_TOPICS[command_kind]
    for f in follower_names:
        topics[f"/{f}/{suffix}"] = cmd_type
        topics[f"/{f}/status"] = STATUS_TYPE
        if sensing:
            topics[f"/{f}/neighbors"] = NEIGHBORS_TYPE
    if markers:
        topics[MARKERS_TOPIC] = MARKERS_TYPE
    topics[SUMMARY_TOPIC] = STRING_TYPE
    return topics


def _plain(obj: Any) -> Any:
    """Numpy values -> plain Python, for YAML."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def run_info_dict(setup: Any, *, mode: str, run_id: str, preset: str | None = None
                  ) -> dict[str, Any]:
    """The ``/formation/run_info`` mapping of a :class:`~sim_world.scheme.Setup`."""
    return _plain({
        "run_id": run_id,
        "scenario": setup.scenario,
        "scheme": setup.scenario.get("scheme"),
        "preset": preset,
        "mode": mode,
        "dt": float(setup.dt),
        "t_start": float(setup.t_start),
        "n_steps": int(setup.n_steps),
        "world_vehicles": list(setup.world_vehicles),
        "follower_names": list(setup.follower_names),
        "reference_names": list(setup.reference_names),
        "followers": {f: dict(setup.controller_params(f)) for f in setup.follower_names},
    })


def dump_yaml(data: Mapping[str, Any]) -> str:
    """YAML text of a run_info/summary mapping (numpy values converted)."""
    return yaml.safe_dump(_plain(dict(data)), sort_keys=False)


def _result_array(result: Mapping[str, Any], *names: str) -> np.ndarray | None:
    for name in names:
        if name in result and result[name] is not None:
            return np.asarray(result[name])
    return None


def _unflatten_status(setup: Any, result: Mapping[str, Any], n_steps: int
                      ) -> list[list[dict[str, Any]]]:
    """Per-step status dicts from run_offline's flattened ``status.<field>[.<sub>]`` arrays.

    Strings are not in the arrays: ``vehicle``, ``controller`` and the specs' ``reference``
    come from one fresh controller's ``status()`` per follower (they are constant in a run).
    """
    consts = []
    for f in setup.follower_names:
        try:
            st = setup.make_controller(f).status()
        except Exception:  # noqa: BLE001 - strings are cosmetic; never fail the bag on them
            st = {}
        c = {"vehicle": f, "controller": str(st.get("controller", ""))}
        for key in _STATUS_SPECS:
            ref = (st.get(key) or {}).get("reference", ",".join(setup.reference_names))
            c[key] = {"reference": ref}
        consts.append(c)
    fields = [(key[len("status."):].split("."), np.asarray(val))
              for key, val in result.items() if key.startswith("status.")]
    rows = []
    for k in range(n_steps):
        row = []
        for i in range(len(setup.follower_names)):
            st = {key: (dict(v) if isinstance(v, dict) else v) for key, v in consts[i].items()}
            for parts, arr in fields:
                value = arr[k, i]
                if parts[0] in _STATUS_SPECS and len(parts) == 2:
                    st[parts[0]][parts[1]] = value.tolist()
                elif len(parts) == 1:
                    st[parts[0]] = value.tolist()
            row.append(st)
        rows.append(row)
    return rows


def write_offline_bag(setup: Any, result: Mapping[str, Any], path: str | Path, *,
                      run_id: str | None = None, preset: str | None = None,
                      summary: Mapping[str, Any] | None = None) -> Path:
    """Write an offline-simulation result as a bag in the DDS recorder's layout.

    Log times equal the header stamps (``k * round(dt * 1e9)``): an offline run has no
    transport latency, so nothing is late.

    Args:
        setup: the run's :class:`~sim_world.scheme.Setup`.
        result: arrays of ``sim_world.offline.run_offline`` —
            ``poses (n_steps, n_vehicles, 7)`` (world vehicles, ``Setup.world_vehicles`` order),
            ``twists (n_steps, n_vehicles, 6)`` body (optional: zeros),
            ``commands (n_steps, n_followers, 6)`` body,
            ``reference_poses (n_steps, n_ref, 7)`` (optional; virtual leaders),
            ``status``: per step a list (follower order) of ``status()`` dicts, or per follower
            a list over steps (``{name: [dict, ...]}``) (optional).
            Step k is the poses the controllers saw at stamp k and the commands they answered.
        path: bag directory to create.
        run_id, preset: recorded in run_info (defaults: directory name, ``result['preset']``).
        summary: extra summary entries.

    Returns:
        The bag directory.
    """
    path = Path(path)
    poses = _result_array(result, "poses", "world_poses")
    if poses is None:
        raise BagError("offline result has no 'poses' array")
    n_steps = poses.shape[0]
    twists = _result_array(result, "twists", "world_twists")
    if twists is None:
        twists = np.zeros(poses.shape[:2] + (6,))
    commands = _result_array(result, "commands", "cmd")
    refs = _result_array(result, "reference_poses", "references")
    followers = list(setup.follower_names)
    world = list(setup.world_vehicles)
    extra_refs = [r for r in setup.reference_names if r not in world]
    if extra_refs and refs is None and getattr(setup, "reference_source", None) is not None:
        refs = np.stack([setup.reference_source.poses(setup.time(k)) for k in range(n_steps)])
    status = result.get("status", result.get("statuses"))
    if isinstance(status, Mapping):
        status = [[status[f][k] for f in followers] for k in range(n_steps)]
    if status is None and any(key.startswith("status.") for key in result):
        status = _unflatten_status(setup, result, n_steps)
    info = run_info_dict(setup, mode="offline", run_id=run_id or path.name,
                         preset=preset if preset is not None else result.get(
                             "preset", (getattr(setup, "extra", None) or {}).get("preset")))
    step_ns = int(round(setup.dt * 1e9))
    ref_idx = [list(setup.reference_names).index(r) for r in extra_refs]
    t0 = time.perf_counter()
    kind = getattr(setup, "command_kind", "twist")
    cmd_suffix = COMMAND_TOPICS[kind][0]
    topics = layout_topics(world, followers, extra_refs, command_kind=kind)
    with BagRecorder(path, topics, flush_period_s=None) as bag:
        bag.write_raw(RUN_INFO_TOPIC, 0, encode_string(dump_yaml(info)))
        for k in range(n_steps):
            ns = k * step_ns
            bag.write_raw("/clock", ns, encode_clock(ns))
            for i, v in enumerate(world):
                bag.write_raw(f"/{v}/pose", ns, encode_pose_stamped(poses[k, i], ns))
            if refs is not None:
                for j, r in zip(ref_idx, extra_refs):
                    bag.write_raw(f"/{r}/pose", ns, encode_pose_stamped(refs[k, j], ns))
            for i, v in enumerate(world):
                bag.write_raw(f"/{v}/odom", ns, encode_odometry(poses[k, i], twists[k, i], ns,
                                                                child_frame_id=v))
            for i, f in enumerate(followers):
                if commands is not None:
                    bag.write_raw(f"/{f}/{cmd_suffix}", ns,
                                  encode_command(kind, commands[k, i], ns, f"{f}/base_link"))
                if status is not None:
                    st = dict(status[k][i])
                    st.setdefault("vehicle", f)
                    bag.write(f"/{f}/status", ns, make_status(st, ns))
        done = {"mode": "offline", "n_steps": n_steps,
                "misses": {f: 0 for f in followers},
                "wall_time_s": float(result.get("wall_time_s", time.perf_counter() - t0))}
        done.update(dict(summary or {}))
        bag.write_raw(SUMMARY_TOPIC, max(0, (n_steps - 1) * step_ns),
                      encode_string(dump_yaml(done)))
    return path


# --------------------------------------------------------------------------------------------
# reader: rosbag2 directories and bare .mcap files, tolerant of truncation and corruption

MCAP_MAGIC = b"\x89MCAP0\r\n"
_SQLITE_MAGIC = b"SQLite format 3\x00"


class BagReadError(BagError):
    """A bag cannot be read at all (not a bag, unsupported storage, nothing readable)."""


class TopicInfo:
    """One topic of a bag: type, serialization, and its messages (log times ns, raw CDR)."""

    __slots__ = ("name", "msgtype", "encoding", "schema_encoding", "msgdef", "log_ns", "data")

    def __init__(self, name: str, msgtype: str, encoding: str, schema_encoding: str = "",
                 msgdef: str = "") -> None:
        self.name, self.msgtype, self.encoding = name, msgtype, encoding
        self.schema_encoding, self.msgdef = schema_encoding, msgdef
        self.log_ns: list[int] = []
        self.data: list[bytes] = []

    @property
    def count(self) -> int:
        """Number of messages read."""
        return len(self.data)

    def __repr__(self) -> str:
        return f"TopicInfo({self.name!r}, {self.msgtype!r}, {self.encoding!r}, n={self.count})"


class BagData:
    """Everything read from a bag: topics by name, problems met, the files read.

    ``problems`` lists, in plain words, what could not be read (truncation, CRC errors,
    a missing ``metadata.yaml``...); what could be read is in ``topics``.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.files: list[Path] = []
        self.topics: dict[str, TopicInfo] = {}
        self.problems: list[str] = []
        self.metadata: dict[str, Any] | None = None
        self.n_messages = 0

    def messages(self, topics: Iterable[str] | None = None) -> list[tuple[int, str, bytes]]:
        """All messages ``(log_ns, topic, raw)`` of ``topics`` (default all), by log time."""
        names = list(self.topics) if topics is None else [t for t in topics if t in self.topics]
        out = [(ns, name, raw) for name in names
               for ns, raw in zip(self.topics[name].log_ns, self.topics[name].data)]
        out.sort(key=lambda m: m[0])
        return out


def _decompress(kind: str, data: bytes, size: int) -> bytes:
    if kind == "":
        return data
    if kind == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if kind == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    raise BagError(f"unsupported chunk compression {kind!r}")


class _McapScanner:
    """Minimal, fast MCAP record reader (spec: mcap.dev/spec) that reports damage and goes on."""

    def __init__(self, path: Path, out: BagData, wanted: set[str] | None) -> None:
        self.path, self.out, self.wanted = path, out, wanted
        self.buf = path.read_bytes()
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.channels: dict[int, TopicInfo | None] = {}
        self.chunks_seen: set[int] = set()
        self.bad_channels: set[int] = set()

    # -- low-level
    def _str(self, buf: bytes, pos: int) -> tuple[str, int]:
        n = struct.unpack_from("<I", buf, pos)[0]
        return bytes(buf[pos + 4:pos + 4 + n]).decode("utf-8", "replace"), pos + 4 + n

    def _schema(self, buf: bytes, p: int) -> None:
        sid = struct.unpack_from("<H", buf, p)[0]
        name, p = self._str(buf, p + 2)
        enc, p = self._str(buf, p)
        n = struct.unpack_from("<I", buf, p)[0]
        text = bytes(buf[p + 4:p + 4 + n]).decode("utf-8", "replace")
        self.schemas[sid] = (name, enc, text)

    def _channel(self, buf: bytes, p: int) -> None:
        cid, sid = struct.unpack_from("<HH", buf, p)
        topic, p = self._str(buf, p + 4)
        enc, p = self._str(buf, p)
        if cid in self.channels:
            return
        name, senc, text = self.schemas.get(sid, ("", "", ""))
        info = self.out.topics.get(topic)
        if info is None:
            info = TopicInfo(topic, name, enc, senc, text)
            self.out.topics[topic] = info
        elif info.msgtype != name:
            self.out.problems.append(f"topic {topic} recorded with two types "
                                     f"({info.msgtype}, {name}); the second is ignored")
            self.channels[cid] = None
            return
        self.channels[cid] = info

    def _records(self, buf: bytes, pos: int, end: int, where: str) -> int:
        """Parse records in buf[pos:end]; returns the offset where parsing stopped."""
        up = struct.unpack_from
        channels = self.channels
        wanted = self.wanted
        while pos < end:
            if pos + 9 > end:
                self.out.problems.append(f"{where}: ends inside a record header at byte {pos} "
                                         f"(truncated)")
                return pos
            op = buf[pos]
            ln = up("<Q", buf, pos + 1)[0]
            body = pos + 9
            if body + ln > end:
                self.out.problems.append(
                    f"{where}: record at byte {pos} (opcode 0x{op:02x}) needs {ln} bytes but "
                    f"only {end - body} remain (file truncated or corrupted)")
                return pos
            if op == 0x05:
                cid, _seq, log_ns = up("<HIQ", buf, body)
                info = channels.get(cid)
                if info is not None and (wanted is None or info.name in wanted):
                    info.log_ns.append(log_ns)
                    info.data.append(buf[body + 22:body + ln])
                elif cid not in channels and cid not in self.bad_channels:
                    self.bad_channels.add(cid)
                    self.out.problems.append(f"{where}: message on unknown channel {cid} "
                                             "(its Channel record was lost); skipped")
                self.out.n_messages += 1
            elif op == 0x06:
                self._chunk(buf, pos, body, ln)
            elif op == 0x03:
                self._schema(buf, body)
            elif op == 0x04:
                self._channel(buf, body)
            elif op in (0x02, 0x0F):          # footer / data end: data section done
                return body + ln
            elif op == 0 or op > 0x0F:
                self.out.problems.append(f"{where}: invalid record opcode 0x{op:02x} at byte "
                                         f"{pos} (corrupted data); stopped reading there")
                return pos
            pos = body + ln
        return pos

    def _chunk(self, buf: bytes, start: int, body: int, ln: int) -> None:
        if start in self.chunks_seen:
            return
        self.chunks_seen.add(start)
        up = struct.unpack_from
        t0 = t1 = 0
        try:
            t0, t1, usize, crc = up("<QQQI", buf, body)
            comp, p = self._str(buf, body + 28)
            n = up("<Q", buf, p)[0]
            raw = buf[p + 8:p + 8 + n]
            if p + 8 + n > body + ln:
                raise BagError("chunk data longer than its record")
            data = _decompress(comp, raw, usize)
            if crc and (zlib_crc32(data) != crc):
                raise BagError("CRC mismatch (corrupted chunk)")
        except Exception as err:  # noqa: BLE001 - any decoder error means: chunk unreadable
            self.out.problems.append(f"{self.path.name}: chunk at byte {start} (log times "
                                     f"{t0 / 1e9:.3f}..{t1 / 1e9:.3f} s) unreadable: {err}; "
                                     "its messages are skipped")
            return
        self._records(data, 0, len(data), f"{self.path.name}: chunk at byte {start}")

    def _summary_chunks(self) -> list[int]:
        """Chunk offsets from the summary section (empty if footer/summary unusable)."""
        buf = self.buf
        if len(buf) < 8 + 29 + 8 or buf[-8:] != MCAP_MAGIC:
            return []
        foot = len(buf) - 8 - 29
        if buf[foot] != 0x02:
            return []
        summary_start = struct.unpack_from("<Q", buf, foot + 9)[0]
        if not 8 <= summary_start < foot:
            return []
        offsets = []
        pos = summary_start
        try:
            while pos < foot:
                op = buf[pos]
                ln = struct.unpack_from("<Q", buf, pos + 1)[0]
                body = pos + 9
                if body + ln > foot:
                    break
                if op == 0x08:
                    offsets.append(struct.unpack_from("<Q", buf, body + 16)[0])
                elif op == 0x03:
                    self._schema(buf, body)
                elif op == 0x04:
                    self._channel(buf, body)
                pos = body + ln
        except (struct.error, IndexError):
            return offsets
        return offsets

    def run(self) -> None:
        buf = self.buf
        name = self.path.name
        if buf[:8] != MCAP_MAGIC:
            if buf[:16] == _SQLITE_MAGIC:
                raise BagReadError(f"{self.path}: SQLite3 storage is handled by rosbags")
            raise BagReadError(f"{self.path}: not an MCAP file (bad magic bytes)")
        if len(buf) < 8 + 9 or buf[8] != 0x01:
            raise BagReadError(f"{self.path}: MCAP header record missing (file empty or "
                               "truncated right after the magic)")
        if buf[-8:] != MCAP_MAGIC:
            self.out.problems.append(f"{name}: no MCAP footer (file truncated, or the writer "
                                     "was killed before closing it); read what is there")
        stop = self._records(buf, 8, len(buf), name)
        if stop < len(buf) and buf[-8:] == MCAP_MAGIC:
            later = [o for o in self._summary_chunks() if o > stop and o not in self.chunks_seen]
            for off in sorted(later):
                if off + 9 <= len(buf) and buf[off] == 0x06:
                    ln = struct.unpack_from("<Q", buf, off + 1)[0]
                    if off + 9 + ln <= len(buf):
                        self._chunk(buf, off, off + 9, ln)
            if later:
                self.out.problems.append(f"{name}: resumed at {len(later)} later chunk(s) "
                                         "found through the summary index")


def zlib_crc32(data: bytes) -> int:
    """CRC-32 (as MCAP uses it)."""
    import zlib
    return zlib.crc32(data)


def _read_sqlite(path: Path, out: BagData, wanted: set[str] | None) -> None:
    from rosbags.highlevel import AnyReader
    with AnyReader([path], default_typestore=typestore()) as reader:
        for conn in reader.connections:
            if conn.topic not in out.topics:
                out.topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype,
                                                   conn.ext.serialization_format)
        for conn, ns, raw in reader.messages():
            out.n_messages += 1
            if wanted is None or conn.topic in wanted:
                out.topics[conn.topic].log_ns.append(ns)
                out.topics[conn.topic].data.append(bytes(raw))


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> BagData:
    """Read a rosbag2 bag (directory with metadata.yaml, or a bare ``.mcap`` file).

    Keeps the raw CDR of ``topics`` (default: all) in memory; other topics are listed with their
    type but no messages. Damage (truncation, bad chunks, a missing ``metadata.yaml``, split
    files missing) is recorded in ``BagData.problems`` and reading goes on with what is left.

    Raises:
        BagReadError: the path is not a bag, or no file of it can be read at all.
    """
    path = Path(path)
    out = BagData(path)
    wanted = set(topics) if topics is not None else None
    if not path.exists():
        raise BagReadError(f"{path}: no such file or directory")
    files: list[Path]
    storage = "mcap"
    if path.is_dir():
        meta_path = path / "metadata.yaml"
        if meta_path.is_file():
            try:
                meta = yaml.safe_load(meta_path.read_text())
                info = meta["rosbag2_bagfile_information"]
                out.metadata = info
                storage = str(info.get("storage_identifier", "mcap"))
                files = [path / f for f in info.get("relative_file_paths", [])]
            except (yaml.YAMLError, KeyError, TypeError) as err:
                out.problems.append(f"{meta_path}: unreadable ({err}); reading the data files")
                files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
        else:
            files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
            if files:
                out.problems.append(f"{path}: no metadata.yaml (the recorder did not close the "
                                    "bag: crashed or killed?); reading the data files directly")
        missing = [f for f in files if not f.is_file()]
        for f in missing:
            out.problems.append(f"{f}: listed in metadata.yaml but missing")
        files = [f for f in files if f.is_file()]
        if not files:
            raise BagReadError(f"{path}: a directory without bag files (no .mcap or .db3)")
    else:
        files = [path]
    if storage == "sqlite3" or any(f.suffix == ".db3" for f in files):
        if not path.is_dir() or out.metadata is None:
            raise BagReadError(f"{path}: SQLite3 bags need their directory with metadata.yaml")
        try:
            _read_sqlite(path, out, wanted)
        except Exception as err:  # noqa: BLE001 - rosbags' own errors, one message
            raise BagReadError(f"{path}: cannot read SQLite3 bag: {err}") from err
        out.files.extend(files)
        return out
    for f in files:
        try:
            _McapScanner(f, out, wanted).run()
        except BagReadError as err:
            if len(files) == 1:
                raise
            out.problems.append(str(err))
            continue
        except OSError as err:
            raise BagReadError(f"{f}: cannot read: {err.strerror}") from err
        out.files.append(f)
    if not out.files:
        raise BagReadError(f"{path}: none of its files could be read")
    return out


# --------------------------------------------------------------------------------------------
# synthetic run (tests and benchmarks without the simulator)


class _SyntheticSetup:
    """The parts of :class:`~sim_world.scheme.Setup` that :func:`write_offline_bag` uses."""

    def __init__(self, dt: float, t_start: float, n_steps: int, followers: list[str],
                 specs: list[tuple[float, float]]) -> None:
        self.dt, self.t_start, self.n_steps = dt, t_start, n_steps
        self.world_vehicles = ["leader", *followers]
        self.follower_names = list(followers)
        self.reference_names = ["leader"]
        self.reference_source = None
        self.specs = dict(zip(followers, specs))
        self.scenario = {"name": "synthetic", "scheme": "nn_leader_follower",
                         "description": "synthetic run: exact slots plus decaying lateral errors",
                         "dt": dt, "t_start": t_start, "t_end": t_start + n_steps * dt}
        self.extra = {"preset": "synthetic"}

    def time(self, k: int) -> float:
        return self.t_start + k * self.dt

    def controller_params(self, name: str) -> dict[str, Any]:
        d, phi = self.specs[name]
        return {"vehicle": name, "dt": self.dt, "spec.reference": "leader",
                "spec.distance": d, "spec.bearing": phi}


def synthetic_run(duration: float = 25.0, dt: float = 0.01, n_followers: int = 3,
                  error0: float = 0.5, tau: float = 1.0, t_start: float = 0.0
                  ) -> tuple[_SyntheticSetup, dict[str, Any]]:
    """A leader–follower run with known errors, for tests and benchmarks.

    The leader drives at 10 m/s with yaw rate ``0.1 sin(0.2 t)`` rad/s; follower i sits in its
    V-shape slot (d = 10 m behind, then 15.75 m at ∓0.32 rad) displaced so that its position
    error in leader axes is exactly ``e_long = 0``, ``e_lat = (-1)^i error0 exp(-t / tau)``
    (desired − actual, m). Commands equal the leader's speed and yaw rate; the status carries
    the commanded spec, that position error, and a leader-term estimate equal to the truth plus
    0.01.

    Returns:
        ``(setup, result)`` for :func:`write_offline_bag` (steps k = 0..n_steps inclusive).
    """
    from formation_ctrl.geometry import (desired_position, formation_spec, leader_term,
                                         v_shape_specs)

    n_steps = int(round(duration / dt))
    k = np.arange(n_steps + 1)
    t = t_start + k * dt
    r = 0.1 * np.sin(0.2 * t)
    psi = np.concatenate([[0.0], np.cumsum(r[:-1] * dt)])
    u = 10.0
    x = np.concatenate([[0.0], np.cumsum(u * np.cos(psi[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(u * np.sin(psi[:-1]) * dt)])
    lead = np.stack([x, y, psi], axis=-1)
    specs = v_shape_specs(10.0, 7.0).tolist()
    specs = (specs * ((n_followers + 2) // 3))[:n_followers]
    followers = [f"f{i + 1}" for i in range(n_followers)]
    setup = _SyntheticSetup(dt, t_start, n_steps, followers, [tuple(s) for s in specs])
    poses = np.zeros((n_steps + 1, n_followers + 1, 7))
    twists = np.zeros((n_steps + 1, n_followers + 1, 6))
    poses[:, 0] = posemod.from_planar(lead)
    twists[:, 0, 0], twists[:, 0, 5] = u, r
    commands = np.zeros((n_steps + 1, n_followers, 6))
    status = [[None] * n_followers for _ in k]
    a_all = np.zeros((n_steps + 1, n_followers))
    for i, (d, phi) in enumerate(specs):
        a = (-1) ** i * error0 * np.exp(-(t - t_start) / tau)
        a_all[:, i] = a
        p_des = desired_position(lead, d, phi)
        c, s = np.cos(psi), np.sin(psi)
        p = p_des - np.stack([-s * a, c * a], axis=-1)      # actual = p_des - R(psi) [0, a]
        pl = np.concatenate([p, psi[:, None]], axis=-1)
        poses[:, i + 1] = posemod.from_planar(pl)
        twists[:, i + 1, 0], twists[:, i + 1, 5] = u, r
        commands[:, i, 0], commands[:, i, 5] = u, r
        dm, phim, _, _ = formation_spec(lead, pl)
        truth = leader_term(dm, phim, np.stack([np.full_like(t, u), 0 * t, r], axis=-1))
        for kk in range(n_steps + 1):
            spec = {"kind": 0, "reference": "leader", "distance": d, "bearing": phi}
            status[kk][i] = {
                "vehicle": f"f{i + 1}", "controller": "synthetic", "commanded": spec,
                "desired": spec, "measured": {"kind": 0, "reference": "leader",
                                              "distance": dm[kk], "bearing": phim[kk]},
                "position_error": abs(a[kk]), "formation_error": [d - dm[kk], phi - phim[kk]],
                "leader_term_estimate": truth[kk] + 0.01,
                "leader_term_true": [math.nan, math.nan],
                "commanded_speed": u, "commanded_yaw_rate": r[kk]}
    result = {"t": t, "poses": poses, "twists": twists, "commands": commands, "status": status,
              "lateral_error": a_all}
    return setup, result

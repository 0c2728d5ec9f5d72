"""Conversion between the project's arrays and dicts and ROS messages.

Arrays follow :mod:`formation_ctrl.pose`: pose ``(7,)`` [x, y, z, qx, qy, qz, qw] in ``map``,
twist ``(6,)`` [vx, vy, vz, wx, wy, wz] in the body frame. ``fill_*`` and ``*_from_msg`` work on
rosbags message classes and on any duck-typed object with the same fields (rclpy messages);
``make_*`` build rosbags messages. FollowerStatus and FormationSpec are converted field by field
along the lists parsed from their ``.msg`` definition (:mod:`formation_ctrl.bag.types`).
"""

from __future__ import annotations

import array
import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.bag.types import (
    POSE_TYPE,
    SPEC_FIELDS,
    SPEC_KINDS,
    SPEC_TYPE,
    STATUS_FIELDS,
    STATUS_TYPE,
    STRING_TYPE,
    TWIST_TYPE,
    VECTOR3_TYPE,
    BagError,
    msg_class,
    typestore,
)
from formation_ctrl.stamps import split_ns, stamp_of

# --------------------------------------------------------------------------------------------
# poses and twists


def _inner(msg: Any, field: str, via: str) -> Any:
    """The (nested) part of ``msg`` that has ``field``, descending through ``via`` (e.g. the
    Pose inside PoseStamped, Odometry, PoseWithCovariance...: field "position", via "pose")."""
    while not hasattr(msg, field):
        msg = getattr(msg, via)
    return msg


def pose_from_msg(msg: Any) -> np.ndarray:
    """``(7,)`` [x, y, z, qx, qy, qz, qw] of a PoseStamped, Pose, Odometry or PoseWithCovariance."""
    p = _inner(msg, "position", "pose")
    pos, q = p.position, p.orientation
    return np.array([pos.x, pos.y, pos.z, q.x, q.y, q.z, q.w], dtype=float)


def fill_pose(msg: Any, pose: np.ndarray) -> Any:
    """Write a ``(7,)`` pose into ``msg`` (PoseStamped, Pose or Odometry) in place; returns msg."""
    p = _inner(msg, "position", "pose")
    v = [float(a) for a in np.asarray(pose, dtype=float).reshape(7)]
    p.position.x, p.position.y, p.position.z = v[0], v[1], v[2]
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = v[3], v[4], v[5], v[6]
    return msg


def twist_from_msg(msg: Any) -> np.ndarray:
    """``(6,)`` [vx, vy, vz, wx, wy, wz] of a TwistStamped, Twist or Odometry (body frame)."""
    t = _inner(msg, "linear", "twist")
    return np.array([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z],
                    dtype=float)


def fill_twist(msg: Any, twist: np.ndarray) -> Any:
    """Write a ``(6,)`` body twist into ``msg`` (TwistStamped, Twist or Odometry); returns msg."""
    t = _inner(msg, "linear", "twist")
    v = [float(a) for a in np.asarray(twist, dtype=float).reshape(6)]
    t.linear.x, t.linear.y, t.linear.z = v[0], v[1], v[2]
    t.angular.x, t.angular.y, t.angular.z = v[3], v[4], v[5]
    return msg


def fill_header(msg: Any, ns: int, frame_id: str = "map") -> Any:
    """Set ``msg.header`` stamp (ns) and frame_id in place; returns msg."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(ns)
    msg.header.frame_id = frame_id
    return msg


# --------------------------------------------------------------------------------------------
# FormationSpec and FollowerStatus: driven by the field lists of their .msg definitions


def _default(kind: str) -> Any:
    if kind == SPEC_TYPE:
        return spec_fields(None)
    return {"str": "", "float": 0.0, "bool": False, "int": 0, "floats": [],
            VECTOR3_TYPE: [0.0, 0.0, 0.0]}[kind]


def _normalize(kind: str, value: Any) -> Any:
    """A field value as the plain Python type of its kind (float lists for arrays)."""
    if kind == SPEC_TYPE:
        return spec_fields(value)
    if kind == "floats":
        return [float(v) for v in np.asarray(value, dtype=float).ravel()]
    if kind == VECTOR3_TYPE:
        return [float(v) for v in np.asarray(value, dtype=float).reshape(3)]
    return {"str": str, "float": float, "bool": bool, "int": int}[kind](value)


def spec_fields(spec: Mapping[str, Any] | None) -> dict[str, Any]:
    """A FormationSpec dict with defaults filled and types normalised.

    ``kind`` may be the int constant or its name (``"DISTANCE_BEARING"``, case-insensitive);
    ``reference`` a string or a list of names (joined with ``,``); ``offset`` 3 floats (m).
    """
    given = dict(spec or {})
    for key in given:
        if key not in SPEC_FIELDS:
            raise BagError(f"unknown FormationSpec field {key!r}")
    kind = given.get("kind", 0)
    if isinstance(kind, str):
        try:
            given["kind"] = SPEC_KINDS[kind.upper()]
        except KeyError:
            raise BagError(f"unknown FormationSpec kind {kind!r}") from None
    ref = given.get("reference", "")
    if not isinstance(ref, str):
        given["reference"] = ",".join(str(r) for r in ref)
    return {name: _normalize(k, given[name]) if name in given else _default(k)
            for name, k in SPEC_FIELDS.items()}


def status_fields(status: Mapping[str, Any]) -> dict[str, Any]:
    """FollowerStatus fields (without header) from a controller's ``status()`` dict.

    Missing keys get defaults (0, False, empty, NaN-free); arrays become float lists; a
    ``leader_term_true`` unknown to the follower (all NaN) is sent empty; unknown keys are an
    error (they would be silently dropped on the wire otherwise).
    """
    unknown = sorted(set(status) - set(STATUS_FIELDS))
    if unknown:
        raise BagError(f"unknown FollowerStatus field(s): {', '.join(unknown)}")
    out = {name: _normalize(k, status[name]) if name in status else _default(k)
           for name, k in STATUS_FIELDS.items()}
    if all(math.isnan(v) for v in out["leader_term_true"]):
        out["leader_term_true"] = []
    return out


def _set_float_seq(msg: Any, name: str, values: list[float]) -> None:
    current = getattr(msg, name, None)
    if isinstance(current, np.ndarray):          # rosbags
        setattr(msg, name, np.asarray(values, dtype=np.float64))
    else:                                        # rclpy: array.array('d') passes its checks
        setattr(msg, name, array.array("d", values))


def _fill(msg: Any, fields: Mapping[str, str], values: Mapping[str, Any]) -> Any:
    """Write normalised ``values`` into ``msg`` in place, field by field."""
    for name, kind in fields.items():
        value = values[name]
        if kind == SPEC_TYPE:
            _fill(getattr(msg, name), SPEC_FIELDS, value)
        elif kind == VECTOR3_TYPE:
            vec = getattr(msg, name)
            vec.x, vec.y, vec.z = value
        elif kind == "floats":
            _set_float_seq(msg, name, value)
        else:
            setattr(msg, name, value)
    return msg


def _read(msg: Any, fields: Mapping[str, str]) -> dict[str, Any]:
    """Plain values of ``fields`` of a message (inverse of :func:`_fill`)."""
    out: dict[str, Any] = {}
    for name, kind in fields.items():
        value = getattr(msg, name)
        if kind == SPEC_TYPE:
            out[name] = _read(value, SPEC_FIELDS)
        elif kind == VECTOR3_TYPE:
            out[name] = [float(value.x), float(value.y), float(value.z)]
        elif kind == "floats":
            out[name] = [float(v) for v in value]
        else:
            out[name] = _normalize(kind, value)
    return out


def _build(fields: Mapping[str, str], values: Mapping[str, Any]) -> dict[str, Any]:
    """Constructor keywords of a rosbags message from normalised ``values``."""
    kw: dict[str, Any] = {}
    for name, kind in fields.items():
        value = values[name]
        if kind == SPEC_TYPE:
            kw[name] = msg_class(SPEC_TYPE)(**_build(SPEC_FIELDS, value))
        elif kind == VECTOR3_TYPE:
            kw[name] = _vec3(*value)
        elif kind == "floats":
            kw[name] = np.asarray(value, dtype=np.float64)
        else:
            kw[name] = value
    return kw


def fill_spec(msg: Any, spec: Mapping[str, Any] | None) -> Any:
    """Write a FormationSpec dict (see :func:`spec_fields`) into ``msg`` in place."""
    return _fill(msg, SPEC_FIELDS, spec_fields(spec))


def fill_status(msg: Any, status: Mapping[str, Any]) -> Any:
    """Write a controller ``status()`` dict into a FollowerStatus ``msg`` in place (not header)."""
    return _fill(msg, STATUS_FIELDS, status_fields(status))


def spec_from_msg(msg: Any) -> dict[str, Any]:
    """FormationSpec message -> dict (inverse of :func:`fill_spec`)."""
    return _read(msg, SPEC_FIELDS)


def status_from_msg(msg: Any) -> dict[str, Any]:
    """FollowerStatus message -> dict of plain values (plus ``stamp_ns``)."""
    return {"stamp_ns": stamp_of(msg), **_read(msg, STATUS_FIELDS)}


# --------------------------------------------------------------------------------------------
# rosbags message objects


def _time(ns: int):
    sec, nsec = split_ns(ns)
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nsec)


def _header(ns: int, frame_id: str = "map"):
    return msg_class("std_msgs/msg/Header")(stamp=_time(ns), frame_id=frame_id)


def _vec3(x: float, y: float, z: float):
    return msg_class(VECTOR3_TYPE)(x=float(x), y=float(y), z=float(z))


def make_pose_stamped(pose: np.ndarray, ns: int, frame_id: str = "map"):
    """rosbags ``PoseStamped`` of a ``(7,)`` pose with stamp ns."""
    v = [float(a) for a in np.asarray(pose, dtype=float).reshape(7)]
    t = typestore().types
    return t[POSE_TYPE](header=_header(ns, frame_id), pose=t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
        orientation=t["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6])))


def make_twist_stamped(twist: np.ndarray, ns: int, frame_id: str = "base_link"):
    """rosbags ``TwistStamped`` of a ``(6,)`` body twist with stamp ns."""
    v = np.asarray(twist, dtype=float).reshape(6)
    return msg_class(TWIST_TYPE)(header=_header(ns, frame_id), twist=msg_class(
        "geometry_msgs/msg/Twist")(linear=_vec3(*v[:3]), angular=_vec3(*v[3:])))


def make_spec(spec: Mapping[str, Any] | None):
    """rosbags ``FormationSpec`` of a spec dict."""
    return msg_class(SPEC_TYPE)(**_build(SPEC_FIELDS, spec_fields(spec)))


def make_status(status: Mapping[str, Any], ns: int, frame_id: str = "map"):
    """rosbags ``FollowerStatus`` of a controller ``status()`` dict with stamp ns."""
    return msg_class(STATUS_TYPE)(header=_header(ns, frame_id),
                                  **_build(STATUS_FIELDS, status_fields(status)))


def make_string(text: str):
    """rosbags ``std_msgs/String``."""
    return msg_class(STRING_TYPE)(data=text)

"""Message types of a formation bag: type and topic names, the typestore, the field lists.

The ``msg_defs`` messages are registered in the rosbags ROS 2 Jazzy typestore from their
``.msg`` text (same RIHS01 hashes and CDR bytes as rclpy's generated code). The FollowerStatus
and FormationSpec field lists (and the FormationSpec kind constants) are read from that same
``.msg`` text, so the definition in ``msg_defs/msg`` is the only copy.
"""

from __future__ import annotations

import os
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

STATUS_TYPE = "msg_defs/msg/FollowerStatus"
SPEC_TYPE = "msg_defs/msg/FormationSpec"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
DRIVE_TYPE = "msg_defs/msg/DriveCommand"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
NEIGHBORS_TYPE = "msg_defs/msg/Neighbors"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
ODOM_TYPE = "nav_msgs/msg/Odometry"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
STRING_TYPE = "std_msgs/msg/String"
VECTOR3_TYPE = "geometry_msgs/msg/Vector3"

MARKERS_TOPIC = "/formation/markers"
RUN_INFO_TOPIC = "/formation/run_info"
SUMMARY_TOPIC = "/formation/summary"
# command kind -> (topic suffix, type); the array packing is in formation_ctrl.commands
COMMAND_TOPICS = {"twist": ("cmd_vel", TWIST_TYPE), "drive": ("cmd_drive", DRIVE_TYPE),
                  "wrench": ("cmd_wrench", WRENCH_TYPE)}


class BagError(RuntimeError):
    """A bag cannot be written or a message cannot be converted; the message says why."""


def _msg_dir_candidates() -> list[Path]:
    here = Path(__file__).resolve().parent
    out = []
    if os.environ.get("FORMATION_MSG_DIR"):
        out.append(Path(os.environ["FORMATION_MSG_DIR"]))
    out.append(here.parents[1] / "msg_defs" / "msg")                   # source tree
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
# field lists of the msg_defs messages, parsed from their .msg text (the one definition)

_BASE_KINDS = {"string": "str", "float64": "float", "float32": "float", "bool": "bool"}


def _field_kind(node: tuple) -> str:
    """Kind of a parsed field: str, float, bool, int, floats (float sequence) or a type name."""
    from rosbags.typesys.base import Nodetype

    kind, detail = node
    if kind == Nodetype.BASE:
        base = detail[0]
        return _BASE_KINDS.get(base, "int" if "int" in base else base)
    if kind == Nodetype.NAME:
        return detail
    if kind == Nodetype.SEQUENCE and detail[0] == (Nodetype.BASE, ("float64", 0)):
        return "floats"
    raise BagError(f"unsupported field type {node!r} in a msg_defs message")


@lru_cache(maxsize=None)
def _parsed(msgtype: str) -> tuple[list, list]:
    from rosbags.typesys import get_types_from_msg

    stem = msgtype.rsplit("/", 1)[-1]
    return get_types_from_msg((msg_dir() / f"{stem}.msg").read_text(), msgtype)[msgtype]


def message_fields(msgtype: str) -> dict[str, str]:
    """``{field: kind}`` of a ``msg_defs`` message without its header, in definition order.

    Kinds: ``str``, ``float``, ``bool``, ``int``, ``floats`` (float64[]) or a message type name.
    """
    return {name: _field_kind(node) for name, node in _parsed(msgtype)[1] if name != "header"}


def message_constants(msgtype: str) -> dict[str, int]:
    """``{NAME: value}`` of the constants of a ``msg_defs`` message."""
    return {name: value for name, _, value in _parsed(msgtype)[0]}


def _of_kind(fields: dict[str, str], kind: str) -> tuple[str, ...]:
    return tuple(name for name, k in fields.items() if k == kind)


STATUS_FIELDS = message_fields(STATUS_TYPE)
SPEC_FIELDS = message_fields(SPEC_TYPE)
SPEC_KINDS = message_constants(SPEC_TYPE)          # {"DISTANCE_BEARING": 0, ...}
STATUS_STRINGS = _of_kind(STATUS_FIELDS, "str")    # vehicle, controller
STATUS_SPECS = _of_kind(STATUS_FIELDS, SPEC_TYPE)  # commanded, desired, measured
STATUS_ARRAYS = _of_kind(STATUS_FIELDS, "floats")  # formation_error, leader_term_*
STATUS_FLOATS = _of_kind(STATUS_FIELDS, "float")
STATUS_BOOLS = _of_kind(STATUS_FIELDS, "bool")
STATUS_INTS = _of_kind(STATUS_FIELDS, "int")       # missed_inputs

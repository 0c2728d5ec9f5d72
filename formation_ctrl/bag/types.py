"""Message types of a formation bag: type names and the typestore.

The ``msg_defs`` messages are registered in the rosbags ROS 2 Jazzy typestore from their
``.msg`` text (same RIHS01 hashes and CDR bytes as rclpy's generated code); their field lists
and constants come from :mod:`formation_ctrl.interfaces` (the same text).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from formation_ctrl.interfaces import (  # noqa: F401
    SPEC_FIELDS,
    SPEC_KINDS,
    SPEC_TYPE,
    STATUS_ARRAYS,
    STATUS_BOOLS,
    STATUS_FIELDS,
    STATUS_FLOATS,
    STATUS_INTS,
    STATUS_SPECS,
    STATUS_STRINGS,
    STATUS_TYPE,
    message_fields,
    msg_dir,
)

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


class BagError(RuntimeError):
    """A bag cannot be written or a message cannot be converted; the message says why."""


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

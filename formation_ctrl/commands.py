"""The command vocabulary: one command message per kind of follower (ROS-free, duck-typed
messages): kinds, topics, message types and the array packing.

Controllers return a ``(6,)`` array (:class:`formation_ctrl.schemes.contract.Controller`); its
meaning depends on the vehicle, so each kind has its own topic and message type:

=========  ===============  ==================================  ====================================
kind       topic            message                             array packing
=========  ===============  ==================================  ====================================
twist      ``cmd_vel``      ``geometry_msgs/msg/TwistStamped``  body twist [vx, vy, vz, wx, wy, wz]
drive      ``cmd_drive``    ``msg_defs/msg/DriveCommand``       [a_x (m/s^2), delta (rad), 0, 0, 0, 0]
wrench     ``cmd_wrench``   ``geometry_msgs/msg/WrenchStamped`` body [X (N), Y (N), 0, 0, 0, N (N m)]
=========  ===============  ==================================  ====================================

The world applies ``drive`` as drive acceleration and road-wheel steering angle held over a step
(car followers of seed 000 §5.3), ``wrench`` as body forces (fully actuated bodies).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from formation_ctrl.bag.messages import fill_twist, twist_from_msg
from formation_ctrl.bag.types import DRIVE_TYPE, TWIST_TYPE, WRENCH_TYPE

# kind -> (topic suffix, message type)
COMMAND_TOPICS = {"twist": ("cmd_vel", TWIST_TYPE), "drive": ("cmd_drive", DRIVE_TYPE),
                  "wrench": ("cmd_wrench", WRENCH_TYPE)}


DRIVE_FIELDS = ("steering_angle", "steering_angle_velocity", "speed", "acceleration", "jerk")
"""The float64 fields of ``msg_defs/msg/DriveCommand`` after its header, in message order."""


def drive_fields(command: np.ndarray) -> np.ndarray:
    """DriveCommand field values ``(..., 5)`` (:data:`DRIVE_FIELDS` order) of packed drive
    commands ``(..., 6)`` ``[a_x (m/s^2), delta (rad), 0, 0, 0, 0]``: steering_angle = delta,
    acceleration = a_x; the informational fields (steering rate, speed, jerk) are 0."""
    c = np.asarray(command, float)
    out = np.zeros(c.shape[:-1] + (len(DRIVE_FIELDS),))
    out[..., 0], out[..., 3] = c[..., 1], c[..., 0]
    return out


def drive_command(fields: np.ndarray) -> np.ndarray:
    """Packed drive commands ``(..., 6)`` ``[a_x, delta, 0, 0, 0, 0]`` of DriveCommand field
    values ``(..., 5)`` (:data:`DRIVE_FIELDS` order); the inverse of :func:`drive_fields` on
    the applied fields."""
    f = np.asarray(fields, float)
    out = np.zeros(f.shape[:-1] + (6,))
    out[..., 0], out[..., 1] = f[..., 3], f[..., 0]
    return out


def _fill_drive(msg: Any, cmd: np.ndarray) -> Any:
    for name, value in zip(DRIVE_FIELDS, drive_fields(cmd)):
        setattr(msg, name, float(value))
    return msg


def _read_drive(msg: Any) -> np.ndarray:
    return drive_command([getattr(msg, name) for name in DRIVE_FIELDS])


def _fill_wrench(msg: Any, cmd: np.ndarray) -> Any:
    w = msg.wrench
    w.force.x, w.force.y, w.force.z = float(cmd[0]), float(cmd[1]), float(cmd[2])
    w.torque.x, w.torque.y, w.torque.z = float(cmd[3]), float(cmd[4]), float(cmd[5])
    return msg


def _read_wrench(msg: Any) -> np.ndarray:
    f, t = msg.wrench.force, msg.wrench.torque
    return np.array([f.x, f.y, f.z, t.x, t.y, t.z])


@dataclass(frozen=True)
class CommandKind:
    """Topic, type and array conversion of one kind of command message."""

    name: str
    topic_suffix: str
    type_name: str
    fill: Callable[[Any, np.ndarray], Any]      # write the (6,) array into a message
    read: Callable[[Any], np.ndarray]           # (6,) array of a message

    def topic(self, vehicle: str) -> str:
        return f"/{vehicle}/{self.topic_suffix}"


_CONVERSIONS = {"twist": (fill_twist, twist_from_msg), "drive": (_fill_drive, _read_drive),
                "wrench": (_fill_wrench, _read_wrench)}
COMMAND_KINDS = {kind: CommandKind(kind, suffix, type_name, *_CONVERSIONS[kind])
                 for kind, (suffix, type_name) in COMMAND_TOPICS.items()}
COMMAND_SUFFIXES = tuple(f"/{k.topic_suffix}" for k in COMMAND_KINDS.values())


def command_kind(name: str) -> CommandKind:
    """The :class:`CommandKind` called ``name`` (twist, drive, wrench)."""
    try:
        return COMMAND_KINDS[name]
    except KeyError:
        raise ValueError(f"unknown command kind {name!r}; known: {', '.join(COMMAND_KINDS)}") from None

"""Message adapters of the follower node: which ROS message carries a pose input or a command.

The follower runtime takes poses as arrays; this module turns each supported input message into
``(stamp_ns, frame_id, pose7)`` samples (pose ``(7,)`` [x, y, z, qx, qy, qz, qw], m, in
``frame_id``, see :mod:`formation_ctrl.pose`) and names the command message types. Per input a
node parameter chooses the type (``pose_type`` for the own pose, ``reference_pose_type`` for all
references):

=============================  ====================================  ==========================
type                           message                               default topic
=============================  ====================================  ==========================
``PoseStamped`` (default)      ``geometry_msgs/msg/PoseStamped``     ``pose``, ``/<ref>/pose``
``PoseWithCovarianceStamped``  ``geometry_msgs/msg/...Stamped``      ``pose``, ``/<ref>/pose``
``Odometry``                   ``nav_msgs/msg/Odometry``             ``odom``, ``/<ref>/odom``
``tf``                         ``tf2_msgs/msg/TFMessage``            ``/tf``
=============================  ====================================  ==========================

``tf`` takes the one direct transform parent -> child of a frame pair (nothing is composed;
a message without it gives no sample); its stamp is the transform's, its frame the parent.
Commands (twist kind): ``TwistStamped`` (default) or ``Twist`` (no header) on ``cmd_vel``.
Topic names are relative or absolute ROS names, so ``-r`` remaps them.

Only the message classes are ROS-specific; the conversions are duck-typed (no rclpy import).
``PoseStamped`` inputs are taken raw (:attr:`PoseInput.raw`): the serialized message is decoded
with numpy (:func:`formation_ctrl.bag.codec.decode_header_doubles`), much cheaper than rclpy's
deserialization into a message object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from formation_ctrl.bag.codec import decode_header_doubles
from formation_ctrl.ros.node import message_class
from formation_ctrl.stamps import stamp_ns

POSE_TYPES = ("PoseStamped", "PoseWithCovarianceStamped", "Odometry", "tf")
CMD_TYPES = ("TwistStamped", "Twist")
TF_TOPIC = "/tf"
_TYPE_NAMES = {"PoseStamped": "geometry_msgs/msg/PoseStamped",
               "PoseWithCovarianceStamped": "geometry_msgs/msg/PoseWithCovarianceStamped",
               "Odometry": "nav_msgs/msg/Odometry", "tf": "tf2_msgs/msg/TFMessage",
               "TwistStamped": "geometry_msgs/msg/TwistStamped",
               "Twist": "geometry_msgs/msg/Twist"}
Sample = tuple[int, str, np.ndarray]    # (stamp ns, frame_id, pose (7,))


class AdapterError(ValueError):
    """A bad adapter parameter (the message names the parameter and the allowed values)."""


def _pose7(pose: Any) -> np.ndarray:
    """``(7,)`` of a ``geometry_msgs/Pose``."""
    p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], dtype=float)


def from_pose_stamped(msg: Any) -> list[Sample]:
    """PoseStamped, a message or its serialized CDR (``bytes``, as a raw subscription takes it)
    -> one sample.

    Raises:
        BagError: ``bytes`` that are not little-endian plain CDR (another encapsulation) or
            are truncated; deserialize them and convert the message instead.
    """
    if isinstance(msg, bytes):
        return [decode_header_doubles(msg, 7)]
    return [(stamp_ns(msg.header.stamp), msg.header.frame_id, _pose7(msg.pose))]


def from_pose_with_covariance(msg: Any) -> list[Sample]:
    """PoseWithCovarianceStamped -> one sample (the covariance is not used)."""
    return [(stamp_ns(msg.header.stamp), msg.header.frame_id, _pose7(msg.pose.pose))]


def from_odometry(msg: Any) -> list[Sample]:
    """Odometry -> one sample: the pose of ``child_frame_id`` in ``header.frame_id`` (the twist
    is not used)."""
    return [(stamp_ns(msg.header.stamp), msg.header.frame_id, _pose7(msg.pose.pose))]


def from_tf(msg: Any, parent: str, child: str) -> list[Sample]:
    """TFMessage -> the samples of every direct transform ``parent`` -> ``child`` in it
    (usually none or one): translation and rotation of the child frame in the parent frame."""
    out = []
    for tf in msg.transforms:
        if tf.header.frame_id.lstrip("/") == parent and tf.child_frame_id.lstrip("/") == child:
            t, q = tf.transform.translation, tf.transform.rotation
            out.append((stamp_ns(tf.header.stamp), parent,
                        np.array([t.x, t.y, t.z, q.x, q.y, q.z, q.w], dtype=float)))
    return out


_CONVERTERS: dict[str, Callable[[Any], list[Sample]]] = {
    "PoseStamped": from_pose_stamped, "PoseWithCovarianceStamped": from_pose_with_covariance,
    "Odometry": from_odometry}


@dataclass(frozen=True)
class PoseInput:
    """How one pose input arrives: message type, topic and conversion."""

    kind: str                                   # one of POSE_TYPES
    type_name: str                              # package/msg/Type
    topic: str                                  # relative or absolute ROS name
    convert: Callable[[Any], list[Sample]]      # message -> samples
    raw: bool = False                           # convert takes the serialized message (bytes)

    def msg_class(self) -> type:
        """The message class (raises AdapterError when its package is not installed)."""
        try:
            return message_class(self.type_name)
        except ImportError:
            package = self.type_name.split("/")[0]
            raise AdapterError(f"pose type {self.kind!r} needs the ROS message package "
                               f"{package!r}, which is not installed (the ROS 2 wheels of this "
                               "project do not include it; a ROS 2 Jazzy install does)") from None


def pose_input(kind: str, vehicle: str | None, frame_pair: tuple[str, str] = ("map", "base_link"),
               param: str = "pose_type") -> PoseInput:
    """The :class:`PoseInput` of ``kind`` for the own pose (``vehicle`` None: topics relative to
    the node's namespace) or for reference ``vehicle`` (absolute ``/<vehicle>/...``).

    Args:
        frame_pair: (parent, child) frames of the transform used by ``kind`` ``tf``.
        param: the parameter that chose ``kind`` (for the error message).
    """
    if kind not in POSE_TYPES:
        raise AdapterError(f"parameter {param!r}: {kind!r} is not one of {', '.join(POSE_TYPES)}")
    prefix = "" if vehicle is None else f"/{vehicle}/"
    if kind == "tf":
        parent, child = (f.strip().lstrip("/") for f in frame_pair)
        if not parent or not child or parent == child:
            raise AdapterError(f"frame pair {list(frame_pair)!r} of {param!r} tf: two different "
                               "frame names (parent, child) are needed")
        return PoseInput(kind, _TYPE_NAMES[kind], TF_TOPIC,
                         lambda msg: from_tf(msg, parent, child))
    suffix = "odom" if kind == "Odometry" else "pose"
    return PoseInput(kind, _TYPE_NAMES[kind], prefix + suffix, _CONVERTERS[kind],
                     raw=kind == "PoseStamped")


def frame_pair(values: list[str], param: str) -> tuple[str, str]:
    """A ``[parent, child]`` string-array parameter as a pair."""
    if len(values) != 2:
        raise AdapterError(f"parameter {param!r}: two frame names [parent, child] expected, "
                           f"got {list(values)!r}")
    return values[0], values[1]


def command_type(kind: str) -> str:
    """``package/msg/Type`` of a twist command of ``cmd_type`` ``kind`` (TwistStamped, Twist)."""
    if kind not in CMD_TYPES:
        raise AdapterError(f"parameter 'cmd_type': {kind!r} is not one of {', '.join(CMD_TYPES)}")
    return _TYPE_NAMES[kind]

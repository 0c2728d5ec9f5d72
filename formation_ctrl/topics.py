"""Topic names of a formation run (the one list; the QoS of each is in docs/qos.md).

Per vehicle ``v``: ``/<v>/pose`` (PoseStamped, map), ``/<v>/odom`` (Odometry, ground truth for
evaluation only); per follower ``f``: its command topic (:mod:`formation_ctrl.commands`),
``/<f>/status`` (msg_defs/FollowerStatus) and, with a range sensor, ``/<f>/neighbors``
(msg_defs/Neighbors). The run-wide topics below.
"""

from __future__ import annotations

CLOCK_TOPIC = "/clock"
RUN_INFO_TOPIC = "/formation/run_info"        # std_msgs/String (YAML), latched, once, first
SUMMARY_TOPIC = "/formation/summary"          # std_msgs/String (YAML), latched, once, last
MARKERS_TOPIC = "/formation/markers"          # visualization_msgs/MarkerArray
RECORDER_PROGRESS_TOPIC = "/formation/recorder_progress"   # std_msgs/UInt64, latched
# builtin_interfaces/Time, latched: system time (CLOCK_REALTIME) at which the real-time world
# published step 0; followers use it for delay compensation
# (formation_ctrl.runtime.prediction.LinkClock)
TIME_ORIGIN_TOPIC = "/formation/time_origin"
# std_msgs/String, latched per follower: its vehicle name once its link works both ways
READY_TOPIC = "/formation/ready"


def pose_topic(vehicle: str) -> str:
    """``/<vehicle>/pose``."""
    return f"/{vehicle}/pose"


def odom_topic(vehicle: str) -> str:
    """``/<vehicle>/odom``."""
    return f"/{vehicle}/odom"


def status_topic(vehicle: str) -> str:
    """``/<vehicle>/status``."""
    return f"/{vehicle}/status"


def neighbors_topic(vehicle: str) -> str:
    """``/<vehicle>/neighbors``."""
    return f"/{vehicle}/neighbors"

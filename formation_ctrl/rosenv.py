"""Safe ROS 2 environment defaults, applied before rclpy is imported (network rule).

Every entry point of the project calls :func:`apply_defaults` first. DDS must never send a packet
to any address but loopback (../shared/STACK.md §2): discovery is confined to localhost, the
domain defaults to a fixed project domain, and logs go to a project directory instead of ~/.ros.
Fast DDS gets the project's profile file (a faster reliable-protocol heartbeat, nothing else).
Values the user set explicitly are kept.
"""

from __future__ import annotations

import os
import sys
import tempfile

DEFAULT_DOMAIN_ID = "42"
# Reliable-protocol timing (heartbeat period) for Fast DDS; see the file's comment.
FASTDDS_PROFILES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "config", "fastdds.xml")


def apply_defaults(domain_id: str | int | None = None) -> dict[str, str]:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_DOMAIN_ID and ROS_LOG_DIR unless already set.

    Args:
        domain_id: domain to use when ``ROS_DOMAIN_ID`` is unset (default 42).

    Returns:
        The three values now in force.
    """
    if "rclpy" in sys.modules and os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") is None:
        raise RuntimeError("rclpy was imported before the loopback-only DDS defaults were applied")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(domain_id if domain_id is not None
                                               else DEFAULT_DOMAIN_ID))
    os.environ.setdefault("ROS_LOG_DIR", os.path.join(tempfile.gettempdir(),
                                                      "formation_ctrl_ros_log"))
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", FASTDDS_PROFILES)
    return {k: os.environ[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID",
                                       "ROS_LOG_DIR")}

"""Test-session environment: loopback-only DDS, a private domain and log dir, set before rclpy loads."""

import os
import tempfile

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="formation_ctrl_test_ros_log_"))

from formation_ctrl import rosenv  # noqa: E402

rosenv.apply_defaults()

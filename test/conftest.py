"""Test-session environment: loopback-only DDS, a private domain and log dir, set before rclpy loads."""

import os
import tempfile

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="formation_ctrl_test_ros_log_"))

from formation_ctrl import rosenv

rosenv.apply_defaults()


import pytest


@pytest.fixture(scope="session")
def lockstep_bag_for_markers(tmp_path_factory):
    """A short recorded V-shape run (markers node on, the default)."""
    from dds_util import formation_run
    bags = tmp_path_factory.mktemp("marker_bags")
    result = formation_run("v_shape", "--t-end", "1.5", "--bag-dir", str(bags), "--name", "m")
    assert result.returncode == 0, result.stdout + result.stderr
    return bags / "m"

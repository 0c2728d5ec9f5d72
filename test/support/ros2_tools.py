"""The real ROS 2 Jazzy command line (``ros2 param``, ``ros2 topic``, ...) for tests, from
``../shared/ros2-tools`` (its README): installed once per virtual environment into a cache
directory outside the repository (``install.sh`` is idempotent), reused by later sessions.
Tests that need it skip, naming the reason, where the sources are not there."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ROOT.parent / "shared" / "ros2-tools"


def ros2_command() -> Path:
    """Path of the ``ros2`` wrapper for this interpreter's environment (installed on first
    use, about a minute); skips the test where the tools cannot be had."""
    installer = SOURCES / "install.sh"
    if not installer.exists():
        pytest.skip(f"the ROS 2 command-line sources are not there ({SOURCES})")
    venv = Path(sys.prefix)
    key = hashlib.sha256(str(venv).encode()).hexdigest()[:12]
    target = Path(tempfile.gettempdir()) / "formation_ctrl_ros2_tools" / key
    try:
        done = subprocess.run(["bash", str(installer), str(venv), str(target)], text=True,
                              capture_output=True, timeout=1200)
    except subprocess.TimeoutExpired:
        pytest.skip(f"ros2-tools install.sh did not finish within 20 min (into {target})")
    if done.returncode != 0:
        pytest.skip(f"ros2-tools install.sh failed: {(done.stderr or done.stdout)[-500:]}")
    return target / "bin" / "ros2"

"""Test-session environment: loopback-only DDS, a private domain and log dir, set before rclpy loads.

The suite runs on every core (pytest-xdist, ``-n auto --dist loadfile`` in pytest.ini; one file's
tests share one worker, so a module's shared run is made once). A test marked ``realtime`` (wall
clock) or ``exclusive`` (it looks at host-wide state: processes, shared memory) runs alone: it
takes a session-wide exclusive lock that every other test takes shared (:func:`_exclusion`).

``--cpu-hog`` (or ``FORMATION_TEST_CPU_HOG=1``) runs the session beside one busy process per core,
the hostile condition of a loaded CI machine; ``pytest -m realtime --cpu-hog`` runs the real-time
tests that way (docs/realtime_tests.md).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Iterator

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="formation_ctrl_test_ros_log_"))

from formation_ctrl import rosenv

rosenv.apply_defaults()


import pytest

HOG_ENV = "FORMATION_TEST_CPU_HOG"
_hogs: list[subprocess.Popen] = []


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--cpu-hog", action="store_true", default=False,
                     help=f"run beside one busy process per core (also: {HOG_ENV}=1)")


def cpu_hog_requested(config: pytest.Config) -> bool:
    """True when the session runs beside the CPU hog (option or environment variable)."""
    return bool(config.getoption("--cpu-hog")) or os.environ.get(HOG_ENV, "") not in ("", "0")


def pytest_configure(config: pytest.Config) -> None:
    """Start the hog: one busy interpreter per core, for the whole session."""
    if not cpu_hog_requested(config) or hasattr(config, "workerinput"):
        return
    for _ in range(os.cpu_count() or 1):
        _hogs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                      stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL))


def pytest_unconfigure(config: pytest.Config) -> None:
    """Stop the hog processes, each by its PID (no leftovers)."""
    while _hogs:
        proc = _hogs.pop()
        proc.kill()
        proc.wait(timeout=10)


def pytest_report_header(config: pytest.Config) -> str | None:
    if _hogs:
        return f"cpu hog: {len(_hogs)} busy processes (pids {', '.join(str(p.pid) for p in _hogs)})"
    return None


@pytest.fixture(scope="session")
def lockstep_bag_for_markers(tmp_path_factory):
    """A short recorded V-shape run (markers node on, the default)."""
    from dds_util import formation_run
    bags = tmp_path_factory.mktemp("marker_bags")
    result = formation_run("v_shape", "--t-end", "1.5", "--bag-dir", str(bags), "--name", "m")
    assert result.returncode == 0, result.stdout + result.stderr
    return bags / "m"


@contextlib.contextmanager
def _exclusion(item: pytest.Item) -> Iterator[None]:
    """Run ``item`` alone if it is marked ``realtime`` or ``exclusive``, else beside other
    shared tests. A readers-writer lock over two files of this session (xdist's testrunuid):
    an exclusive test holds the turnstile while it waits, so shared tests queue behind it."""
    run = getattr(item.config, "workerinput", {}).get("testrunuid")
    if run is None:                       # not under xdist: one test at a time anyway
        yield
        return
    folder = Path(tempfile.gettempdir()) / f"formation_ctrl_tests_{run}"
    folder.mkdir(exist_ok=True)
    alone = any(item.get_closest_marker(m) for m in ("realtime", "exclusive"))
    with open(folder / "turnstile", "a") as turnstile, open(folder / "tests", "a") as tests:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        if not alone:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        fcntl.flock(tests, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(tests, fcntl.LOCK_UN)
            fcntl.flock(turnstile, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    """Set-up (with the module fixtures it creates), call and teardown under :func:`_exclusion`."""
    with _exclusion(item):
        yield

"""pytest plugin of formation_ctrl (entry point ``pytest11``: ``formation_ctrl``).

Fixtures:

* ``formation_run`` – :func:`sim_world.testing.formation_run` with its files (bags, ROS
  logs, scenario files) in the test's ``tmp_path``:
  ``r = formation_run("v_shape", t_end=3.0)``;
* ``formation_follower`` – a factory of :class:`sim_world.testing.FollowerHarness` (files
  in ``tmp_path``), every follower stopped when the test ends:
  ``f = formation_follower(params); cmd, status = f.step(0, own_pose, leader_pose)``.

Loading the plugin confines DDS discovery to loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE``,
unless set) and applies :func:`formation_ctrl.rosenv.apply_defaults` at configuration, before
any test imports rclpy; rclpy itself is imported only when a fixture is used.
Disable with ``-p no:formation_ctrl``.
"""

from __future__ import annotations

import os
from typing import Any, Callable

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def pytest_configure(config: pytest.Config) -> None:
    from formation_ctrl import rosenv
    rosenv.apply_defaults()


@pytest.fixture(name="formation_run")
def formation_run_fixture(tmp_path) -> Callable[..., Any]:
    """``formation_run(scenario, *args, **overrides) -> RunResult`` with files in tmp_path."""
    from sim_world.testing.run import formation_run

    def run(scenario, *args: str, **overrides: Any):
        overrides.setdefault("workdir", tmp_path)
        return formation_run(scenario, *args, **overrides)
    return run


@pytest.fixture(name="formation_follower")
def formation_follower_fixture(tmp_path) -> Callable[..., Any]:
    """``formation_follower(params, name="f1", **kwargs) -> FollowerHarness`` (stopped at
    the end of the test)."""
    from sim_world.testing.ros import FollowerHarness
    started: list[FollowerHarness] = []

    def start(params, name: str = "f1", **kwargs: Any) -> FollowerHarness:
        kwargs.setdefault("workdir", tmp_path / f"follower_{name}_{len(started)}")
        harness = FollowerHarness(params, name, **kwargs)
        started.append(harness)
        return harness
    yield start
    for harness in reversed(started):
        harness.close()

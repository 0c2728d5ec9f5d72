"""Testing formation_ctrl over DDS from pytest: runs, single followers, bags (loopback only).

A pytest plugin (:mod:`sim_world.testing.plugin`, registered with the ``pytest11`` entry
point, so installing formation_ctrl enables it) provides the fixtures ``formation_run`` and
``formation_follower``; the functions below work without pytest too.

* :func:`formation_run` / :class:`RunResult` – one ``formation-run`` in a private domain, with
  its bag and evaluation (:mod:`sim_world.testing.run`; :class:`RunNotStarted` when the
  run never started);
* :class:`FollowerHarness` – one ``follower`` process against scripted poses;
  :class:`RosProbe`, :func:`start_follower` – the pieces it is made of
  (:mod:`sim_world.testing.ros`);
* :func:`private_env`, :func:`allocate_domain` – loopback-only environments in domains no
  other process holds (:mod:`sim_world.testing.env`);
* :func:`stop_process`, :func:`clean_shared_memory` (:mod:`sim_world.testing.processes`);
* :func:`read_bag` – every message of a bag, deserialized.

Importing this package does not import rclpy (only the ROS helpers do, when used).
"""

from __future__ import annotations

from sim_world.testing.env import BIN, allocate_domain, private_env
from sim_world.testing.processes import clean_shared_memory, stop_process
from sim_world.testing.ros import FollowerHarness, RosProbe, start_follower
from sim_world.testing.run import RunNotStarted, RunResult, formation_run, option_args, read_bag

__all__ = ["BIN", "FollowerHarness", "RosProbe", "RunNotStarted", "RunResult", "allocate_domain",
           "clean_shared_memory", "formation_run", "option_args", "private_env", "read_bag",
           "start_follower", "stop_process"]

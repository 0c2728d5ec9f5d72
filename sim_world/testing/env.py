"""Environments for child node processes of a test: loopback-only DDS in a private domain.

Each call of :func:`private_env` gets a ROS domain (100..199) that no other process using this
module or any formation run holds at the same time (the lock files of
:func:`formation_ctrl.rosenv.try_lock`, held until the process exits); the environment lends the
domain to the children (:func:`formation_ctrl.rosenv.lease`), so a ``formation-run`` started
with it runs in that domain. A process holds at most :data:`MAX_HELD` domains and then reuses
them in turn, so a run must be finished before :data:`MAX_HELD` newer environments are made.
"""

from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

from formation_ctrl.rosenv import DOMAIN_LOCK_DIR, DomainLock, lease, try_lock

BIN = Path(sys.executable).parent       # the environment's executables (formation-run, follower)
DOMAINS = range(100, 200)               # private domains (the project default is 42)
MAX_HELD = 16

_held: list[tuple[int, DomainLock]] = []
_calls = itertools.count()


def allocate_domain() -> int:
    """A ROS domain id in :data:`DOMAINS` held by this process only (see the module text)."""
    n = next(_calls)
    if len(_held) < MAX_HELD:
        mine = {d for d, _ in _held}
        start = os.getpid() + n
        for i in range(len(DOMAINS)):
            domain = DOMAINS[(start + i) % len(DOMAINS)]
            if domain in mine:
                continue
            handle = try_lock(domain, "sim_world.testing")
            if handle is not None:
                _held.append((domain, handle))
                return domain
    if not _held:
        raise RuntimeError(f"no free ROS domain in {DOMAINS.start}..{DOMAINS.stop - 1}: every "
                           f"one is held by another process (locks in {DOMAIN_LOCK_DIR})")
    return _held[n % len(_held)][0]


def private_env(**extra: str) -> dict[str, str]:
    """Environment for a child process: this one's, with loopback-only discovery
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and a private ``ROS_DOMAIN_ID``.

    Args:
        extra: further variables to set (e.g. ``ROS_LOG_DIR``, ``PYTHONPATH``).
    """
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    domain = allocate_domain()
    env.update(lease(next(lock for d, lock in _held if d == domain)))   # formation-run may use it
    env.update(extra)
    return env

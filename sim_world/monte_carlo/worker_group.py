"""The process group of the local Dask workers.

:func:`sim_world.monte_carlo.cluster.local_cluster` has its workers forked from a forkserver
that preloads this module with :data:`FORKSERVER_ENV` set to the parent's pid: on that import
(in the forkserver only) the forkserver leaves the terminal's foreground process group for a
group of its own, which every worker it forks inherits. A Ctrl-C, which the terminal sends to
its foreground group, then reaches ``formation-mc`` only (not the workers: no traceback of
theirs), and :func:`~sim_world.monte_carlo.cluster.abort_local_workers` stops them all by that
group. Imported anywhere else (the variable unset, or naming another parent) it does nothing.
"""

from __future__ import annotations

import os

FORKSERVER_ENV = "FORMATION_MC_FORKSERVER_PARENT"
"""Set to the parent's pid in the forkserver's environment only (while it is spawned)."""


def _leave_foreground_group() -> None:
    if os.environ.pop(FORKSERVER_ENV, None) == str(os.getppid()):
        os.setpgid(0, 0)


_leave_foreground_group()

"""Checkpoint of a follower controller's learned state (ROS-free): saved periodically, restored
when the follower restarts."""

from __future__ import annotations

import os
from typing import Any

import numpy as np


class Checkpoint:
    """Periodic save of a controller's learned state, restored when the follower restarts.

    A restarted adaptive controller would otherwise learn from zero while the leader drives at
    speed (and may not re-converge). Saved atomically (write, then rename), so a crash never
    leaves a torn file; a controller whose ``learned_state()`` is empty is not checkpointed.
    ``logger`` is anything with ``info(msg)`` and ``warning(msg)``.
    """

    def __init__(self, path: str, period: float) -> None:
        self.path = path
        self.period = period      # s, scenario time between saves
        self.last = -float("inf")

    def restore(self, controller: Any, logger: Any) -> None:
        """Load the saved state into ``controller`` (if a file exists and fits)."""
        if not self.path or not os.path.exists(self.path) or not controller.learned_state():
            return
        try:
            with np.load(self.path) as data:
                controller.restore_learned_state(dict(data))
            logger.info(f"restored the learned state from {self.path}")
        except (OSError, ValueError, KeyError) as err:
            logger.warning(f"checkpoint {self.path} not used: {err}")

    def maybe_save(self, controller: Any, t: float, logger: Any) -> None:
        """Save the learned state if ``period`` s have passed since the last save (t in s)."""
        if not self.path or t - self.last < self.period:
            return
        state = controller.learned_state()
        if not state:
            return
        self.last = t
        state = controller.learned_state()
        if not state:
            return
        tmp = f"{self.path}.tmp.npz"
        try:
            np.savez(tmp, **state)
            os.replace(tmp, self.path)
        except OSError as err:
            logger.warning(f"cannot save checkpoint {self.path}: {err}")

"""The follower runtime (ROS-free): input checks, synchronisation, stale-reference watchdog,
prediction, delay compensation, start wait and checkpoints around a scheme's controller.

:class:`FollowerRuntime` is one follower, :class:`RuntimeGroup` several stepping one batched
controller. The follower node, the offline simulator, the link model and the bag re-run drive
them; see :mod:`formation_ctrl.runtime.follower`.
"""

from __future__ import annotations

from formation_ctrl.runtime.follower import (
                                             FollowerRuntime,
                                             QuietLogger,
                                             RuntimeConfig,
                                             RuntimeLogger,
                                             StepInputs,
                                             StepOutput,
)
from formation_ctrl.runtime.group import RuntimeGroup

__all__ = ["FollowerRuntime", "QuietLogger", "RuntimeConfig", "RuntimeGroup", "RuntimeLogger",
           "StepInputs", "StepOutput"]

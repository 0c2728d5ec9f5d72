"""Tyre force laws (ROS-free), shared by every vehicle model of the project.

One copy of the Pacejka Magic Formula (spec NN_ADAPTIVE_LEADER_FOLLOWER §11); it serves the
single-track leader (:mod:`sim_world.leader_model`, scalar and batched) and the car
plant (:mod:`sim_world.dynamics`).
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np


def pacejka_lateral_force(alpha: Any, c_alpha: Any, d: Any, c: float, e: float,
                          xp: ModuleType = np) -> Any:
    """Lateral tyre force ``F_y = D sin(C atan(B a - E (B a - atan(B a))))`` (N).

    Args:
        alpha: slip angle (rad), float or array.
        c_alpha: cornering stiffness (N/rad, slope at alpha = 0); ``B = c_alpha / (C D)``.
        d: peak factor ``D = mu F_z`` (N).
        c, e: shape factor C and curvature factor E.
        xp: the math module to evaluate with: :mod:`numpy` (arrays, default) or :mod:`math`
            (Python floats, faster for scalar loops); both give the same formula.
    """
    ba = c_alpha / (c * d) * alpha
    return d * xp.sin(c * xp.atan(ba - e * (ba - xp.atan(ba))))

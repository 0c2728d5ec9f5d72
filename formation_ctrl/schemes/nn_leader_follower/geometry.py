"""Leader–follower geometry of the NN scheme (seed 000 §5.2; spec NN_ADAPTIVE_LEADER_FOLLOWER
§10): the V-shape specifications.

The specification ``f = [d, phi_L]`` of a follower relative to the leader, its slot and the
leader's part of its rate are the distance-bearing kind of :mod:`formation_ctrl.slots`.
Conventions of :mod:`formation_ctrl.geometry`.
"""

from __future__ import annotations

import math

import numpy as np


def v_shape_constants(d1: float, d2: float) -> tuple[float, float]:
    """Distance L (m) and bearing magnitude phi (rad) of the rear V followers (spec §10).

    Follower 1 is d1 straight behind the leader, followers 2 and 3 are d2 from follower 1 on the
    two 45 deg rear diagonals: ``L = sqrt(d1^2 + d2^2 + sqrt(2) d1 d2)``,
    ``phi = arcsin(d2 / (sqrt(2) L))``. (10, 7) gives (15.7479 m, 0.3197 rad).
    """
    big_l = math.sqrt(d1 * d1 + d2 * d2 + math.sqrt(2.0) * d1 * d2)
    return big_l, math.asin(d2 / (math.sqrt(2.0) * big_l))


def v_shape_specs(d1: float, d2: float) -> np.ndarray:
    """``(3, 2)`` commands f_c = [d, phi] of followers 1 (behind), 2 (left, phi<0), 3 (right)."""
    big_l, phi = v_shape_constants(d1, d2)
    return np.array([[d1, 0.0], [big_l, -phi], [big_l, phi]])

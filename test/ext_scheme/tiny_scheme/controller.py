"""Proportional go-to-slot law for a unicycle (vehicle side, ROS-free).

The slot is ``s = p_L + R(psi_L) d`` (offset d in the leader's body frame, m). With the slot
error in the follower's body frame ``[e_x, e_y] = R(theta)^T (s - p)`` (m) the follower commands

    v = k_v e_x,   omega = k_y e_y + k_psi wrap(psi_L - theta)

clipped to ``limits.speed`` (m/s) and ``limits.yaw_rate`` (rad/s). No feed-forward: behind a
leader at speed U it settles about U / k_v behind its slot (an example, not a good controller).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.geometry import wrap
from formation_ctrl.params import ParamSpec, check_update, validate_params
from formation_ctrl.pose import planar
from formation_ctrl.schemes.contract import ControllerBase
from formation_ctrl.slots import BODY_OFFSET, body_offset_slot

PARAMETERS = [
    ParamSpec("vehicle", "t1", "name of the controlled vehicle (status only)"),
    ParamSpec("dt", 0.05, "control step (s)", 1e-4, 1.0),
    ParamSpec("spec.offset", [-1.0, 0.0, 0.0], "slot offset [x, y, z] (m, leader body frame; z "
              "ignored)", -1e3, 1e3, length=3, runtime=True),
    ParamSpec("gain.speed", 1.0, "k_v (1/s)", 0.0, 100.0, runtime=True),
    ParamSpec("gain.lateral", 2.0, "k_y (1/(m s))", 0.0, 100.0, runtime=True),
    ParamSpec("gain.heading", 1.0, "k_psi (1/s)", 0.0, 100.0, runtime=True),
    ParamSpec("limits.speed", 1.5, "|v| limit (m/s)", 1e-3, 100.0, runtime=True),
    ParamSpec("limits.yaw_rate", 1.5, "|omega| limit (rad/s)", 1e-3, 100.0, runtime=True),
]


def controller_from_params(params: Mapping[str, Any]) -> "GoToSlot":
    """A controller from a flat parameter dict (raises ParameterError)."""
    return GoToSlot(validate_params(PARAMETERS, params))


class GoToSlot(ControllerBase):
    """One follower; reference_poses[0] is the leader."""

    def __init__(self, params: dict[str, Any]) -> None:
        self.params = params
        self._status: dict[str, Any] = {}

    def update_params(self, changed: Mapping[str, Any]) -> None:
        """Any parameter but ``vehicle`` and ``dt`` can change at runtime (all-or-nothing)."""
        check_update(PARAMETERS, self.params, changed)
        self.params = validate_params(PARAMETERS, {**self.params, **changed})

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray) -> np.ndarray:
        """Twist ``[v, 0, 0, 0, 0, omega]`` for [t, t + dt]."""
        p = self.params
        lead = planar(np.asarray(reference_poses, float)[0])
        own = planar(np.asarray(own_pose, float))
        d = np.asarray(p["spec.offset"][:2], float)
        slot = body_offset_slot(lead, d)
        c, s = math.cos(own[2]), math.sin(own[2])
        gx, gy = slot - own[:2]
        ex, ey = c * gx + s * gy, -s * gx + c * gy
        v = float(np.clip(p["gain.speed"] * ex, -p["limits.speed"], p["limits.speed"]))
        w = float(np.clip(p["gain.lateral"] * ey + p["gain.heading"] * wrap(lead[2] - own[2]),
                          -p["limits.yaw_rate"], p["limits.yaw_rate"]))
        spec = {"kind": BODY_OFFSET, "reference": "leader", "offset": [float(d[0]), float(d[1]), 0.0]}
        self._status = {"controller": "tiny", "commanded": spec, "desired": spec,
                        "position_error": float(math.hypot(gx, gy)), "commanded_speed": v,
                        "commanded_yaw_rate": w}
        return np.array([v, 0.0, 0.0, 0.0, 0.0, w])

    def status(self) -> dict[str, Any]:
        """FollowerStatus fields of the last step."""
        return dict(self._status)

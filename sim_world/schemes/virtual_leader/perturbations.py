"""Monte-Carlo perturbations of ``virtual_leader``: :data:`HOOKS`.

* ``initial_pose``: the offsets are added to the followers' ``x``, ``y`` and ``heading``
  columns (map frame).
* ``maneuver.steering_scale`` multiplies the amplitude of vl1's yaw rate; the scheme has no
  surge-acceleration profile, so ``maneuver.acceleration_scale`` is not supported.
* ``model`` is not supported. The position error is the controllers' ``status.position_error``.
"""

from __future__ import annotations

import copy
from typing import Any

from sim_world.monte_carlo.config import MCConfig
from sim_world.monte_carlo.hooks import MonteCarloHooks
from sim_world.monte_carlo.variants import Variants
from sim_world.setup import Setup


def variant_scenario(scenario: dict[str, Any], setup: Setup, var: Variants,
                     i: int) -> dict[str, Any]:
    """Run i: follower x, y, heading columns perturbed, the VL1 yaw-rate amplitude times the
    steering scale."""
    sc = copy.deepcopy(scenario)
    fol = sc["followers"]
    for j in range(len(fol["x"])):
        fol["x"][j] = float(fol["x"][j]) + float(var.position_offset[i, j, 0])
        fol["y"][j] = float(fol["y"][j]) + float(var.position_offset[i, j, 1])
        fol["heading"][j] = float(fol["heading"][j]) + float(var.heading_offset[i, j])
    yr = sc.get("virtual_leaders", {}).get("vl1", {}).get("yaw_rate")
    if isinstance(yr, dict) and "amplitude" in yr:
        yr["amplitude"] = float(yr["amplitude"]) * float(var.steering_scale[i])
    return sc


def _notes(cfg: MCConfig) -> list[str]:
    if "steering_scale" in cfg.active_fields():
        return ["virtual_leader: maneuver = steering_scale on vl1.yaw_rate.amplitude"]
    return []


HOOKS = MonteCarloHooks(
    randomizations=frozenset({"initial_pose", "maneuver.steering_scale"}),
    variant_scenario=variant_scenario,
    notes=_notes,
)

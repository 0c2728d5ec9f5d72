"""Scheme ``nn_leader_follower``: NN-based adaptive leader-follower formation of underactuated
ground vehicles (seed 000 §5.2; spec NN_ADAPTIVE_LEADER_FOLLOWER).

``controller`` is the vehicle side (the follower's law); ``world`` builds a run of a scenario
(the simulator side, imported only by the simulator).
"""

from __future__ import annotations

from typing import Any, Mapping

from formation_ctrl.schemes.contract import InputNeeds, Scheme
from formation_ctrl.schemes.nn_leader_follower.controller import (PARAMETERS, batch_from_params,
                                                                  controller_from_params,
                                                                  resolve_params)


def _needs(params: Mapping[str, Any]) -> InputNeeds:
    """The ``true_delta`` comparison baseline reads the leader's true twist."""
    return InputNeeds(leader_twist=resolve_params(params)["law"] == "true_delta")


SCHEME = Scheme(
    name="nn_leader_follower",
    summary="NN adaptive leader-follower, underactuated ground vehicles (seed 000 §5.2)",
    spec_kind="distance_bearing",
    parameters=PARAMETERS,
    controller_from_params=controller_from_params,
    batch_from_params=batch_from_params,
    needs=_needs,
    world=f"{__name__}.world:build_setup",
    monte_carlo=f"{__name__}.monte_carlo:HOOKS",
    scenario_sections=("leader", "formation", "followers", "controller"),
)

"""Scheme ``nn_leader_follower``: NN-based adaptive leader-follower formation of underactuated
ground vehicles (seed 000 §5.2; spec NN_ADAPTIVE_LEADER_FOLLOWER).

``controller`` is the vehicle side (the follower's law, with ``geometry``); the simulator's side
is :mod:`sim_world.schemes.nn_leader_follower`.
"""

from __future__ import annotations

from typing import Any, Mapping

from formation_ctrl.schemes.contract import InputNeeds, scheme_folder
from formation_ctrl.schemes.nn_leader_follower.controller import resolve_params, robot_params


def _needs(params: Mapping[str, Any]) -> InputNeeds:
    """The ``true_delta`` comparison baseline reads the leader's true twist."""
    return InputNeeds(leader_twist=resolve_params(params)["law"] == "true_delta")


SCHEME = scheme_folder(
    __name__, "nn_leader_follower", spec_kind="distance_bearing", needs=_needs,
    robot_params=robot_params,
    description="NN adaptive leader-follower, underactuated ground vehicles (seed 000 §5.2)")

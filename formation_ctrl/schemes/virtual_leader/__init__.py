"""Scheme ``virtual_leader``: scalable formation generation with two virtual leaders and
feedback linearization, surface (2-D) and underwater (3-D) vehicles (seed 001; spec
VIRTUAL_LEADER_FORMATION), optionally with the collision-avoidance filter of
:mod:`formation_ctrl.safety`.

``controller`` is the vehicle side; ``world`` builds a run of a scenario (simulator side).
"""

from __future__ import annotations

from typing import Any, Mapping

from formation_ctrl.schemes.contract import InputNeeds, Scheme
from formation_ctrl.schemes.virtual_leader.controller import (PARAMETERS, batch_from_params,
                                                              controller_from_params)


def _needs(params: Mapping[str, Any]) -> InputNeeds:
    """The safety filter senses the neighbours with the vehicle's own range sensor."""
    return InputNeeds(neighbors=bool(params.get("safety.enabled", False)))


SCHEME = Scheme(
    name="virtual_leader",
    summary="two virtual leaders, feedback linearization, USV 2-D / UUV 3-D (seed 001)",
    spec_kind="virtual_leader",
    parameters=PARAMETERS,
    controller_from_params=controller_from_params,
    batch_from_params=batch_from_params,
    needs=_needs,
    world=f"{__name__}.world:build_setup",
    monte_carlo=f"{__name__}.monte_carlo:HOOKS",
    scenario_sections=("dimension", "virtual_leaders", "controller", "followers",
                       "default_preset", "presets", "preset", "safety", "sensing"),
)

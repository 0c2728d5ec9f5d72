"""Scheme ``virtual_leader``: scalable formation generation with two virtual leaders and
feedback linearization, surface (2-D) and underwater (3-D) vehicles (seed 001; spec
VIRTUAL_LEADER_FORMATION), optionally with the collision-avoidance filter of
:mod:`formation_ctrl.safety`.

``controller`` is the vehicle side; the simulator's side (world builder, the virtual leaders'
motion, the vehicle models, studies) is :mod:`sim_world.schemes.virtual_leader`.
"""

from __future__ import annotations

from typing import Any, Mapping

from formation_ctrl.schemes.contract import InputNeeds, scheme_folder


def _needs(params: Mapping[str, Any]) -> InputNeeds:
    """The safety filter senses the neighbours with the vehicle's own range sensor."""
    return InputNeeds(neighbors=bool(params.get("safety.enabled", False)))


SCHEME = scheme_folder(
    __name__, "virtual_leader", spec_kind="virtual_leader", needs=_needs,
    description="two virtual leaders, USV 2-D / UUV 3-D (seed 001)")

"""Scheme ``virtual_leader``: scalable formation generation with two virtual leaders and
feedback linearization, surface (2-D) and underwater (3-D) vehicles (seed 001; spec
VIRTUAL_LEADER_FORMATION), optionally with the collision-avoidance filter of
:mod:`formation_ctrl.safety`.

``controller`` is the vehicle side; ``world`` builds a run of a scenario (simulator side).
"""

from __future__ import annotations

from typing import Any, Mapping

from formation_ctrl.schemes.contract import InputNeeds, scheme_folder


def _needs(params: Mapping[str, Any]) -> InputNeeds:
    """The safety filter senses the neighbours with the vehicle's own range sensor."""
    return InputNeeds(neighbors=bool(params.get("safety.enabled", False)))


SCHEME = scheme_folder(
    __name__, "virtual_leader", spec_kind="virtual_leader", needs=_needs, scenario_sections=(
        "dimension", "virtual_leaders", "controller", "followers", "default_preset", "presets",
        "preset", "safety", "sensing"), summary="two virtual leaders, USV 2-D / UUV 3-D (seed 001)")

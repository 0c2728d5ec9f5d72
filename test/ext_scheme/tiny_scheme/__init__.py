"""Scheme ``tiny``: proportional go-to-slot formation of unicycles, shipped by a package of its
own and found by formation_ctrl through the ``formation_ctrl.schemes`` entry point.

``controller`` is the vehicle side, ``world`` the simulator side (loaded lazily, by name).
"""

from __future__ import annotations

from pathlib import Path

from formation_ctrl.schemes.contract import Scheme
from tiny_scheme.controller import PARAMETERS, controller_from_params

SCHEME = Scheme(
    name="tiny",
    summary="proportional go-to-slot formation of unicycles (entry-point example)",
    spec_kind="body_offset",
    parameters=PARAMETERS,
    controller_from_params=controller_from_params,
    world="tiny_scheme.world:build_setup",
    scenario_dir=Path(__file__).parent / "scenarios",
)

"""Scheme ``multibody``: constraint-force (Lagrange multiplier) multibody formation of cars
(seed 000 §5.3; spec MULTIBODY_CONSTRAINT_FORMATION).

``controller`` is the vehicle side; ``world`` builds a run of a scenario (simulator side).
"""

from __future__ import annotations

from formation_ctrl.schemes.contract import Scheme
from formation_ctrl.schemes.multibody.controller import PARAMETERS, controller_from_params

SCHEME = Scheme(
    name="multibody",
    summary="constraint-force (Lagrange multiplier) multibody formation of cars (seed 000 §5.3)",
    spec_kind="body_offset",
    parameters=PARAMETERS,
    controller_from_params=controller_from_params,
    world=f"{__name__}.world:build_setup",
    scenario_sections=("world", "vehicle", "plant", "leader", "followers", "controller",
                       "default_preset", "presets"),
)

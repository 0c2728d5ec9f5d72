"""Scheme ``multibody``: constraint-force (Lagrange multiplier) multibody formation of cars
(seed 000 §5.3; spec MULTIBODY_CONSTRAINT_FORMATION).

``controller`` is the vehicle side; ``world`` builds a run of a scenario (simulator side).
"""

from __future__ import annotations

from formation_ctrl.schemes.contract import scheme_folder

SCHEME = scheme_folder(
    __name__, "multibody", spec_kind="body_offset", scenario_sections=(
        "world", "vehicle", "plant", "leader", "followers", "controller", "default_preset",
        "presets"), summary="constraint-force multibody formation of cars (seed 000 §5.3)")

"""Scheme ``multibody``: constraint-force (Lagrange multiplier) multibody formation of cars
(seed 000 §5.3; spec MULTIBODY_CONSTRAINT_FORMATION).

``controller`` is the vehicle side (with ``vehicle_model``, the single-track car model the law is
designed on); the simulator's side is :mod:`sim_world.schemes.multibody`.
"""

from __future__ import annotations

from formation_ctrl.schemes.contract import scheme_folder

SCHEME = scheme_folder(
    __name__, "multibody", spec_kind="body_offset",
    description="constraint-force multibody formation of cars (seed 000 §5.3)")

"""Scheme ``consensus``: distributed consensus formation of unicycles, Robotarium style
(single-integrator consensus on formation offsets with a leader-tracking term, mapped to the
unicycle by the near-identity diffeomorphism); a comparison baseline.

``controller`` is the vehicle side (the follower's law); the simulator's side (world builder,
scenarios) is :mod:`sim_world.schemes.consensus`.
"""

from __future__ import annotations

from formation_ctrl.schemes.consensus.controller import robot_params
from formation_ctrl.schemes.contract import scheme_folder

SCHEME = scheme_folder(
    __name__, "consensus", spec_kind="body_offset", robot_params=robot_params,
    description="distributed consensus formation of unicycles, Robotarium style (baseline)")

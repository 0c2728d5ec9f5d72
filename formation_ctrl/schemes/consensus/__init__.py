"""Scheme ``consensus``: distributed consensus formation of unicycles, Robotarium style
(single-integrator consensus on formation offsets with a leader-tracking term, mapped to the
unicycle by the near-identity diffeomorphism); a comparison baseline.

``controller`` is the vehicle side (the follower's law); ``world`` builds a run of a scenario
(the simulator side, imported only by the simulator). Scenarios ship in ``scenarios/``.
"""

from __future__ import annotations

from pathlib import Path

from formation_ctrl.schemes.consensus.controller import PARAMETERS, controller_from_params
from formation_ctrl.schemes.contract import Scheme

SCHEME = Scheme(
    name="consensus",
    summary="distributed consensus formation of unicycles, Robotarium style (baseline)",
    spec_kind="body_offset",
    parameters=PARAMETERS,
    controller_from_params=controller_from_params,
    world=f"{__name__}.world:build_setup",
    scenario_dir=Path(__file__).parent / "scenarios",
    scenario_sections=("leader", "graph", "followers", "controller"),
)

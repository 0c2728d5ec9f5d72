"""Scheme ``consensus``: distributed consensus formation of unicycles, Robotarium style
(single-integrator consensus on formation offsets with a leader-tracking term, mapped to the
unicycle by the near-identity diffeomorphism); a comparison baseline.

``controller`` is the vehicle side (the follower's law); ``world`` builds a run of a scenario
(the simulator side, imported only by the simulator). Scenarios ship in ``scenarios/``.
"""

from __future__ import annotations

from formation_ctrl.schemes.contract import scheme_folder

SCHEME = scheme_folder(
    __name__, "consensus", spec_kind="body_offset", scenario_sections=(
        "leader", "graph", "followers", "controller"),
    summary="distributed consensus formation of unicycles, Robotarium style (baseline)")

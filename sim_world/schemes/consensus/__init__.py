"""World side of ``consensus`` (:mod:`formation_ctrl.schemes.consensus`): ``builder``
(scenario -> Setup: the leader model or a recording, unicycle followers) and ``scenarios/``
(``consensus_line``). No Monte-Carlo perturbations of its own: ``formation-mc`` applies the
generic ones.
"""

from __future__ import annotations

from sim_world.bench.declaration import BenchDeclaration, BenchTask
from sim_world.world_side import world_folder

WORLD = world_folder(__name__, scenario_sections=("leader", "graph", "followers", "controller"),
                     bench=BenchDeclaration({"line": BenchTask("consensus_line"),
                                             "line_diff_drive": BenchTask(
                                                 "consensus_line_diff_drive"),
                                             "line_boat": BenchTask("line_boat")},
                                            recorded_leader=True))

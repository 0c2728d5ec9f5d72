"""World side of ``nn_leader_follower`` (:mod:`formation_ctrl.schemes.nn_leader_follower`):
``builder`` (scenario -> Setup: the leader model or a recording, unicycle followers),
``perturbations`` (its Monte-Carlo randomizations and batched runner), ``studies`` (the spec §15
table row of an offline run), ``scenarios/`` (``v_shape``).
"""

from __future__ import annotations

from sim_world.bench.declaration import BenchDeclaration, BenchTask
from sim_world.world_side import world_folder

WORLD = world_folder(__name__, scenario_sections=("leader", "formation", "followers",
                                                  "controller"),
                     bench=BenchDeclaration(
                         {"v_shape": BenchTask("v_shape", ("precise", "engineered", "true_delta")),
                          "v_diff_drive": BenchTask("v_shape_diff_drive"),
                          "v_car": BenchTask("v_shape_car")},
                         recorded_leader=True))

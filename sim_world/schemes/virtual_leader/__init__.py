"""World side of ``virtual_leader`` (:mod:`formation_ctrl.schemes.virtual_leader`): ``builder``
(scenario -> Setup), the world models (``vehicles``: speed-state unicycle USVs and kinematic
UUVs; ``reference_motion``: the virtual leaders' motion), ``perturbations`` (its Monte-Carlo
randomizations), ``studies`` (offline runs with the spec's figures, scaling and random-start
studies) and ``scenarios/`` (``hexagon``, ``hexagon_3d``, ``hexagon_safe``, the scaled ones).
"""

from __future__ import annotations

from sim_world.bench.declaration import BenchDeclaration, BenchTask
from sim_world.world_side import world_folder

WORLD = world_folder(__name__, scenario_sections=(
    "dimension", "virtual_leaders", "controller", "followers", "default_preset", "presets",
    "preset", "safety", "sensing"),
    bench=BenchDeclaration({"hexagon": BenchTask("hexagon", ("literal_C", "literal_P")),
                            "hexagon_3d": BenchTask("hexagon_3d"),
                            "hexagon_safe": BenchTask("hexagon_safe")}))

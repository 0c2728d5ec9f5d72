"""World side of ``multibody`` (:mod:`formation_ctrl.schemes.multibody`): ``builder``
(scenario -> Setup: the leader's programme and the RK4-integrated car or body plants, the
scheme's car model :mod:`formation_ctrl.schemes.multibody.vehicle_model`), ``studies`` (the spec
§9 figures of a run) and ``scenarios/`` (``v_shape_multibody``, ``..._fully_actuated``).
"""

from __future__ import annotations

from sim_world.bench.declaration import BenchDeclaration, BenchTask
from sim_world.world_side import world_folder

WORLD = world_folder(__name__, scenario_sections=(
    "world", "vehicle", "plant", "leader", "followers", "controller", "default_preset",
    "presets"),
    bench=BenchDeclaration({"v_shape_cars": BenchTask("v_shape_multibody", (
        "underactuated", "fully_actuated", "underactuated_truth"))}))

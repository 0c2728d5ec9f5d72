"""Scenarios of a vehicle class: the top-level ``vehicle_class`` field, the class's model
leader and what every follower of the class gets (ROS-free).

A scenario with ``vehicle_class: NAME|FILE`` (:func:`formation_ctrl.vehicle_class.
load_vehicle_class`) is a formation of vehicles of that class:

* its leader may be the class's **model leader**: ``leader: {regime: REGIME}`` drives one of
  the synthetic regimes of :mod:`sim_world.leader_recordings` (``drive``: every regime the class
  has, in one run), noise-free at the class's highest pose rate, replayed like a recording (no
  bag needed). ``formation-run --leader-bag`` replaces it with a recording of the class;
* every follower's runtime gets the class's parameters
  (:func:`formation_ctrl.runtime.limits.class_runtime_params`, as on a robot): its command
  limits and safe stop, the class's health bounds for its slots, its stale timeout;
* the scheme's world builder derives its gains from the class by the rule of
  :func:`formation_ctrl.vehicle_class.gain_scaling` (see each builder).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from formation_ctrl.vehicle_class import (
    VehicleClass,
    VehicleClassError,
    load_vehicle_class,
)
from sim_world.leader_recordings import REGIMES, RecordingSpecError, make_recording
from sim_world.scenario_fields import field_error


def scenario_class(scenario: Mapping[str, Any]) -> VehicleClass | None:
    """The scenario's ``vehicle_class`` (None when it has none).

    Raises:
        ScenarioError: naming the field (unknown class, invalid class file).
    """
    name = scenario.get("vehicle_class")
    if name is None:
        return None
    if not isinstance(name, str) or not name:
        raise field_error("vehicle_class", f"expected a class name or file, got {name!r}")
    try:
        return load_vehicle_class(name)
    except VehicleClassError as err:
        raise field_error("vehicle_class", str(err)) from None


def model_leader(cls: VehicleClass, regime: Any) -> tuple[np.ndarray, np.ndarray]:
    """The class's model leader: regime ``regime`` noise-free at the class's highest pose rate,
    as the stamps ``(N,)`` (ns from its start) and planar poses ``(N, 3)`` [x, y, psi] of a
    pose stream (:mod:`sim_world.recorded_leader` replays it like a recording).

    Raises:
        ScenarioError: naming ``leader.regime`` (unknown, or impossible for the class).
    """
    if not isinstance(regime, str) or regime not in REGIMES:
        raise field_error("leader.regime", f"{regime!r} is not one of {', '.join(REGIMES)}")
    try:
        rec = make_recording(cls, regime, rate=cls.pose_rate[1], noise=(0.0, 0.0), jitter=0.0)
    except RecordingSpecError as err:
        raise field_error("leader.regime", str(err)) from None
    return np.round(rec.t * 1e9).astype(np.int64), rec.pose.copy()

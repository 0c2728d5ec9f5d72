"""World builder of ``nn_leader_follower``: NN adaptive leader–follower formation (seed 000 §5.2).

World vehicles ``[leader, f1, ..., fn]``: the leader replays its precomputed single-track
trajectory (:mod:`sim_world.leader_model`, ignores commands), the followers are kinematic
unicycles (:class:`sim_world.vehicles.Unicycle`). Every follower runs
:class:`formation_ctrl.schemes.nn_leader_follower.controller.NNAdaptiveController` on the leader's
and its own pose.

Scenario sections (see ``scenarios/v_shape.yaml``):

* ``leader``: ``name`` (default "leader") plus :func:`sim_world.leader_model.leader_config`,
  or a ``recording`` replayed from ``initial`` (:func:`sim_world.recorded_leader.world_leader`;
  ``t_end`` is then at most the recording's end). For t < 0 (pre-initialisation) the leader
  drives straight at u(0), reaching its t = 0 pose.
* ``formation``: ``{type: v_shape, d1, d2}`` (followers in order behind / rear-left /
  rear-right) or ``{type: explicit}`` with a ``spec: {distance, bearing}`` per follower.
* ``followers``: list of ``{name, initial: {x, y, heading}, spec?}``; the initial position is
  in the leader's axes at ``t_start`` (m) and ``heading`` is ``at_leader`` or a yaw relative to
  the leader's heading (rad).
* ``controller``: ``preset`` (default preset of the run) and ``overrides`` (parameter names of
  :data:`formation_ctrl.schemes.nn_leader_follower.controller.PARAMETERS`, applied to every follower).
* ``vehicle_class`` (optional, :mod:`sim_world.class_scenarios`): the gains scaled to the
  class (:func:`class_parameters`; ``overrides`` still win), its limits and health bounds in
  every follower's runtime, and ``leader: {regime: ...}`` its model leader.

``preinit.time`` is set to ``-t_start`` (0 when t_start >= 0).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.params import ParameterError
from formation_ctrl.runtime.limits import class_runtime_params
from formation_ctrl.schemes.nn_leader_follower import SCHEME
from formation_ctrl.schemes.nn_leader_follower.controller import (
    PARAM_NAMES,
    PRESETS,
    class_parameters,
    controller_from_params,
    resolve_params,
)
from formation_ctrl.schemes.nn_leader_follower.geometry import v_shape_specs
from formation_ctrl.schemes.nn_leader_follower.params import SPECS
from sim_world.class_scenarios import scenario_class
from sim_world.recorded_leader import world_leader
from sim_world.scenario_fields import field_error as _err
from sim_world.scenario_fields import finite_number as _num
from sim_world.scenario_fields import mapping as _mapping
from sim_world.setup import Setup
from sim_world.vehicles import PlanarWorld, Unicycle


def _follower_specs(scenario: Mapping[str, Any], followers: list) -> list[tuple[float, float]]:
    form = scenario.get("formation", {"type": "explicit"})
    if not isinstance(form, Mapping):
        raise _err("formation", "expected a mapping")
    kind = form.get("type", "explicit")
    if kind == "v_shape":
        if len(followers) != 3:
            raise _err("followers", "formation type v_shape needs exactly 3 followers")
        d1, d2 = (_spec_value("spec.distance", form.get(k), f"formation.{k}") for k in ("d1", "d2"))
        specs = v_shape_specs(d1, d2)
        out = [(float(a), float(b)) for a, b in specs]
    elif kind == "explicit":
        out = []
    else:
        raise _err("formation.type", f"{kind!r} is not one of v_shape, explicit")
    for i, f in enumerate(followers):
        if "spec" in f:
            spec = _mapping(f["spec"], f"followers.{i}.spec")
            d = _spec_value("spec.distance", spec.get("distance"), f"followers.{i}.spec.distance")
            b = _spec_value("spec.bearing", spec.get("bearing", 0.0), f"followers.{i}.spec.bearing")
            if i < len(out):
                out[i] = (d, b)
            else:
                out.append((d, b))
        elif i >= len(out):
            raise _err(f"followers.{i}.spec", "missing (formation type explicit)")
    return out


def slot_offsets(specs: list[tuple[float, float]]) -> np.ndarray:
    """Body-frame offsets ``(n, 2)`` (m) of distance-bearing slots (d, phi)."""
    d, phi = np.asarray(specs, float).T
    return np.column_stack([-d * np.cos(phi), -d * np.sin(phi)])


def _spec_value(param: str, value: Any, field: str) -> float:
    """A formation-specification value checked against the controller parameter's range, the
    error naming the scenario field it came from."""
    try:
        return SPECS[param].check(_num(value, field))
    except ParameterError as err:
        raise _err(field, str(err).partition(": ")[2]) from None


def initial_state(leader: np.ndarray, init: Mapping[str, Any], field: str) -> np.ndarray:
    """A follower's initial [x, y, psi] (map) of its ``initial`` section: x, y in the leader's
    axes (m), ``heading`` at_leader or a yaw relative to the leader's (rad)."""
    xr, yr = _num(init.get("x"), field + ".x"), _num(init.get("y"), field + ".y")
    c, s = math.cos(leader[2]), math.sin(leader[2])
    x, y = leader[0] + c * xr - s * yr, leader[1] + s * xr + c * yr
    heading = init.get("heading", "at_leader")
    if heading == "at_leader":
        psi = math.atan2(leader[1] - y, leader[0] - x)
    else:
        psi = leader[2] + _num(heading, field + ".heading")
    return np.array([x, y, psi])


def build_setup(scenario: dict[str, Any], preset: str | None = None) -> Setup:
    """Setup of an ``nn_leader_follower`` scenario (mapping already top-level validated).

    Args:
        scenario: the scenario mapping.
        preset: controller preset (``literal``, ``engineered``, ``precise``, ``true_delta``,
            ``no_nn``);
            None takes ``controller.preset`` of the scenario.

    Raises:
        ScenarioError: naming the offending field.
    """
    dt, t_start, t_end = (_num(scenario.get(k), k) for k in ("dt", "t_start", "t_end"))
    if t_end <= max(t_start, 0.0):
        raise _err("t_end", "must be > max(t_start, 0)")
    leader_name, traj, t_end = world_leader(scenario, dt, t_start, t_end)
    followers = scenario.get("followers")
    if not isinstance(followers, list) or not followers:
        raise _err("followers", "expected a non-empty list")
    names = []
    for i, f in enumerate(followers):
        if not isinstance(f, Mapping) or not isinstance(f.get("name"), str):
            raise _err(f"followers.{i}.name", "each follower needs a name")
        names.append(f["name"])
    if len(set(names + [leader_name])) != len(names) + 1:
        raise _err("followers", "vehicle names must be unique")
    specs = _follower_specs(scenario, followers)
    leader0 = traj.sample(t_start)[0]
    init = np.array([initial_state(leader0, _mapping(f.get("initial"), f"followers.{i}.initial",
                                                      {}), f"followers.{i}.initial")
                     for i, f in enumerate(followers)])

    ctrl = _mapping(scenario.get("controller"), "controller", {})
    preset = preset or ctrl.get("preset", "literal")
    if not isinstance(preset, str) or preset not in PRESETS:
        raise _err("controller.preset", f"{preset!r} is not one of {', '.join(PRESETS)}")
    cls = scenario_class(scenario)
    overrides = dict(_mapping(ctrl.get("overrides"), "controller.overrides", {}))
    if cls is not None:
        overrides = {**class_parameters(cls, min(d for d, _ in specs)), **overrides}
    bad = sorted(set(overrides) - PARAM_NAMES)
    if bad:
        raise _err("controller.overrides", f"unknown parameter(s) {', '.join(bad)}")
    base = {"preset": preset, **overrides, "dt": dt, "spec.reference": leader_name,
            "preinit.time": max(0.0, -t_start)}
    by_name = dict(zip(names, specs))
    try:  # validate once, up front
        for n in names:
            resolve_params({**base, "vehicle": n, "spec.distance": by_name[n][0],
                            "spec.bearing": by_name[n][1]})
    except ParameterError as exc:
        raise _err("controller.overrides", str(exc)) from None

    def controller_params(name: str) -> dict[str, Any]:
        d, b = by_name[name]
        return resolve_params({**base, "vehicle": name, "spec.distance": d, "spec.bearing": b})

    def make_controller(name: str):
        return controller_from_params(controller_params(name))

    world_vehicles = [leader_name] + names

    def make_world() -> PlanarWorld:
        return PlanarWorld(world_vehicles, {leader_name: traj.sample}, names, Unicycle(),
                           init, dt, t_start)

    return Setup(scenario=scenario, scheme=SCHEME, dt=dt, t_start=t_start,
                 n_steps=int(round((t_end - t_start) / dt)), world_vehicles=world_vehicles,
                 follower_names=names, reference_names=[leader_name], make_world=make_world,
                 make_controller=make_controller, controller_params=controller_params,
                 preset=preset, leader_trajectory=traj,
                 extra={"specs": by_name, "initial_states": init},
                 runtime_params=class_runtime_params(cls, slot_offsets(specs)) if cls else {})

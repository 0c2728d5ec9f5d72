"""World builder of ``consensus``: a scenario -> :class:`sim_world.setup.Setup`.

World vehicles ``[leader, f1, ..., fn]``: the leader replays the single-track car trajectory of
:mod:`sim_world.leader_model` (ignores commands), the followers are kinematic unicycles
(:class:`sim_world.vehicles.Unicycle`). Each follower runs
:class:`formation_ctrl.schemes.consensus.controller.ConsensusController` on the poses of the
leader and of every follower (``reference_names = [leader, f1, ..., fn]``; it uses its
neighbours' rows and its own pose).

Scenario sections (see ``scenarios/consensus_line.yaml``):

* ``leader``: ``name`` (default "leader") plus :func:`sim_world.leader_model.leader_config`,
  or a ``recording`` replayed from ``initial`` (:func:`sim_world.recorded_leader.world_leader`;
  ``t_end`` is then at most the recording's end).
* ``followers``: list of ``{name, offset: [x, y], initial: {x, y, heading}, neighbors?}``;
  ``offset`` is the slot in the leader's body frame (m), ``initial`` the start position in the
  leader's axes at ``t_start`` (m) and the yaw relative to the leader's (rad, default 0).
* ``graph``: ``chain`` (default: each follower listens to the previous and next one of the
  list), ``complete``, ``none`` (leader tracking only) or ``explicit`` (each follower's
  ``neighbors`` list).
* ``vehicle_class`` (optional, :mod:`sim_world.class_scenarios`): gains scaled to the class
  (:func:`class_parameters`; ``overrides`` still win), its limits and health bounds in every
  follower's runtime, and ``leader: {regime: ...}`` its model leader.
* ``controller``: ``overrides`` (names of
  :data:`formation_ctrl.schemes.consensus.controller.PARAMETERS`, applied to every follower).
  The scheme has no presets.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.params import ParameterError
from formation_ctrl.runtime.limits import class_runtime_params
from formation_ctrl.schemes.consensus import SCHEME
from formation_ctrl.schemes.consensus.controller import (
    PARAMETERS,
    class_parameters,
    class_spacing,
    controller_from_params,
    resolve_params,
)
from sim_world.class_scenarios import scenario_class
from sim_world.recorded_leader import world_leader
from sim_world.scenario_fields import field_error as _err
from sim_world.scenario_fields import finite_number as _num
from sim_world.setup import Setup
from sim_world.vehicles import PlanarWorld, Unicycle

GRAPHS = ("chain", "complete", "none", "explicit")
_PARAM_NAMES = {s.name for s in PARAMETERS}
_SET_BY_WORLD = {"vehicle", "dt", "graph.references", "graph.neighbors", "graph.offsets",
                 "spec.offset"}


def _followers(scenario: Mapping[str, Any], leader_name: str) -> tuple[list[str], np.ndarray]:
    """Follower names and offsets ``(n, 2)`` (m, leader body frame)."""
    followers = scenario.get("followers")
    if not isinstance(followers, list) or not followers:
        raise _err("followers", "expected a non-empty list")
    names, offsets = [], []
    for i, f in enumerate(followers):
        if not isinstance(f, Mapping) or not isinstance(f.get("name"), str):
            raise _err(f"followers.{i}.name", "each follower needs a name")
        off = f.get("offset")
        if not isinstance(off, list) or len(off) != 2:
            raise _err(f"followers.{i}.offset", "expected [x, y] (m, leader body frame)")
        names.append(f["name"])
        offsets.append([_num(v, f"followers.{i}.offset") for v in off])
    if len(set(names + [leader_name])) != len(names) + 1:
        raise _err("followers", "vehicle names must be unique")
    return names, np.array(offsets)


def neighbor_lists(scenario: Mapping[str, Any], names: list[str]) -> dict[str, list[str]]:
    """Each follower's neighbours from the ``graph`` section."""
    kind = scenario.get("graph", "chain")
    if kind not in GRAPHS:
        raise _err("graph", f"{kind!r} is not one of {', '.join(GRAPHS)}")
    if kind == "chain":
        return {n: names[max(i - 1, 0):i] + names[i + 1:i + 2] for i, n in enumerate(names)}
    if kind == "complete":
        return {n: [m for m in names if m != n] for n in names}
    if kind == "none":
        return {n: [] for n in names}
    out = {}
    for i, f in enumerate(scenario["followers"]):
        nbrs = f.get("neighbors", [])
        if not isinstance(nbrs, list) or any(m not in names or m == f["name"] for m in nbrs):
            raise _err(f"followers.{i}.neighbors", "expected a list of other follower names")
        out[f["name"]] = list(nbrs)
    return out


def _initial_state(leader: np.ndarray, init: Mapping[str, Any], field: str) -> np.ndarray:
    """[x, y, psi] (m, m, rad, map) of an initial pose given in the leader's axes."""
    xr, yr = _num(init.get("x"), field + ".x"), _num(init.get("y"), field + ".y")
    c, s = math.cos(leader[2]), math.sin(leader[2])
    return np.array([leader[0] + c * xr - s * yr, leader[1] + s * xr + c * yr,
                     leader[2] + _num(init.get("heading", 0.0), field + ".heading")])


def _overrides(scenario: Mapping[str, Any], preset: str | None) -> dict[str, Any]:
    ctrl = scenario.get("controller", {}) or {}
    if preset or ctrl.get("preset"):
        raise _err("controller.preset", "scheme consensus has no presets")
    overrides = dict(ctrl.get("overrides", {}) or {})
    bad = sorted(set(overrides) - _PARAM_NAMES)
    if bad:
        raise _err("controller.overrides", f"unknown parameter(s) {', '.join(bad)}")
    fixed = sorted(set(overrides) & _SET_BY_WORLD)
    if fixed:
        raise _err("controller.overrides", f"{', '.join(fixed)} come(s) from the scenario")
    return overrides


def build_setup(scenario: dict[str, Any], preset: str | None = None) -> Setup:
    """Setup of a ``consensus`` scenario (mapping already top-level validated).

    Raises:
        ScenarioError: naming the offending field.
    """
    dt, t_start, t_end = (_num(scenario.get(k), k) for k in ("dt", "t_start", "t_end"))
    if t_start < 0 or t_end <= t_start:
        raise _err("t_start", "need 0 <= t_start < t_end")
    leader_name, traj, t_end = world_leader(scenario, dt, t_start, t_end)
    names, offsets = _followers(scenario, leader_name)
    neighbors = neighbor_lists(scenario, names)
    overrides = _overrides(scenario, preset)
    cls = scenario_class(scenario)
    if cls is not None:
        overrides = {**class_parameters(cls, class_spacing(offsets.tolist())), **overrides}
    leader0 = traj.sample(t_start)[0]
    init = np.array([_initial_state(leader0, f.get("initial", {}), f"followers.{i}.initial")
                     for i, f in enumerate(scenario["followers"])])
    refs = [leader_name] + names

    def controller_params(name: str) -> dict[str, Any]:
        return resolve_params({**overrides, "vehicle": name, "dt": dt,
                               "graph.references": ",".join(refs),
                               "graph.neighbors": ",".join(neighbors[name]),
                               "graph.offsets": [float(v) for v in offsets.ravel()],
                               "spec.offset": [*map(float, offsets[names.index(name)]), 0.0]})

    try:  # validate once, up front
        for n in names:
            controller_params(n)
    except ParameterError as exc:
        raise _err("controller.overrides", str(exc)) from None

    def make_world() -> PlanarWorld:
        return PlanarWorld(refs, {leader_name: traj.sample}, names, Unicycle(), init, dt, t_start)

    return Setup(scenario=scenario, scheme=SCHEME, dt=dt, t_start=t_start,
                 n_steps=int(round((t_end - t_start) / dt)), world_vehicles=list(refs),
                 follower_names=names, reference_names=list(refs), make_world=make_world,
                 make_controller=lambda n: controller_from_params(controller_params(n)),
                 controller_params=controller_params, leader_trajectory=traj,
                 extra={"initial_states": init, "offsets": dict(zip(names, offsets)),
                        "neighbors": neighbors},
                 runtime_params=class_runtime_params(cls, offsets) if cls else {})

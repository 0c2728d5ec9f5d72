"""Bag-driven re-run: follower controllers run offline against the reference poses of a bag.

Simulator side (it rebuilds the recorded scenario's world for a closed-loop re-run); used by
``formation-replay --rerun``. The bag is read and evaluated with :mod:`formation_ctrl.evaluation`.
Each follower is a :class:`~formation_ctrl.runtime.FollowerRuntime` in lockstep (exact) mode, as
the DDS follower node runs it, fed the inputs its scheme needs (reference poses, own pose,
neighbours, the leader's twist for a comparison baseline). Followers that shared a process in
the run (run_info ``follower_groups``) step one :class:`~formation_ctrl.runtime.RuntimeGroup`
again: a batched controller is the same math, vectorized, equal only to round-off to one
controller per follower, and a re-run is compared bit for bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.evaluation import (
    EvaluationError,
    default_windows,
    evaluate_follower,
    format_value,
    in_window,
    load_run,
    window_metrics,
)
from formation_ctrl.runtime import FollowerRuntime, RuntimeConfig, RuntimeGroup
from formation_ctrl.runtime.health import HealthLimits
from formation_ctrl.runtime.limits import CommandLimits
from formation_ctrl.schemes import Scheme, SchemeError, get_scheme
from formation_ctrl.slots import formation_geometry
from formation_ctrl.stamps import stamp_ns
from formation_ctrl.topics import neighbors_topic
from sim_world.scenario import WorldBuilderError, build_setup
from sim_world.stepping import WorldStepper


def _scheme(name: str) -> Scheme:
    try:
        return get_scheme(name)
    except SchemeError as err:
        raise EvaluationError(f"scheme {name!r} is not available for a re-run: {err}") from err


def recorded_neighbors(run: Any, follower: str) -> dict[int, np.ndarray]:
    """``{stamp ns: (m, 3)}`` body-frame detections recorded on ``/<follower>/neighbors``."""
    topic = run.bag.topics.get(neighbors_topic(follower))
    if topic is None or not topic.count:
        return {}
    out = {}
    for msg in topic.decode_all():
        out[stamp_ns(msg.header.stamp)] = np.array(
            [[p.x, p.y, p.z] for p in msg.positions], float).reshape(-1, 3)
    return out


def _steppers(runtimes: dict[str, FollowerRuntime], groups: list[list[str]]
              ) -> tuple[list, set[str]]:
    """One callable per process of the run, ``step(ns) -> {follower: StepOutput}`` (the
    followers of a recorded group, all of them re-run, step one :class:`RuntimeGroup`), and the
    followers that share their group's reference inputs (fed through the group's first)."""
    batched = all(rt.scheme.batch_from_params is not None for rt in runtimes.values())
    grouped = [list(g) for g in groups
               if batched and len(g) > 1 and all(f in runtimes for f in g)]
    alone = [f for f in runtimes if not any(f in g for g in grouped)]
    steppers, shared = [], set()
    for group in grouped:
        batch = RuntimeGroup([runtimes[f] for f in group])
        shared |= {group[i] for i in batch.shared}
        steppers.append(lambda ns, b=batch, g=group: {g[i]: out for i, out in b.step(ns)})
    for f in alone:
        steppers.append(lambda ns, f=f: {f: runtimes[f].step(ns)})
    return steppers, shared


def rerun(path: str | Path, preset: str | None = None,
          overrides: Mapping[str, Any] | None = None, closed_loop: bool = True,
          followers: Sequence[str] | None = None, input_guard: bool | None = None
          ) -> dict[str, Any]:
    """Run follower controllers offline against the reference poses recorded in a bag.

    The controllers are built by the scheme's ``controller_from_params`` from the parameters in
    ``/formation/run_info`` (``preset`` given: from the scenario rebuilt with that preset;
    ``overrides``: parameter values replaced in every follower). The reference (leader / virtual
    leader) poses and the leader's odometry come from the bag; a follower whose scheme senses
    its neighbours gets them from the rebuilt world (closed loop) or from the recorded
    ``/<f>/neighbors`` (open loop). A step whose inputs are rejected holds the last command.

    Args:
        input_guard: pass every input pose through the follower runtime's
            :class:`~formation_ctrl.runtime.input_guard.PoseGuard` (quaternion normalisation,
            rejection) exactly as the DDS follower node does.
            None: on for DDS bags (mode lockstep/realtime), off for offline bags, so an unchanged
            controller reproduces either bitwise.
        closed_loop: True: the followers are simulated with the scenario's world model driven by
            the re-run commands (their recorded poses are not used; the world's own leader is
            ignored). False: the controllers see the recorded follower poses (open loop: "what
            would this controller command in the recorded situation").

    Returns:
        dict with per follower ``max_abs_command_difference`` ``(6,)``, ``identical`` (bitwise
        equal commands on every compared step), ``n_compared``, and the re-run and recorded
        ``max_position_error`` per window; plus ``commands`` arrays for plotting.

    Raises:
        EvaluationError: no run_info/parameters in the bag, or the scheme cannot be built.
        WorldBuilderError: the scheme's world builder failed (its bug).
    """
    run = load_run(path)
    if not run.info.get("followers"):
        raise EvaluationError(f"{run.path}: no controller parameters in /formation/run_info: "
                              "cannot re-run")
    scheme = _scheme(run.scheme)
    names = list(followers or run.followers)
    params = {f: dict(run.info["followers"][f]) for f in names}
    setup = None
    if preset is not None or closed_loop:
        try:
            setup = build_setup(run.info["scenario"], preset)
        except WorldBuilderError:
            raise
        except Exception as err:
            raise EvaluationError(f"{run.path}: cannot rebuild the recorded scenario: {err}"
                                  ) from err
        if preset is not None:
            params = {f: dict(setup.controller_params(f)) for f in names}
    for f in names:
        params[f].update(overrides or {})
    if input_guard is None:
        input_guard = run.info.get("mode") in ("lockstep", "realtime")
    refs_names = {f: run.references[f] for f in names}
    recorded = dict(run.info.get("runtime") or {})    # vehicle class, health bounds
    try:
        runtimes = {f: FollowerRuntime(scheme, params[f], RuntimeConfig(
            name=f, references=tuple(refs_names[f]), sync="exact", t_start=run.t_start,
            dt=run.dt, input_guard=bool(input_guard), limits=CommandLimits.from_params(recorded),
            health=HealthLimits.from_params(recorded))) for f in names}
        steppers, shared_refs = _steppers(runtimes, run.info.get("follower_groups") or [])
    except Exception as err:
        raise EvaluationError(f"cannot build the controllers: {err}") from err
    all_refs = sorted({r for f in names for r in refs_names[f]})
    stamps = run.poses[all_refs[0]].stamp_ns
    for r in all_refs[1:]:
        stamps = np.intersect1d(stamps, run.poses[r].stamp_ns, assume_unique=True)
    lead0 = all_refs[0]
    n = len(stamps)
    cmds = {f: np.full((n, 6), np.nan) for f in names}
    own_log = {f: np.full((n, 7), np.nan) for f in names}
    spec_log = {f: np.zeros((n, 7)) for f in names}
    ref_pose = {r: run.poses[r].values[run.poses[r].at(stamps)[0]] for r in all_refs}
    lead_tw = None
    if lead0 in run.odom:
        i, ok = run.odom[lead0].at(stamps)
        lead_tw = np.where(ok[:, None], run.odom[lead0].values[i, 7:13], np.nan)
    if lead_tw is None and any(rt.needs.leader_twist for rt in runtimes.values()):
        raise EvaluationError(f"{run.path}: no /{lead0}/odom: the scheme's comparison baseline "
                              "needs the leader's twist")
    sensing = {f for f in names if runtimes[f].needs.neighbors}
    stepper = WorldStepper(setup, sensing=bool(sensing)) if closed_loop else None
    wnames = list(setup.world_vehicles) if closed_loop else []
    seen = {} if closed_loop else {f: recorded_neighbors(run, f) for f in sensing}
    for f in seen:
        if not seen[f]:
            raise EvaluationError(f"{run.path}: no /{f}/neighbors recorded: an open-loop re-run "
                                  "of its safety filter needs them")
    for k in range(n):
        ns = int(stamps[k])
        sample = stepper.sample(k) if closed_loop else None
        fed = set()
        for f in names:
            rt = runtimes[f]
            if closed_loop:
                own = sample.poses[wnames.index(f)]
            else:
                i, ok = run.poses[f].at(stamps[k:k + 1])
                if not ok[0]:
                    continue
                own = run.poses[f].values[i[0]]
            for r in refs_names[f] if f not in shared_refs else ():
                rt.on_reference(r, ns, "map", ref_pose[r][k])
            if f in sensing:
                detections = (sample.neighbors[setup.follower_names.index(f)] if closed_loop
                              else seen[f].get(ns))
                if detections is not None:
                    rt.on_neighbors(ns, detections)
            if rt.needs.leader_twist:
                rt.on_leader_twist(ns, lead_tw[k])
            rt.on_own_pose(ns, "map", np.asarray(own), ns)
            fed.add(f)
        outputs = {f: out for step_group in steppers for f, out in step_group(ns).items()}
        step_cmd = []
        for f in names:
            rt, out = runtimes[f], outputs.get(f)
            if f not in fed:
                step_cmd.append(np.zeros(6))
                continue
            if out is None:                     # an input rejected or missing: command held
                step_cmd.append(rt.last_command())
                continue
            u = np.asarray(out.command, dtype=float).reshape(6)
            cmds[f][k], own_log[f][k] = u, rt.own[1]
            st = out.controller_status.get("commanded") or {}
            spec_log[f][k] = (int(st.get("kind", run.spec_kind)),
                              float(st.get("distance", 0.0)), float(st.get("bearing", 0.0)),
                              float(st.get("elevation", 0.0)),
                              *[float(v) for v in (list(st.get("offset", [0, 0, 0])) + [0, 0, 0])[:3]])
            step_cmd.append(u)
        if closed_loop:
            full = np.zeros((len(setup.follower_names), 6))
            for j, f in enumerate(setup.follower_names):
                if f in names:
                    full[j] = step_cmd[names.index(f)]
                else:
                    full[j] = run.cmds[f].values[run.cmds[f].at(stamps[k:k + 1])[0][0]]
            stepper.advance(full)
    t_all = run.time(stamps)
    t0 = max(0.0, float(t_all[0])) if t_all[-1] > 0 else float(t_all[0])
    wins = default_windows(run, t0, float(t_all[-1]))
    out: dict[str, Any] = {"bag": str(run.path), "closed_loop": closed_loop,
                           "input_guard": bool(input_guard),
                           "preset": preset or run.info.get("preset"),
                           "recorded_preset": run.info.get("preset"),
                           "overrides": dict(overrides or {}), "mode": run.info.get("mode"),
                           "followers": {}, "commands": {}}
    for f in names:
        rec = run.cmds.get(f)
        idx, found = rec.at(stamps) if rec is not None else (None, np.zeros(n, bool))
        diff = np.abs(cmds[f][found] - rec.values[idx[found]]) if found.any() else np.zeros((0, 6))
        g_new = formation_geometry(spec_log[f][:, 0].astype(int), spec_log[f],
                                   np.stack([ref_pose[r] for r in refs_names[f]], axis=1),
                                   own_log[f])
        fe = evaluate_follower(run, f, wins, t0)
        entry = {"n_compared": int(found.sum()),
                 "max_abs_command_difference": diff.max(axis=0).tolist() if diff.size else None,
                 "identical": bool(found.any() and np.array_equal(
                     cmds[f][found], rec.values[idx[found]])),
                 "rerun": {name: window_metrics(g_new, in_window(t_all, a, b))
                           ["max_position_error"] for name, (a, b) in wins.items()},
                 "recorded": {name: fe.metrics["windows"][name]["max_position_error"]
                              for name in wins}}
        out["followers"][f] = entry
        out["commands"][f] = {"t": t_all, "rerun": cmds[f],
                              "recorded": np.where(found[:, None], rec.values[idx], np.nan)
                              if rec is not None else None}
    out["identical"] = all(e["identical"] for e in out["followers"].values())
    return out


def format_rerun(result: Mapping[str, Any]) -> str:
    """Terminal table of :func:`rerun`."""
    lines = [f"re-run of {result['bag']} ({'closed' if result['closed_loop'] else 'open'} loop, "
             f"preset {result['preset']} vs recorded {result['recorded_preset']})",
             f"{'follower':<9} {'steps':>6} {'max|Δu|':>10} {'max|Δv|':>10} {'max|Δr|':>10} "
             f"{'identical':>9} {'max|e| rec (steady)':>20} {'max|e| rerun':>13}"]
    for f, e in result["followers"].items():
        d = e["max_abs_command_difference"] or [None] * 6
        lines.append(f"{f:<9} {e['n_compared']:>6} {format_value(d[0]):>10} "
                     f"{format_value(d[1]):>10} {format_value(d[5]):>10} {str(e['identical']):>9} "
                     f"{format_value(e['recorded'].get('steady')):>20} "
                     f"{format_value(e['rerun'].get('steady')):>13}")
    lines.append("IDENTICAL" if result["identical"] else "DIFFERENT")
    return "\n".join(lines)

"""The metrics of one benchmark run, through the one evaluation.

:func:`offline_run_data` puts a simulation's series into the
:class:`~formation_ctrl.evaluation.load.RunData` a bag of the same run decodes to (stamps
``k * round(dt * 1e9)`` ns, log times equal to the stamps, the statuses' numeric fields and
specifications), so :func:`formation_ctrl.evaluation.report.evaluate_run` computes every metric
and gate exactly as ``formation-eval`` does on a recorded run, without writing the bag.

:func:`run_metrics` reads them (windows and gates of the case) and adds what a benchmark row
needs; in the case window (t0, t1] (the case's ``window``, default the evaluation's ``steady``):

* ``iae`` (m s), ``rms``, ``p95``, ``max`` (m) of the worst follower's slot error |e_p|;
* ``settle_0.1`` / ``settle_0.01`` (s): the worst follower's settle time below 0.1 / 0.01 m
  over the whole run (None: one never settles);
* ``min_separation`` (m) and ``separation_violations``: the times a pair of vehicles comes
  closer than the case's ``separation`` (entries into the violation, Robotarium-style counts);
* ``effort`` (RMS of the commanded speed change per s or acceleration), ``limit_violations``:
  command samples beyond the case's ``limits`` (speed m/s, acceleration m/s², yaw rate rad/s);
* ``trips`` (health-monitor trips, every follower), ``missed`` (commands), ``cpu_us`` (CPU per
  vehicle-step, µs: the run's process time over steps x followers).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from formation_ctrl import bag as bagmod
from formation_ctrl.bag.layout import run_info_dict
from formation_ctrl.evaluation.follower import separation_series
from formation_ctrl.evaluation.gates import gate_values, worst_of
from formation_ctrl.evaluation.load import RunData, Series, StatusSeries
from formation_ctrl.evaluation.report import Evaluation, evaluate_run
from formation_ctrl.stamps import step_stamp_ns
from sim_world.bench.suite import Case
from sim_world.setup import Setup

CASE_WINDOW = "case"


def _status_series(setup: Setup, series: Mapping[str, Any], j: int, stamps: np.ndarray
                   ) -> StatusSeries:
    n = len(stamps)

    def col(key: str, default: float = 0.0) -> np.ndarray:
        arr = series.get(f"status.{key}")
        return np.asarray(arr[:, j], float) if arr is not None else np.full(n, default)

    fields: dict[str, np.ndarray] = {k: col(k) for k in bagmod.STATUS_FLOATS + bagmod.STATUS_INTS}
    fields.update({k: col(k).astype(bool) for k in bagmod.STATUS_BOOLS})
    for k in bagmod.STATUS_ARRAYS:
        arr = series.get(f"status.{k}")
        fields[k] = np.asarray(arr[:, j], float).reshape(n, -1) if arr is not None else \
            np.zeros((n, 0))
    specs = {}
    for k in bagmod.STATUS_SPECS:
        off = series.get(f"status.{k}.offset")
        off = np.asarray(off[:, j], float) if off is not None else np.zeros((n, 3))
        specs[k] = np.column_stack([col(f"{k}.kind", setup.scheme.spec_kind_index),
                                    col(f"{k}.distance"), col(f"{k}.bearing"),
                                    col(f"{k}.elevation"), off])
    return StatusSeries(stamps, stamps, fields, specs, list(setup.reference_names),
                        setup.scheme.name)


def offline_run_data(setup: Setup, series: Mapping[str, Any], preset: str | None = None
                     ) -> RunData:
    """The :class:`RunData` of an offline run's series (module docstring)."""
    poses, twists = np.asarray(series["poses"]), np.asarray(series["twists"])
    k = np.arange(poses.shape[0])
    stamps = np.array([step_stamp_ns(int(i), setup.dt) for i in k], dtype=np.int64)
    world = list(setup.world_vehicles)
    pose_s = {v: Series(stamps, stamps, poses[:, i]) for i, v in enumerate(world)}
    for j, r in enumerate(setup.reference_names):
        if r not in pose_s:
            pose_s[r] = Series(stamps, stamps, np.asarray(series["reference_poses"])[:, j])
    odom = {v: Series(stamps, stamps, np.hstack([poses[:, i], twists[:, i]]))
            for i, v in enumerate(world)}
    cmds = {f: Series(stamps, stamps, np.asarray(series["commands"])[:, j])
            for j, f in enumerate(setup.follower_names)}
    status = {f: _status_series(setup, series, j, stamps)
              for j, f in enumerate(setup.follower_names)}
    info = run_info_dict(setup, mode="offline", run_id="bench",
                         preset=preset if preset is not None else setup.preset)
    followers = list(setup.follower_names)
    return RunData(Path("<offline>"), None, info, {"mode": "offline"}, pose_s, odom, cmds,
                   status, followers, {f: list(setup.reference_names) for f in followers},
                   world, setup.scheme.name, setup.dt, setup.t_start, [],
                   {f: setup.command_kind for f in followers}, setup.scheme.spec_kind_index)


def case_window(case: Case, setup: Setup) -> tuple[float, float]:
    """The case's metrics window (t0, t1] (s): its ``window``, default the last 40 % of
    [max(t_start, 0), t_end]."""
    t_end = setup.time(setup.n_steps)
    t0 = max(setup.t_start, 0.0)
    if case.window is None:
        return t_end - 0.4 * (t_end - t0), t_end
    a, b = case.window
    return (t0 if a is None else a, t_end if b is None else min(b, t_end))


def _limit_violations(run: RunData, limits: Mapping[str, float]) -> int:
    if not limits:
        return 0
    out = 0
    for f, cmd in run.cmds.items():
        if run.command_kind.get(f) != "twist":
            continue
        t = run.time(cmd.stamp_ns)
        u, r = cmd.values[:, 0], cmd.values[:, 5]
        if "speed" in limits:
            out += int((np.abs(u) > limits["speed"] + 1e-9).sum())
        if "yaw_rate" in limits:
            out += int((np.abs(r) > limits["yaw_rate"] + 1e-9).sum())
        if "acceleration" in limits and len(t) > 1:
            out += int((np.abs(np.diff(u) / np.diff(t)) > limits["acceleration"] + 1e-9).sum())
    return out


def _effort(run: RunData) -> float | None:
    """RMS over followers of the command effort: the commanded acceleration (m/s²; the speed
    command's rate for twist commands, the acceleration input of a drive command)."""
    vals = []
    for f, cmd in run.cmds.items():
        if len(cmd.stamp_ns) < 2 or run.command_kind.get(f) == "wrench":
            continue
        u = cmd.values[:, 0]
        vals.append(u if run.command_kind.get(f) == "drive" else
                    np.diff(u) / np.diff(run.time(cmd.stamp_ns)))
    if not vals:
        return None
    a = np.concatenate(vals)
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def _finite(x: Any) -> Any:
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def run_metrics(case: Case, setup: Setup, series: Mapping[str, Any], cpu_s: float,
                preset: str | None = None) -> dict[str, Any]:
    """Every metric of one run and its gate checks (module docstring)."""
    run = offline_run_data(setup, series, preset)
    a, b = case_window(case, setup)
    ev: Evaluation = evaluate_run(run, {**case.gates, "window": CASE_WINDOW},
                                  {CASE_WINDOW: (a, b)})
    rep = ev.report
    worst = None
    for fe in ev.followers.values():
        worst = fe.geometry["e_norm"] if worst is None else np.maximum(worst, fe.geometry[
            "e_norm"])
    t = next(iter(ev.followers.values())).t
    sel = (t > a + 1e-9) & (t <= b + 1e-9)
    e = worst[sel]
    ok = e[np.isfinite(e)]
    gates = gate_values(rep, CASE_WINDOW)
    sep_t, sep = separation_series(run)
    viol = 0
    if case.separation > 0 and sep is not None:
        below = sep < case.separation
        viol = int(below[0]) + int(np.count_nonzero(below[1:] & ~below[:-1]))
    fol = rep["followers"].values()
    settle = {thr: worst_of([f["convergence"][thr]["settle"] for f in fol])
              for thr in ("0.1", "0.01")}
    n_steps = max(setup.n_steps, 1)
    return {
        "iae": float(np.trapezoid(np.nan_to_num(e, nan=0.0), t[sel])) if e.size > 1 else None,
        "rms": float(np.sqrt(np.mean(ok * ok))) if ok.size else None,
        "p95": float(np.percentile(ok, 95)) if ok.size else None,
        "max": float(ok.max()) if ok.size else None,
        "nonfinite": int(e.size - ok.size),
        "settle_0.1": settle["0.1"], "settle_0.01": settle["0.01"],
        "min_separation": _finite(gates["min_separation"]),
        "separation_violations": viol,
        "effort": _effort(run),
        "limit_violations": _limit_violations(run, case.limits),
        "trips": int(sum(int(np.max(series["status.fault_trips"][:, j], initial=0))
                         for j in range(len(setup.follower_names))))
        if "status.fault_trips" in series else 0,
        "missed": int(sum(f["commands"]["missed"] for f in fol)),
        "cpu_us": 1e6 * cpu_s / (n_steps * max(len(setup.follower_names), 1)),
        "checks": rep.get("checks", []),
        "passed": bool(rep.get("passed", True)),
        "window": [a, b],
        "series": {"t": t[::max(1, len(t) // 500)].tolist(),
                   "error": np.nan_to_num(worst[::max(1, len(t) // 500)], nan=-1.0).tolist()},
    }

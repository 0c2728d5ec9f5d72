"""Metrics of the followers of a loaded run (:class:`~formation_ctrl.evaluation.load.RunData`).

Aligns each follower's pose with its references' on common header stamps and computes the
formation errors (:func:`formation_ctrl.slots.formation_geometry`), window figures,
first/settle times, command timing, effort, saturation and the leader-term estimate.

* Times are evaluated from t0 = 0 (the pre-initialisation before t = 0 is excluded) or from the
  first sample if later.
* Windows (t0, t1] (s, scenario time): ``all`` = from t0 to the end and ``steady`` = the last
  40 % of it (t > 15 s for the 25 s V-shape run, spec §12); a scenario's ``evaluation.windows``
  mapping or ``--window NAME=T0:T1`` add more.
* Commands: each own-pose stamp of a follower expects one command with that stamp; missing
  ones are *missed*. Latency = log time of the command minus the latest log time of the poses it
  answers (own and references, same stamp); *late* = latency > min(0.2 dt, 5 ms).
* Leader term: status ``leader_term_estimate`` against ``leader_term_true`` where finite, else
  (DISTANCE_BEARING) the truth from the leader's recorded odometry, spec [5.4].
* Reference motion: status ``reference_motion_estimate`` (the follower's estimate of its first
  reference's [vx, vy, r, ax, ay, r_dot], map frame) against the truth from that reference's
  recorded odometry (velocity rotated into map, acceleration its central difference over the
  stamps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from formation_ctrl.evaluation.load import (
    STATUS_FLAGS,
    EvaluationError,
    RunData,
    StatusSeries,
    commanded_specs,
)
from formation_ctrl.evaluation.metrics import first_and_settle, in_window, max_abs, rms, window_metrics
from formation_ctrl.slots import DISTANCE_BEARING, formation_geometry, kind_name, leader_term

THRESHOLDS_M = (0.1, 0.01)


def default_windows(run: RunData, t0: float, t_end: float) -> dict[str, tuple[float, float]]:
    """``all`` and ``steady`` (last 40 %), plus the scenario's ``evaluation.windows``."""
    out = {"all": (t0, t_end), "steady": (t_end - 0.4 * (t_end - t0), t_end)}
    scen = run.info.get("scenario") or {}
    extra = (scen.get("evaluation") or {}).get("windows") if isinstance(scen, dict) else None
    if isinstance(extra, dict):
        for name, span in extra.items():
            try:
                a, b = (float(v) if v is not None else None for v in span)
                out[str(name)] = (a if a is not None else t0, b if b is not None else t_end)
            except (TypeError, ValueError):
                run.problems.append(f"scenario evaluation.windows.{name}: expected [t0, t1]")
    return out


def _latency(run: RunData, f: str, stamps: np.ndarray) -> dict[str, Any]:
    own = run.poses[f]
    expected = own.stamp_ns
    cmd = run.cmds.get(f)
    period = run.dt
    limit = min(0.2 * period, 0.005)
    out: dict[str, Any] = {"expected": int(len(expected)), "late_limit_ms": limit * 1e3}
    if cmd is None:
        out.update(received=0, missed=int(len(expected)), late=None, latency_ms=None)
        return out
    idx, found = cmd.at(expected)
    out["received"] = int(found.sum())
    out["missed"] = int((~found).sum())
    inputs = own.recv_ns[found].astype(np.int64)
    for r in run.references[f]:
        ri, rf = run.poses[r].at(expected[found])
        inputs = np.where(rf, np.maximum(inputs, run.poses[r].recv_ns[ri]), inputs)
    lat = (cmd.recv_ns[idx[found]] - inputs) * 1e-9
    out["late"] = int((lat > limit).sum())
    out["latency_ms"] = ({"median": float(np.median(lat) * 1e3),
                          "p99": float(np.percentile(lat, 99) * 1e3),
                          "max": float(lat.max() * 1e3)} if lat.size else None)
    if out["missed"]:
        t_miss = run.time(expected[~found])
        out["first_missed_t"] = float(t_miss[0])
    return out


def _effort(run: RunData, f: str, t0: float) -> dict[str, Any] | None:
    cmd = run.cmds.get(f)
    if cmd is None or len(cmd.stamp_ns) < 2:
        return None
    t = run.time(cmd.stamp_ns)
    sel = t >= t0
    u, r = cmd.values[sel, 0], cmd.values[sel, 5]
    if u.size < 2:
        return None
    tt = t[sel]
    if run.command_kind.get(f) == "drive":   # car: [a_x, delta]
        steer = cmd.values[sel, 1]
        return {"accel_min": float(u.min()), "accel_max": float(u.max()), "accel_rms": rms(u),
                "steering_max_abs": max_abs(steer), "steering_rms": rms(steer),
                "steering_rate_max_abs": max_abs(np.diff(steer) / np.diff(tt))}
    if run.command_kind.get(f) == "wrench":  # body forces [X, Y, 0, 0, 0, N]
        return {"force_x_max_abs": max_abs(u), "force_y_max_abs": max_abs(cmd.values[sel, 1]),
                "moment_max_abs": max_abs(r)}
    acc = np.diff(u) / np.diff(tt)
    return {"speed_min": float(u.min()), "speed_max": float(u.max()),
            "yaw_rate_max_abs": max_abs(r), "yaw_rate_rms": rms(r), "accel_rms": rms(acc),
            "accel_max_abs": max_abs(acc)}


def _saturation(st: StatusSeries | None, t: np.ndarray | None = None) -> dict[str, int] | None:
    if st is None:
        return None
    out = {k: int(st.fields[k].sum()) for k in STATUS_FLAGS}
    out["missed_inputs_final"] = int(st.fields["missed_inputs"][-1]) if len(st.stamp_ns) else 0
    return out


def _outage(st: StatusSeries | None, dt: float) -> dict[str, Any] | None:
    """How long (s) the follower was not in command, from its statuses: braking after a
    health-monitor trip (``fault_s``) or for a stale reference (``stale_s``; each status
    counts until the next one), its longest silence (``longest_gap_s``, between two statuses),
    and whether its last status was in command (``ended_in_command``)."""
    if st is None or not len(st.stamp_ns):
        return None
    fault = st.fields["fault"].astype(bool)
    stale = st.fields["leader_stale"].astype(bool) & ~fault
    span = np.append(np.diff(st.stamp_ns) * 1e-9, dt)
    return {"fault_s": float(span[fault].sum()), "stale_s": float(span[stale].sum()),
            "longest_gap_s": float(span[:-1].max()) if len(span) > 1 else 0.0,
            "ended_in_command": not bool(fault[-1] or stale[-1])}


def _leader_truth(run: RunData, f: str, stamps: np.ndarray, g: Mapping[str, np.ndarray]
                  ) -> np.ndarray | None:
    refs = run.references[f]
    if not refs or refs[0] not in run.odom:
        return None
    od = run.odom[refs[0]]
    idx, found = od.at(stamps)
    if not found.any():
        return None
    nu = od.values[idx][:, [7, 8, 12]]
    truth = leader_term(g["d"], g["phi"], nu)
    truth[~found] = np.nan
    return truth


def _estimate(run: RunData, f: str, stamps: np.ndarray, t: np.ndarray,
              g: Mapping[str, np.ndarray], windows: Mapping[str, tuple[float, float]],
              kind: np.ndarray) -> dict[str, Any] | None:
    st = run.status.get(f)
    if st is None or st.fields["leader_term_estimate"].shape[1] == 0:
        return None
    idx, found = st.at(stamps)
    est = st.fields["leader_term_estimate"][idx]
    est[~found] = np.nan
    truth = st.fields["leader_term_true"][idx] if st.fields["leader_term_true"].shape[1] else None
    source = "status"
    if truth is None or truth.shape != est.shape or not np.isfinite(truth).any():
        truth = _leader_truth(run, f, stamps, g) if np.all(kind == DISTANCE_BEARING) else None
        source = "odometry"
        if truth is None or truth.shape[1] != est.shape[1]:
            return {"truth": None, "estimate_final": est[-1].tolist()}
    else:
        truth = truth.copy()
        truth[~found] = np.nan
    err = est - truth
    out: dict[str, Any] = {"truth_source": source, "windows": {}}
    for name, (a, b) in windows.items():
        sel = in_window(t, a, b)
        out["windows"][name] = {"rms": [rms(err[sel, j]) for j in range(err.shape[1])],
                                "max_abs": [max_abs(err[sel, j]) for j in range(err.shape[1])]}
    out["series"] = {"estimate": est, "truth": truth}
    return out


MOTION_LABELS = ("vx (m/s)", "vy (m/s)", "r (rad/s)", "ax (m/s²)", "ay (m/s²)", "ṙ (rad/s²)")


def reference_motion_truth(run: RunData, ref: str, stamps: np.ndarray) -> np.ndarray | None:
    """``(K, 6)`` true [vx, vy, r, ax, ay, r_dot] (map) of ``ref`` at ``stamps`` from its
    odometry (NaN where it has none), or None without odometry."""
    od = run.odom.get(ref)
    if od is None or len(od.stamp_ns) < 3:
        return None
    v = od.values
    yaw = np.unwrap(2.0 * np.arctan2(v[:, 5], v[:, 6]))   # planar: yaw from qz, qw
    c, s = np.cos(yaw), np.sin(yaw)
    vel = np.stack([c * v[:, 7] - s * v[:, 8], s * v[:, 7] + c * v[:, 8], v[:, 12]], axis=1)
    tt = od.stamp_ns * 1e-9
    acc = np.gradient(vel, tt, axis=0)
    idx, found = od.at(stamps)
    out = np.concatenate([vel, acc], axis=1)[idx]
    out[~found] = np.nan
    return out


def _motion(run: RunData, f: str, stamps: np.ndarray, t: np.ndarray,
            windows: Mapping[str, tuple[float, float]]) -> dict[str, Any] | None:
    st = run.status.get(f)
    field = "reference_motion_estimate"
    if st is None or field not in st.fields or st.fields[field].shape[1] != 6:
        return None
    idx, found = st.at(stamps)
    est = st.fields[field][idx]
    est[~found] = np.nan
    refs = run.references[f]
    truth = reference_motion_truth(run, refs[0], stamps) if refs else None
    out: dict[str, Any] = {"reference": refs[0] if refs else None, "windows": {}}
    if truth is not None:
        err = est - truth
        for name, (a, b) in windows.items():
            sel = in_window(t, a, b)
            out["windows"][name] = {"rms": [rms(err[sel, j]) for j in range(6)],
                                    "max_abs": [max_abs(err[sel, j]) for j in range(6)]}
    out["series"] = {"estimate": est, "truth": truth}
    return out


def _pair_distances(run: RunData) -> tuple[np.ndarray, list[str], np.ndarray] | None:
    """Common stamps (ns), the world vehicles and their ``(T, n, 2)`` positions (m)."""
    names = [v for v in run.world_vehicles if v in run.poses]
    if len(names) < 2:
        return None
    common = run.poses[names[0]].stamp_ns
    for v in names[1:]:
        common = np.intersect1d(common, run.poses[v].stamp_ns, assume_unique=True)
    if not len(common):
        return None
    xy = np.stack([run.poses[v].values[run.poses[v].at(common)[0], :2] for v in names], axis=1)
    return common, names, xy


def separation_series(run: RunData) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Scenario times (s) and the smallest distance (m) between any two world vehicles at each
    (None, None: fewer than two vehicles or no common stamp)."""
    pd = _pair_distances(run)
    if pd is None:
        return None, None
    common, names, xy = pd
    d = np.linalg.norm(xy[:, :, None, :] - xy[:, None, :, :], axis=-1)
    d[:, np.arange(len(names)), np.arange(len(names))] = np.inf
    return run.time(common), d.min(axis=(1, 2))


def min_separation(run: RunData) -> dict[str, Any] | None:
    """Minimum distance (m) between any two world vehicles, with the pair and time."""
    pd = _pair_distances(run)
    if pd is None:
        return None
    common, names, xy = pd
    best = (math.inf, "", "", 0)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            dist = np.hypot(*(xy[:, i] - xy[:, j]).T)
            k = int(np.nanargmin(dist))
            if dist[k] < best[0]:
                best = (float(dist[k]), names[i], names[j], k)
    return {"distance": best[0], "pair": [best[1], best[2]],
            "t": float(run.time(common[best[3]]))}


@dataclass
class FollowerEval:
    """Aligned series of one follower (for figures) and its metrics."""

    name: str
    t: np.ndarray
    stamps: np.ndarray
    kind: np.ndarray
    geometry: dict[str, np.ndarray]
    own: np.ndarray
    refs: np.ndarray
    metrics: dict[str, Any]
    estimate: dict[str, np.ndarray] | None = None
    motion: dict[str, np.ndarray | None] | None = None


def evaluate_follower(run: RunData, f: str, windows: Mapping[str, tuple[float, float]] | None,
                      t0: float) -> FollowerEval:
    """Metrics of one follower (see module docstring)."""
    own = run.poses[f]
    stamps = own.stamp_ns
    for r in run.references[f]:
        stamps = np.intersect1d(stamps, run.poses[r].stamp_ns, assume_unique=True)
    if not len(stamps):
        raise EvaluationError(f"{run.path}: {f} and its references {run.references[f]} share no "
                              "stamps")
    own_p = own.values[own.at(stamps)[0]]
    refs = np.stack([run.poses[r].values[run.poses[r].at(stamps)[0]] for r in run.references[f]],
                    axis=1)
    spec = commanded_specs(run, f, stamps)
    kind = spec[:, 0].astype(int)
    g = formation_geometry(kind, spec, refs, own_p)
    t = run.time(stamps)
    windows = dict(windows or {})
    m: dict[str, Any] = {
        "kind": kind_name(int(kind[-1])),
        "references": run.references[f],
        "controller": run.status[f].controller if f in run.status else None,
        "spec_final": {"distance": float(g["d_c"][-1]), "bearing": float(g["phi_c"][-1]),
                       "offset": spec[-1, 4:7].tolist()},
        "n_samples": int(len(t)), "t_first": float(t[0]), "t_last": float(t[-1]),
        "final": {"position_error": float(g["e_norm"][-1]),
                  "longitudinal_error": float(g["e_long"][-1]),
                  "lateral_error": float(g["e_lat"][-1]),
                  "distance_error": float(g["e_d"][-1]), "bearing_error": float(g["e_phi"][-1])},
        "windows": {}, "convergence": {},
    }
    for name, (a, b) in windows.items():
        m["windows"][name] = window_metrics(g, in_window(t, a, b))
    sel = t >= t0
    for thr in THRESHOLDS_M:
        first, settle = first_and_settle(t[sel], g["e_norm"][sel], thr)
        m["convergence"][f"{thr:g}"] = {"first": first, "settle": settle}
    m["effort"] = _effort(run, f, t0)
    m["saturation"] = _saturation(run.status.get(f))
    m["faults"] = (m["saturation"] or {}).get("fault", 0)      # statuses with a health trip
    m["outage"] = _outage(run.status.get(f), run.dt)
    m["commands"] = _latency(run, f, stamps)
    est = _estimate(run, f, stamps, t, g, windows, kind)
    series = est.pop("series", None) if est else None
    m["estimate"] = est
    motion = _motion(run, f, stamps, t, windows)
    motion_series = motion.pop("series", None) if motion else None
    m["reference_motion"] = motion
    return FollowerEval(f, t, stamps, kind, g, own_p, refs, m, series, motion_series)


"""Monte-Carlo metrics: the figures of one run, the failure criteria and the distributions.

Per run (from :mod:`formation_ctrl.evaluation.metrics`): ``settle_time`` (s, worst follower error stays <
``settle_threshold`` from then on, t >= 0; NaN = never), ``steady_error`` (m, max
worst-follower error for t > ``t_steady``, default: the last 40 % of the run),
``min_pair_distance`` (m, between any two world vehicles over the whole run), ``effort_accel``
(m^2/s^3, mean over followers of the integral of du_cmd/dt squared for t >= 0; command twist
vx), ``effort_yaw`` (rad/s, mean |r_cmd| (twist wz) over followers and t >= 0), ``flip_steps``
(heading-flip alarm count), ``health_trips`` (trips of the followers' health monitor,
:mod:`formation_ctrl.runtime.health`). A run has ``failed`` on a non-finite state or command, any
heading flip, a health-monitor trip, or a steady error > ``fail_error`` (or NaN).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.evaluation import metrics as M
from sim_world.monte_carlo.config import MCConfig

METRICS = ("settle_time", "steady_error", "min_pair_distance", "effort_accel", "effort_yaw",
           "flip_steps")
# metric -> (unit, higher is worse)
METRIC_INFO = {"settle_time": ("s", True), "steady_error": ("m", True),
               "min_pair_distance": ("m", False), "effort_accel": ("m^2/s^3", True),
               "effort_yaw": ("rad/s", True), "flip_steps": ("steps", True)}


def pair_min(pos: np.ndarray) -> np.ndarray:
    """Min distance between any two of ``(..., n, k)`` positions -> ``(...)``."""
    i, j = np.triu_indices(pos.shape[-2], 1)
    if len(i) == 0:
        return np.full(pos.shape[:-2], np.inf)
    return np.linalg.norm(pos[..., i, :] - pos[..., j, :], axis=-1).min(axis=-1)


def steady_start(t: np.ndarray, cfg: MCConfig) -> float:
    """Start of the steady window (s): ``cfg.t_steady`` or, when None, 60 % of the way from
    max(t_start, 0) to t_end (the last 40 %, like ``formation-eval``; 15 s for the 25 s V)."""
    if cfg.t_steady is not None:
        return float(cfg.t_steady)
    t0 = max(float(t[0]), 0.0)
    return t0 + 0.6 * (float(t[-1]) - t0)


def finish_metrics(t: np.ndarray, worst: np.ndarray, cfg: MCConfig,
                   min_pair: np.ndarray, effort_accel: np.ndarray, effort_yaw: np.ndarray,
                   flips: np.ndarray, nonfinite: np.ndarray,
                   trips: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-run metric arrays ``(N,)`` from the worst-follower error series ``(K, N)`` and the
    accumulated quantities (see the module docstring)."""
    n = worst.shape[1]
    settle = np.array([M.settle_time_below(t, worst[:, i], cfg.settle_threshold, 0.0)
                       for i in range(n)])
    sel = t > steady_start(t, cfg)
    with np.errstate(invalid="ignore"):
        steady = worst[sel].max(axis=0) if sel.any() else np.full(n, np.nan)
    bad_err = ~(steady <= cfg.fail_error)
    trips = np.zeros(n) if trips is None else np.asarray(trips, float)
    failed = nonfinite | (flips > 0) | bad_err | (trips > 0)
    return {"settle_time": settle, "steady_error": steady, "min_pair_distance": min_pair,
            "effort_accel": effort_accel, "effort_yaw": effort_yaw,
            "flip_steps": flips.astype(float), "nonfinite": nonfinite,
            "error_above_limit": bad_err, "health_trips": trips, "failed": failed}


class BatchMetrics:
    """Accumulates the per-run metrics of a batched runner step by step (N runs).

    Args:
        n: runs; n_k: time steps; dt: step (s).
    """

    def __init__(self, n: int, n_k: int, dt: float) -> None:
        self.dt = dt
        self.worst = np.empty((n_k, n))
        self.min_pair = np.full(n, np.inf)
        self.e_accel, self.e_yaw, self.n_pos = np.zeros(n), np.zeros(n), 0
        self.flips = np.zeros(n)
        self.nonfinite = np.zeros(n, bool)
        self._u_prev: np.ndarray | None = None

    def add(self, k: int, t: float, worst: np.ndarray, states: np.ndarray,
            positions: np.ndarray, u: np.ndarray, r: np.ndarray, flips: np.ndarray) -> None:
        """Step k at scenario time t (s): worst-follower error ``(N,)`` (m), the planar states
        ``(N, n_v, 3)`` and published positions ``(N, n_v, 2)`` of every world vehicle, the
        commands u, r ``(N, n_f)`` (m/s, rad/s) and the heading-flip alarms ``(N,)``."""
        self.worst[k] = worst
        self.min_pair = np.minimum(self.min_pair, pair_min(positions))
        self.nonfinite |= ~(np.isfinite(states).all(axis=(1, 2)) & np.isfinite(u).all(1)
                            & np.isfinite(r).all(1))
        self.flips += flips
        if t >= -1e-9:
            if self._u_prev is not None:
                self.e_accel += ((u - self._u_prev) ** 2).mean(axis=1) / self.dt
            self.e_yaw += np.abs(r).mean(axis=1)
            self.n_pos += 1
            self._u_prev = u

    def finish(self, t: np.ndarray, cfg: MCConfig,
               trips: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The per-run metric arrays (:func:`finish_metrics`) over the times ``t`` ``(K,)``;
        ``trips`` ``(N,)``: health-monitor trips of each run's followers."""
        return finish_metrics(t, self.worst, cfg, self.min_pair, self.e_accel,
                              self.e_yaw / max(self.n_pos, 1), self.flips, self.nonfinite, trips)


def run_metrics(run: Mapping[str, Any], cfg: MCConfig, true_error: bool) -> dict[str, float]:
    """Metrics of one :func:`run_offline` result (the looped path).

    Args:
        true_error: use the truth position error of a distance-bearing formation (first
            reference = leader, commanded slot from ``status.commanded``, truth poses);
            otherwise the worst of ``status.position_error`` (what the controllers compute).
            Which one a scheme uses is ``MonteCarloHooks.true_error``.
    """
    t = np.asarray(run["t"])
    names = list(run["vehicle_names"])
    fi = [names.index(nm) for nm in run["follower_names"]]
    pl = np.asarray(run["planar"])
    if true_error:
        li = names.index(run["reference_names"][0])
        f_c = np.stack([np.asarray(run["status.commanded.distance"], float),
                        np.asarray(run["status.commanded.bearing"], float)], axis=-1)
        worst = M.worst_norm(M.position_error_leader_axes(pl[:, li], pl[:, fi], f_c))
    else:
        worst = np.asarray(run["status.position_error"], float).max(axis=-1)
    poses = np.asarray(run["poses"])
    cmds = np.asarray(run["commands"])
    nonfinite = not (np.isfinite(poses).all() and np.isfinite(cmds).all())
    pos3 = poses[..., 0:3]
    min_pair = float(np.min(pair_min(pos3)))
    dt = float(t[1] - t[0])
    sel = t >= -1e-9
    u, r = cmds[sel][..., 0], cmds[sel][..., 5]
    effort_accel = float(np.mean(np.sum(np.diff(u, axis=0) ** 2, axis=0) / dt))
    effort_yaw = float(np.mean(np.abs(r)))
    flips = float(np.sum(run["status.heading_flip"])) if "status.heading_flip" in run else 0.0
    trips = float(np.sum(run["status.fault_trips"][-1])) if "status.fault_trips" in run else 0.0
    out = finish_metrics(t, worst[:, None], cfg, np.array([min_pair]), np.array([effort_accel]),
                         np.array([effort_yaw]), np.array([flips]), np.array([nonfinite]),
                         np.array([trips]))
    return {k: (bool(v[0]) if v.dtype == bool else float(v[0])) for k, v in out.items()}


def distributions(per_run: Mapping[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Median, p95 and worst of every metric over the runs.

    "p95" and "worst" are on the bad side: the 95th percentile / max for metrics where higher
    is worse, the 5th percentile / min for ``min_pair_distance``. Non-finite values (e.g. a
    run that never settles: NaN) are left out and counted in ``n_nan``.
    """
    out = {}
    for name in METRICS:
        x = np.asarray(per_run[name], float)
        ok = x[np.isfinite(x)]
        higher_worse = METRIC_INFO[name][1]
        if ok.size:
            p = np.percentile(ok, [50, 95 if higher_worse else 5])
            worst = ok.max() if higher_worse else ok.min()
            stats = {"median": float(p[0]), "p95": float(p[1]), "worst": float(worst)}
        else:
            stats = {"median": math.nan, "p95": math.nan, "worst": math.nan}
        stats.update({"n": int(x.size), "n_nan": int(x.size - ok.size),
                      "unit": METRIC_INFO[name][0]})
        out[name] = stats
    return out


def failure_counts(per_run: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Counts of the failure kinds and the failed run indices."""
    failed = np.asarray(per_run["failed"], bool)
    return {"runs": int(failed.size), "failed": int(failed.sum()),
            "rate": float(failed.mean()) if failed.size else math.nan,
            "nonfinite": int(np.sum(per_run["nonfinite"])),
            "heading_flip": int(np.sum(np.asarray(per_run["flip_steps"]) > 0)),
            "error_above_limit": int(np.sum(per_run["error_above_limit"])),
            "failed_runs": np.flatnonzero(failed).tolist()}

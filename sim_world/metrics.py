"""Formation metrics of spec NN_ADAPTIVE_LEADER_FOLLOWER §12 (pure functions, ROS-free).

Arrays in, numbers out. Shapes: T samples, n followers. Times in s, distances in m, angles in
rad. ``nn_leader_follower_summary`` combines them for a :func:`sim_world.offline.run_offline`
result of the ``nn_leader_follower`` scheme.

Conventions (spec §12 and §15): the position error is relative to the *commanded* (final) slot
p_des(f_c), in leader axes [longitudinal, lateral]; "|e|" is the worst follower's norm; "first"
is the first sample time with |e| < threshold, "settle" the time of the first sample of the
final run of samples below it (so first == settle when it never goes back above); NaN means
never. Windows are open on the left: "t > 15 s".
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.geometry import desired_position, leader_term, to_leader_axes, wrap


def position_error_leader_axes(leader: np.ndarray, followers: np.ndarray,
                               f_c: np.ndarray) -> np.ndarray:
    """``e_p = R^T(psi_L) (p_des(f_c) - p_i)`` ``(T, n, 2)`` [longitudinal, lateral] (m).

    Args:
        leader: ``(T, 3)`` leader [x, y, psi]; followers: ``(T, n, >=2)`` positions;
        f_c: ``(n, 2)`` or ``(T, n, 2)`` commanded [d, phi] (m, rad).
    """
    leader = np.asarray(leader, dtype=float)[:, None, :]
    f_c = np.broadcast_to(np.asarray(f_c, dtype=float), np.shape(followers)[:2] + (2,))
    p_des = desired_position(leader, f_c[..., 0], f_c[..., 1])
    return to_leader_axes(leader, p_des - np.asarray(followers, dtype=float)[..., 0:2])


def worst_norm(e: np.ndarray) -> np.ndarray:
    """``(T,)`` max over followers of ``||e||`` for ``e`` ``(T, n, k)``."""
    return np.linalg.norm(np.asarray(e, dtype=float), axis=-1).max(axis=-1)


def first_time_below(t: np.ndarray, x: np.ndarray, threshold: float, t_min: float = 0.0) -> float:
    """First sample time >= t_min with ``x < threshold`` (s); NaN if never."""
    t, x = np.asarray(t), np.asarray(x)
    idx = np.flatnonzero((t >= t_min) & (x < threshold))
    return float(t[idx[0]]) if idx.size else math.nan


def settle_time_below(t: np.ndarray, x: np.ndarray, threshold: float, t_min: float = 0.0) -> float:
    """Time (s) from which ``x`` stays below ``threshold`` to the end (samples t >= t_min);
    NaN if the last sample is not below it."""
    t, x = np.asarray(t), np.asarray(x)
    sel = t >= t_min
    t, x = t[sel], x[sel]
    if x.size == 0 or not x[-1] < threshold:
        return math.nan
    above = np.flatnonzero(~(x < threshold))
    return float(t[above[-1] + 1]) if above.size else float(t[0])


def window_max(t: np.ndarray, x: np.ndarray, t_from: float, t_to: float = math.inf) -> float:
    """Max of ``x`` (any trailing shape) over the samples with ``t_from < t <= t_to``."""
    t = np.asarray(t)
    sel = (t > t_from) & (t <= t_to)
    return float(np.max(np.asarray(x)[sel])) if sel.any() else math.nan


def window_min(t: np.ndarray, x: np.ndarray, t_from: float, t_to: float = math.inf) -> float:
    """Min of ``x`` over the samples with ``t_from < t <= t_to``."""
    t = np.asarray(t)
    sel = (t > t_from) & (t <= t_to)
    return float(np.min(np.asarray(x)[sel])) if sel.any() else math.nan


def spec_errors(f: np.ndarray, f_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(|d_c - d|, |wrap(phi_c - phi)|)`` for ``[..., 2]`` specs f and commands f_c."""
    f, f_c = np.asarray(f, dtype=float), np.asarray(f_c, dtype=float)
    return np.abs(f_c[..., 0] - f[..., 0]), np.abs(wrap(f_c[..., 1] - f[..., 1]))


def rms_over(t: np.ndarray, err: np.ndarray, t_from: float) -> np.ndarray:
    """RMS over samples t > t_from and all followers, per last-axis component:
    ``err`` ``(T, n, k)`` -> ``(k,)``."""
    sel = np.asarray(t) > t_from
    e = np.asarray(err, dtype=float)[sel]
    return np.sqrt(np.mean(e.reshape(-1, e.shape[-1]) ** 2, axis=0))


def _stack2(run: Mapping[str, Any], a: str, b: str) -> np.ndarray:
    return np.stack([np.asarray(run[a], float), np.asarray(run[b], float)], axis=-1)


def nn_leader_follower_summary(run: Mapping[str, Any], t_ss: float = 15.0, t_post: float = 21.0,
                               thresholds: Sequence[float] = (0.1, 0.01), t_rms: float = 5.0,
                               t_speed: float = 2.0) -> dict[str, float]:
    """The spec §15 table row of an offline run of the ``nn_leader_follower`` scheme.

    Keys: ``first<thr`` / ``settle<thr`` (s, from t >= 0), ``max_ss`` and ``max_post`` (worst
    follower |e_p| for t > t_ss, t > t_post, m), ``max_ss_lon`` / ``max_ss_lat`` (m),
    ``ss_distance`` (m), ``ss_bearing`` (rad), ``speed_min`` / ``speed_max`` (commanded, t >
    t_speed, m/s), ``rms_delta1`` (m/s), ``rms_delta2`` (rad/s) over t > t_rms,
    ``max_gain`` (k_N), ``flip_steps``.
    """
    t = np.asarray(run["t"])
    names = list(run["vehicle_names"])
    li = names.index(run["reference_names"][0])
    fi = [names.index(n) for n in run["follower_names"]]
    pl = np.asarray(run["planar"])
    leader, fol = pl[:, li], pl[:, fi]
    f_c = _stack2(run, "status.commanded.distance", "status.commanded.bearing")
    f = _stack2(run, "status.measured.distance", "status.measured.bearing")
    e_p = position_error_leader_axes(leader, fol, f_c)
    worst = worst_norm(e_p)
    out: dict[str, float] = {}
    for thr in thresholds:
        out[f"first<{thr:g}"] = first_time_below(t, worst, thr)
        out[f"settle<{thr:g}"] = settle_time_below(t, worst, thr)
    out["max_ss"] = window_max(t, worst, t_ss)
    out["max_post"] = window_max(t, worst, t_post)
    out["max_ss_lon"] = window_max(t, np.abs(e_p[..., 0]), t_ss)
    out["max_ss_lat"] = window_max(t, np.abs(e_p[..., 1]), t_ss)
    ed, eb = spec_errors(f, f_c)
    out["ss_distance"] = window_max(t, ed, t_ss)
    out["ss_bearing"] = window_max(t, eb, t_ss)
    u = np.asarray(run["status.commanded_speed"], float)
    out["speed_min"] = window_min(t, u, t_speed)
    out["speed_max"] = window_max(t, u, t_speed)
    delta = leader_term(f[..., 0], f[..., 1], np.asarray(run["leader_velocity"])[:, None, :])
    dhat = np.asarray(run["status.leader_term_estimate"], float)
    rms = rms_over(t, dhat - delta, t_rms)
    out["rms_delta1"], out["rms_delta2"] = float(rms[0]), float(rms[1])
    out["max_gain"] = float(np.nanmax(run["status.adaptive_gain"]))
    out["flip_steps"] = float(np.sum(run["status.heading_flip"]))
    return out

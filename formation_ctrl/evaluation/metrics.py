"""Formation metrics: errors, window figures, first and settle times (ROS-free).

Vehicle-side, pure functions on arrays: the bag evaluation uses them and so does the simulator
(offline studies, Monte-Carlo). Shapes: T samples, n followers; times in s, distances in m,
angles in rad.

Definitions (spec NN_ADAPTIVE_LEADER_FOLLOWER §12 and §15; decisions where the issue is silent):

* Slot and position error of the *commanded* specification f_c of each kind:
  :func:`formation_ctrl.slots.formation_geometry` (the one formation geometry). "|e|" of a
  formation is the worst follower's norm.
* Times: "first" is the first sample time with x < threshold, "settle" the time of the first
  sample of the final run of samples below it (so first == settle when it never goes back
  above). The one "never" value is NaN (:func:`first_time_below`, :func:`settle_time_below`);
  a NaN sample counts as not below. The bag report has None for it (:func:`first_and_settle`;
  JSON null, "-" in the table).
* Windows (t0, t1] are open on the left: "t > 15 s".
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.geometry import to_leader_axes, wrap
from formation_ctrl.slots import distance_bearing_slot

# --------------------------------------------------------------------------------------------
# slot geometry and errors


def position_error_leader_axes(leader: np.ndarray, followers: np.ndarray,
                               f_c: np.ndarray) -> np.ndarray:
    """``e_p = R^T(psi_L) (p_des(f_c) - p_i)`` ``(T, n, 2)`` [longitudinal, lateral] (m).

    Args:
        leader: ``(T, 3)`` leader [x, y, psi]; followers: ``(T, n, >=2)`` positions;
        f_c: ``(n, 2)`` or ``(T, n, 2)`` commanded [d, phi] (m, rad).
    """
    leader = np.asarray(leader, dtype=float)[:, None, :]
    f_c = np.broadcast_to(np.asarray(f_c, dtype=float), np.shape(followers)[:2] + (2,))
    p_des = distance_bearing_slot(leader, f_c[..., 0], f_c[..., 1])
    return to_leader_axes(leader, p_des - np.asarray(followers, dtype=float)[..., 0:2])


def worst_norm(e: np.ndarray) -> np.ndarray:
    """``(T,)`` max over followers of ``||e||`` for ``e`` ``(T, n, k)``."""
    return np.linalg.norm(np.asarray(e, dtype=float), axis=-1).max(axis=-1)


def spec_errors(f: np.ndarray, f_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(|d_c - d|, |wrap(phi_c - phi)|)`` for ``[..., 2]`` specs f and commands f_c."""
    f, f_c = np.asarray(f, dtype=float), np.asarray(f_c, dtype=float)
    return np.abs(f_c[..., 0] - f[..., 0]), np.abs(wrap(f_c[..., 1] - f[..., 1]))


# --------------------------------------------------------------------------------------------
# first and settle times


def first_time_below(t: np.ndarray, x: np.ndarray, threshold: float, t_min: float = 0.0) -> float:
    """First sample time (s) >= t_min with ``x < threshold``; NaN = never."""
    t, x = np.asarray(t), np.asarray(x)
    idx = np.flatnonzero((t >= t_min) & (x < threshold))
    return float(t[idx[0]]) if idx.size else math.nan


def settle_time_below(t: np.ndarray, x: np.ndarray, threshold: float, t_min: float = 0.0) -> float:
    """Settle time (s): the first sample of the final run of samples t >= t_min with
    ``x < threshold`` (the time from which x stays below it to the end); NaN = never (the last
    sample is not below it, or no sample). The one settle-time function of the project: pass
    ``t_min=-math.inf`` to use every sample."""
    t, x = np.asarray(t), np.asarray(x)
    sel = t >= t_min
    t, x = t[sel], x[sel]
    if x.size == 0 or not x[-1] < threshold:
        return math.nan
    above = np.flatnonzero(~(x < threshold))
    return float(t[above[-1] + 1]) if above.size else float(t[0])


def first_and_settle(t: np.ndarray, e: np.ndarray, threshold: float
                     ) -> tuple[float | None, float | None]:
    """First time ``e < threshold`` and the time from which it stays below (s; None: never).

    :func:`first_time_below` / :func:`settle_time_below` from the first sample on (NaN ->
    None for the report); non-finite samples are dropped first.
    """
    ok = np.isfinite(e)
    t, e = np.asarray(t)[ok], np.asarray(e)[ok]
    if not len(t):
        return None, None
    t_min = float(t[0])
    first = first_time_below(t, e, threshold, t_min)
    settle = settle_time_below(t, e, threshold, t_min)
    return (None if math.isnan(first) else first), (None if math.isnan(settle) else settle)


# --------------------------------------------------------------------------------------------
# windows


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


def rms_over(t: np.ndarray, err: np.ndarray, t_from: float) -> np.ndarray:
    """RMS over samples t > t_from and all followers, per last-axis component:
    ``err`` ``(T, n, k)`` -> ``(k,)``."""
    sel = np.asarray(t) > t_from
    e = np.asarray(err, dtype=float)[sel]
    return np.sqrt(np.mean(e.reshape(-1, e.shape[-1]) ** 2, axis=0))


def max_abs(a: np.ndarray) -> float | None:
    """Max of ``|a|`` over the finite samples; None if there is none."""
    a = np.abs(a[np.isfinite(a)])
    return float(a.max()) if a.size else None


def rms(a: np.ndarray) -> float | None:
    """RMS of the finite samples of ``a``; None if there is none."""
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def in_window(t: np.ndarray, a: float, b: float) -> np.ndarray:
    """Samples of window (a, b] (open on the left, like :func:`window_max`); a window
    starting at the first sample includes it. Bounds carry 1 ns of slack for float round-off."""
    eps = 1e-9
    return ((t > a + eps) | (t == t[0]) & (a <= t[0] + eps)) & (t <= b + eps)


def window_metrics(g: Mapping[str, np.ndarray], sel: np.ndarray) -> dict[str, Any]:
    """Max and RMS of the formation errors over the samples ``sel`` (bool mask)."""
    return {"n_samples": int(sel.sum()),
            "max_position_error": max_abs(g["e_norm"][sel]),
            "rms_position_error": rms(g["e_norm"][sel]),
            "max_longitudinal_error": max_abs(g["e_long"][sel]),
            "max_lateral_error": max_abs(g["e_lat"][sel]),
            "max_distance_error": max_abs(g["e_d"][sel]),
            "rms_distance_error": rms(g["e_d"][sel]),
            "max_bearing_error": max_abs(g["e_phi"][sel]),
            "rms_bearing_error": rms(g["e_phi"][sel])}

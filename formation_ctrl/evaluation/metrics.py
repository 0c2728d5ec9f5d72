"""Formation metrics: geometry, errors, window figures, first and settle times (ROS-free).

Vehicle-side, pure functions on arrays: the bag evaluation uses them and so does the simulator
(offline summaries, Monte-Carlo). Shapes: T samples, n followers; times in s, distances in m,
angles in rad.

Definitions (spec NN_ADAPTIVE_LEADER_FOLLOWER §12 and §15; decisions where the issue is silent):

* Desired slot of the *commanded* specification f_c. Kinds (``FormationSpec.kind``):
  DISTANCE_BEARING ``p_des = p_L - d [cos(psi_L + phi), sin(psi_L + phi)]`` (seed 000 §5.2);
  VIRTUAL_LEADER ``p_des = r_1v + d R(theta) q`` with q the VL1->VL2 unit vector (seed 001);
  BODY_OFFSET ``p_des = p_L + R(psi_L) l`` (its d, phi are those of the offset).
* Position error ``e_p = R^T(psi_ref) (p_des - p)`` (m), reference axes: the leader's heading,
  or the VL1->VL2 direction; components longitudinal (x) and lateral (y). Planar for
  DISTANCE_BEARING/BODY_OFFSET (z ignored); 3-D for VIRTUAL_LEADER (level frame of the VL
  baseline, spec A §4.2, with the elevation of the spec; ``e_vert`` its z component).
  "|e|" of a formation is the worst follower's norm.
* Distance/bearing errors ``d_c - d`` (m) and ``wrap(phi_c - phi)`` (rad), phi the seed's
  bearing (DISTANCE_BEARING/BODY_OFFSET) or theta from the VL1->VL2 line (VIRTUAL_LEADER).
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

from formation_ctrl.geometry import (DegenerateBaselineError, desired_position, formation_spec,
                                     level_frame, to_leader_axes, wrap)
from formation_ctrl.pose import planar

# FormationSpec.kind values (msg_defs/msg/FormationSpec.msg)
DISTANCE_BEARING, VIRTUAL_LEADER, BODY_OFFSET = 0, 1, 2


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
    p_des = desired_position(leader, f_c[..., 0], f_c[..., 1])
    return to_leader_axes(leader, p_des - np.asarray(followers, dtype=float)[..., 0:2])


def worst_norm(e: np.ndarray) -> np.ndarray:
    """``(T,)`` max over followers of ``||e||`` for ``e`` ``(T, n, k)``."""
    return np.linalg.norm(np.asarray(e, dtype=float), axis=-1).max(axis=-1)


def spec_errors(f: np.ndarray, f_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(|d_c - d|, |wrap(phi_c - phi)|)`` for ``[..., 2]`` specs f and commands f_c."""
    f, f_c = np.asarray(f, dtype=float), np.asarray(f_c, dtype=float)
    return np.abs(f_c[..., 0] - f[..., 0]), np.abs(wrap(f_c[..., 1] - f[..., 1]))


def formation_geometry(kind: np.ndarray, spec: np.ndarray, refs: np.ndarray, own: np.ndarray
                       ) -> dict[str, np.ndarray]:
    """Desired slot, measured spec and errors of one follower over time.

    Args:
        kind: ``(n,)`` FormationSpec kind per step.
        spec: ``(n, 7)`` commanded spec [kind, d, phi, elevation, ox, oy, oz].
        refs: ``(n, n_ref, 7)`` reference poses (leader, or vl1 and vl2), map.
        own: ``(n, 7)`` follower poses, map.

    Returns:
        dict of ``(n,)`` arrays: ``d``, ``phi`` (measured), ``d_c``, ``phi_c``, ``e_d`` (m),
        ``e_phi`` (rad), ``e_long``, ``e_lat``, ``e_norm`` (m) and ``(n, 2)`` ``p_des``.
    """
    n = len(own)
    p = planar(own)
    lead = planar(refs[:, 0])
    d_c, phi_c = spec[:, 1].copy(), spec[:, 2].copy()
    d, phi, _, _ = formation_spec(lead, p)
    frame = lead[:, 2].copy()
    p_des = np.empty((n, 2))
    e_vert = np.zeros(n)
    vl = kind == VIRTUAL_LEADER
    if np.any(vl) and refs.shape[1] >= 2:
        x_b, y_b, z_b = _level_frame(refs[vl, 1, :3] - refs[vl, 0, :3])
        el = spec[vl, 3]
        b = d_c[vl, None] * np.stack([np.cos(el) * np.cos(phi_c[vl]),
                                      np.cos(el) * np.sin(phi_c[vl]), np.sin(el)], axis=-1)
        r_des = refs[vl, 0, :3] + b[:, :1] * x_b + b[:, 1:2] * y_b + b[:, 2:3] * z_b
        p_des[vl] = r_des[:, :2]
        rel = own[vl, :3] - refs[vl, 0, :3]
        d[vl] = np.linalg.norm(rel, axis=-1)
        phi[vl] = np.arctan2(np.sum(rel * y_b, -1), np.sum(rel * x_b, -1))
        frame[vl] = np.arctan2(x_b[:, 1], x_b[:, 0])
        e_vert[vl] = r_des[:, 2] - own[vl, 2]
    off = kind == BODY_OFFSET
    if np.any(off):
        o = spec[off, 4:6]
        c, s = np.cos(lead[off, 2]), np.sin(lead[off, 2])
        p_des[off] = lead[off, :2] + np.stack([c * o[:, 0] - s * o[:, 1],
                                               s * o[:, 0] + c * o[:, 1]], axis=-1)
        d_c[off] = np.hypot(o[:, 0], o[:, 1])
        phi_c[off] = np.arctan2(-o[:, 1], -o[:, 0])
    db = ~(vl | off)
    if np.any(db):
        ang = lead[db, 2] + phi_c[db]
        p_des[db] = lead[db, :2] - d_c[db, None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    err = p_des - p[:, :2]
    c, s = np.cos(frame), np.sin(frame)
    e_long = c * err[:, 0] + s * err[:, 1]
    e_lat = -s * err[:, 0] + c * err[:, 1]
    if np.any(vl) and refs.shape[1] >= 2:
        # 3-D virtual-leader slots: along/across the (level) VL baseline, exact 3-D norm
        err3 = np.zeros((n, 3))
        err3[:, 0], err3[:, 1] = err[:, 0], err[:, 1]
        err3[:, 2] = e_vert
        e_long[vl] = np.sum(err3[vl] * x_b, -1)
        e_lat[vl] = np.sum(err3[vl] * y_b, -1)
        e_vert[vl] = np.sum(err3[vl] * z_b, -1)
    return {"d": d, "phi": phi, "d_c": d_c, "phi_c": phi_c, "e_d": d_c - d,
            "e_phi": wrap(phi_c - phi), "e_long": e_long, "e_lat": e_lat, "e_vert": e_vert,
            "e_norm": np.sqrt(e_long ** 2 + e_lat ** 2 + e_vert ** 2), "p_des": p_des}


def _level_frame(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axes x_B, y_B, z_B ``(n, 3)`` of the level frame of VL baselines ``p`` ``(n, 3)``
    (:func:`formation_ctrl.geometry.level_frame`, the controller's); NaN where a recorded
    baseline is degenerate (the evaluation reports what it cannot place, it does not stop)."""
    rot = np.full((len(p), 3, 3), np.nan)
    for i, q in enumerate(np.asarray(p, float)):
        try:
            rot[i] = level_frame(q)
        except DegenerateBaselineError:
            pass
    return rot[:, :, 0], rot[:, :, 1], rot[:, :, 2]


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

"""Planar and spatial geometry shared by the controllers, the world and the evaluation: the one
angle wrap (:func:`wrap`), planar vector helpers, the leader's body axes, the level frame of a 3-D
baseline (:func:`level_frame`, spec VIRTUAL_LEADER_FORMATION §4.2) and the exact unicycle arc.

Conventions: inertial x–y plane (z up), yaw psi counter-clockwise from +x (rad); body axes x
forward, y left. Planar states are ``(..., 3)`` arrays [x, y, psi] (m, m, rad); every function
broadcasts over leading batch axes. The slot of each kind of formation specification is in
:mod:`formation_ctrl.slots`.
"""

from __future__ import annotations

import math

import numpy as np


def wrap(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) mapped to (-pi, pi] as ``atan2(sin a, cos a)`` (rad)."""
    if isinstance(a, float):
        return math.atan2(math.sin(a), math.cos(a))
    return np.arctan2(np.sin(a), np.cos(a))


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar cross product ``a_x b_y - a_y b_x`` over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def rot90(a: np.ndarray) -> np.ndarray:
    """``S a``: planar vectors ``(..., 2)`` turned CCW by 90 deg."""
    return np.stack([-a[..., 1], a[..., 0]], axis=-1)


MIN_BASELINE = 1e-6  # m: a baseline shorter than this (horizontally) has no level frame


class DegenerateBaselineError(ValueError):
    """The two ends of a baseline coincide (or it is vertical): its frame is undefined."""


def level_frame(p: np.ndarray) -> np.ndarray:
    """Rotation ``R_IB`` of the level frame of the baseline(s) p (spec VIRTUAL_LEADER §4.2).

    Columns: x_B = p/|p|, y_B horizontal to the left, z_B in the vertical plane of p, up
    (inertial frame, z up). ``R_IB = Rz(phi) Ry'(gamma)`` with phi the azimuth and gamma the
    elevation of p.

    Args:
        p: ``(3,)`` baseline (m), or ``(..., 3)``; a batch is evaluated row by row with the same
            scalar formula, so every caller gets bit-identical frames.

    Returns:
        ``(3, 3)`` (or ``(..., 3, 3)``) rotation matrix.

    Raises:
        DegenerateBaselineError: |p| < 1e-6 m or the baseline is vertical (any row).
    """
    p = np.asarray(p, float)
    if p.ndim > 1:
        rows = p.reshape(-1, 3)
        return np.array([level_frame(q) for q in rows]).reshape(p.shape[:-1] + (3, 3))
    h = math.hypot(p[0], p[1])
    if h < MIN_BASELINE:
        raise DegenerateBaselineError("VL1 and VL2 coincide or the baseline is vertical: "
                                      "the level frame B is undefined")
    phi, gam = math.atan2(p[1], p[0]), math.atan2(p[2], h)
    cf, sf, cg, sg = math.cos(phi), math.sin(phi), math.cos(gam), math.sin(gam)
    return np.array([[cg * cf, -sf, -sg * cf], [cg * sf, cf, -sg * sf], [sg, 0.0, cg]])


def to_leader_axes(leader: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Inertial vectors ``(..., 2)`` expressed in the leader's body axes: ``R^T(psi_L) vec``."""
    leader = np.asarray(leader, dtype=float)
    vec = np.asarray(vec, dtype=float)
    c, s = np.cos(leader[..., 2]), np.sin(leader[..., 2])
    return np.stack([c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]],
                    axis=-1)


def unicycle_arc(state: np.ndarray, u: np.ndarray | float, r: np.ndarray | float, dt: float,
                 v: np.ndarray | float = 0.0) -> np.ndarray:
    """Exact planar kinematics [5.1] for body velocity [u, v, r] held over dt.

    The body velocity rotates at rate r, so the displacement is
    ``dt * sinc(r dt / 2) * R(psi + r dt / 2) [u, v]`` (exact; ``np.sinc`` gives the r -> 0
    limit without a special case).

    Args:
        state: ``(..., 3)`` [x, y, psi] (m, m, rad), inertial.
        u, v: surge and sway (m/s), body; r: yaw rate (rad/s); broadcast against ``state[..., 0]``.
        dt: hold time (s).

    Returns:
        ``(..., 3)`` state after dt; psi is not wrapped.
    """
    state = np.asarray(state, dtype=float)
    if state.ndim == 1 and np.ndim(u) == 0 and np.ndim(r) == 0 and np.ndim(v) == 0:
        return _unicycle_arc_one(state, float(u), float(r), dt, float(v))
    th = np.asarray(r, dtype=float) * dt
    k = dt * np.sinc(th / (2.0 * np.pi))
    mid = state[..., 2] + 0.5 * th
    c, s = np.cos(mid), np.sin(mid)
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    out = np.empty(np.broadcast_shapes(state.shape, np.shape(th) + (3,), np.shape(u) + (3,)))
    out[..., 0] = state[..., 0] + k * (c * u - s * v)
    out[..., 1] = state[..., 1] + k * (s * u + c * v)
    out[..., 2] = state[..., 2] + th
    return out


def _unicycle_arc_one(state: np.ndarray, u: float, r: float, dt: float, v: float) -> np.ndarray:
    """:func:`unicycle_arc` of one state ``(3,)`` with scalar velocities (the same formula in
    ``math``: a follower's per-step predictions, where numpy's per-call cost dominates)."""
    return np.array(unicycle_arc_floats(state[0], state[1], state[2], u, r, dt, v))


def unicycle_arc_floats(x: float, y: float, psi: float, u: float, r: float, dt: float,
                        v: float = 0.0) -> tuple[float, float, float]:
    """:func:`unicycle_arc` of one state [x, y, psi] (m, m, rad) as floats, for loops that
    chain many steps (no array per step); the same operations as the array form of one state."""
    th = r * dt
    half = 0.5 * th
    k = dt * (math.sin(half) / half if half != 0.0 else 1.0)
    mid = psi + half
    c, s = math.cos(mid), math.sin(mid)
    return x + k * (c * u - s * v), y + k * (s * u + c * v), psi + th



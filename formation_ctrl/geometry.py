"""Planar leader–follower geometry of seed 000 §5.2 (spec NN_ADAPTIVE_LEADER_FOLLOWER §2–§5, §10).

Conventions: inertial x–y plane, yaw psi counter-clockwise from +x (rad); body axes x forward,
y left. Planar states are ``(..., 3)`` arrays [x, y, psi] (m, m, rad); every function broadcasts
over leading batch axes.

Formation specification of a follower relative to the leader: ``f = [d, phi_L]`` with
d the follower→leader distance (m) and phi_L the bearing of that line of sight from the
leader's heading (rad): phi_L = 0 straight behind, > 0 behind-right, < 0 behind-left.

Also the one angle wrap of the package (:func:`wrap`) and the level frame of a 3-D baseline
(:func:`level_frame`, spec VIRTUAL_LEADER_FORMATION §4.2), shared by the controllers, the world
and the evaluation.
"""

from __future__ import annotations

import math

import numpy as np


def wrap(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) mapped to (-pi, pi] as ``atan2(sin a, cos a)`` (rad)."""
    if isinstance(a, float):
        return math.atan2(math.sin(a), math.cos(a))
    return np.arctan2(np.sin(a), np.cos(a))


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


def formation_spec(leader: np.ndarray, follower: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Formation geometry [5.2]–[5.3] of followers relative to a leader.

    Args:
        leader: ``(..., 3)`` leader planar state [x_L, y_L, psi_L] (m, m, rad), inertial.
        follower: ``(..., 3)`` follower planar state [x_i, y_i, psi_i] (only x, y are needed
            for d, phi_L, gamma; psi_i for phi_i), inertial.

    Returns:
        ``(d, phi_L, gamma, phi_i)``, each ``(...)``: distance d_iL (m), bearing
        phi_iL = wrap(gamma - psi_L), line-of-sight angle gamma = atan2(dy, dx) from follower
        to leader (inertial), and phi_i = wrap(gamma - psi_i) (rad).
    """
    leader = np.asarray(leader, dtype=float)
    follower = np.asarray(follower, dtype=float)
    dx = leader[..., 0] - follower[..., 0]
    dy = leader[..., 1] - follower[..., 1]
    d = np.hypot(dx, dy)
    gamma = np.arctan2(dy, dx)
    phi_l = wrap(gamma - leader[..., 2])
    phi_i = wrap(gamma - follower[..., 2])
    return d, phi_l, gamma, phi_i


def desired_position(leader: np.ndarray, distance: np.ndarray | float,
                     bearing: np.ndarray | float) -> np.ndarray:
    """Inverse map of §3: position ``(..., 2)`` (m, inertial) realising f = [d, phi].

    ``p_des = p_L - d [cos(psi_L + phi), sin(psi_L + phi)]``.
    """
    leader = np.asarray(leader, dtype=float)
    ang = leader[..., 2] + np.asarray(bearing, dtype=float)
    d = np.asarray(distance, dtype=float)
    return np.stack([leader[..., 0] - d * np.cos(ang), leader[..., 1] - d * np.sin(ang)], axis=-1)


def to_leader_axes(leader: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Inertial vectors ``(..., 2)`` expressed in the leader's body axes: ``R^T(psi_L) vec``."""
    leader = np.asarray(leader, dtype=float)
    vec = np.asarray(vec, dtype=float)
    c, s = np.cos(leader[..., 2]), np.sin(leader[..., 2])
    return np.stack([c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]],
                    axis=-1)


def v_shape_constants(d1: float, d2: float) -> tuple[float, float]:
    """Distance L (m) and bearing magnitude phi (rad) of the rear V followers (spec §10).

    Follower 1 is d1 straight behind the leader, followers 2 and 3 are d2 from follower 1 on the
    two 45 deg rear diagonals: ``L = sqrt(d1^2 + d2^2 + sqrt(2) d1 d2)``,
    ``phi = arcsin(d2 / (sqrt(2) L))``. (10, 7) gives (15.7479 m, 0.3197 rad).
    """
    big_l = math.sqrt(d1 * d1 + d2 * d2 + math.sqrt(2.0) * d1 * d2)
    return big_l, math.asin(d2 / (math.sqrt(2.0) * big_l))


def v_shape_specs(d1: float, d2: float) -> np.ndarray:
    """``(3, 2)`` commands f_c = [d, phi] of followers 1 (behind), 2 (left, phi<0), 3 (right)."""
    big_l, phi = v_shape_constants(d1, d2)
    return np.array([[d1, 0.0], [big_l, -phi], [big_l, phi]])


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


def los_velocity(u: np.ndarray, v: np.ndarray, phi_i: np.ndarray) -> np.ndarray:
    """``c = R^T(phi_i) [u, v]`` ``(..., 2)``: follower velocity in line-of-sight axes (m/s)."""
    return np.stack([u * np.cos(phi_i) + v * np.sin(phi_i),
                     -u * np.sin(phi_i) + v * np.cos(phi_i)], axis=-1)


def leader_term(d: np.ndarray, phi_l: np.ndarray, nu_l: np.ndarray) -> np.ndarray:
    """True unknown term Delta ``(..., 2)`` of [5.4] (m/s, rad/s).

    ``Delta = [u_L cos phi_L + v_L sin phi_L, (-u_L sin phi_L + v_L cos phi_L)/d - r_L]``.

    Args:
        d, phi_l: distance (m) and bearing (rad), ``(...)``.
        nu_l: ``(..., 3)`` leader body velocity [u_L, v_L, r_L] (m/s, m/s, rad/s).
    """
    nu_l = np.asarray(nu_l, dtype=float)
    ul, vl, rl = nu_l[..., 0], nu_l[..., 1], nu_l[..., 2]
    c, s = np.cos(phi_l), np.sin(phi_l)
    return np.stack([ul * c + vl * s, (-ul * s + vl * c) / d - rl], axis=-1)


def formation_rate(d: np.ndarray, phi_l: np.ndarray, phi_i: np.ndarray, nu_i: np.ndarray,
                   nu_l: np.ndarray) -> np.ndarray:
    """``f_dot = B c + Delta`` ``(..., 2)`` of [5.4], B = -diag(1, 1/d) (m/s, rad/s).

    Args:
        nu_i, nu_l: ``(..., 3)`` follower / leader body velocities [u, v, r].
    """
    nu_i = np.asarray(nu_i, dtype=float)
    c = los_velocity(nu_i[..., 0], nu_i[..., 1], phi_i)
    bc = np.stack([-c[..., 0], -c[..., 1] / d], axis=-1)
    return bc + leader_term(d, phi_l, nu_l)


def invert_los_velocity(cbar: np.ndarray, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Underactuated inversion [5.6]: surge ``|cbar|`` (m/s) and heading (rad, inertial).

    ``u = sqrt(c1^2 + c2^2)``, ``psi = wrap(atan2(c2, c1) + gamma)``; with v = 0 the follower
    then has LOS velocity ``c = cbar`` exactly.
    """
    cbar = np.asarray(cbar, dtype=float)
    heading = wrap(np.arctan2(cbar[..., 1], cbar[..., 0]) + gamma)
    return np.hypot(cbar[..., 0], cbar[..., 1]), heading

"""Feedback-linearising formation laws of the virtual-leader scheme (spec VIRTUAL_LEADER §5).

Law C (Cartesian slot tracking, 2-D), Law P (distance/bearing about VL1, 2-D), the 3-D kinematic
UUV law, the clamped inverse speed and the Lyapunov certificate of the closed-loop error
dynamics. Pure functions of the own state and the desired slot motion (inertial frame, z up).
"""

from __future__ import annotations

import math

import numpy as np

from formation_ctrl.geometry import cross2, rot90, wrap
from formation_ctrl.slots import virtual_leader_slot_rates_planar


def inv_speed(u: np.ndarray, eps: float) -> np.ndarray:
    """Clamped inverse ``sign+(u)/max(|u|, eps)`` (spec §5.5); eps = 0: exact 1/u (inf at 0)."""
    u = np.asarray(u, float)
    sgn = np.where(u < 0.0, -1.0, 1.0)
    with np.errstate(divide="ignore"):
        return sgn / np.maximum(np.abs(u), eps)


def law_cartesian_2d(pos: np.ndarray, psi: np.ndarray, u: np.ndarray, rd: np.ndarray,
                     vd: np.ndarray, ad: np.ndarray, k0: np.ndarray, k1: np.ndarray,
                     eps: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Law C (spec §5.2): forward acceleration a (m/s^2) and yaw rate r (rad/s), each ``(N,)``.

    ``w = r^d'' - K1 e' - K0 e``; ``a = t.w``, ``r = n.w inv_u(u)`` with t, n the body x, y axes.

    Args:
        pos: ``(N, 2)`` positions (m); psi, u: ``(N,)`` heading (rad) and forward speed (m/s).
        rd, vd, ad: ``(N, 2)`` desired position, velocity, acceleration.
        k0, k1: ``(2,)`` or ``(N, 2)`` positive gains (1/s^2, 1/s) per inertial axis.
        eps: clamp of the inverse speed (m/s), 0 = exact law.
    """
    t = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    e = pos - rd
    ed = u[..., None] * t - vd
    w = ad - k1 * ed - k0 * e
    return np.sum(t * w, axis=-1), cross2(t, w) * inv_speed(u, eps)


def law_polar_2d(pos: np.ndarray, psi: np.ndarray, u: np.ndarray, r1: np.ndarray,
                 v1: np.ndarray, a1: np.ndarray, phi_b: float, omega: float, omega_dot: float,
                 distance: np.ndarray, bearing: np.ndarray, k0: np.ndarray, k1: np.ndarray,
                 eps: float = 0.0, rho_min: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Law P (spec §5.3, distance/bearing about VL1) in the closed form with beta1, beta2.

    Args:
        pos, psi, u: as :func:`law_cartesian_2d`.
        r1, v1, a1: ``(2,)`` VL1 position, velocity, acceleration.
        phi_b, omega, omega_dot: heading of frame B (rad) and its rates.
        distance, bearing: ``(N,)`` d_i (m), theta_i (rad).
        k0, k1: ``(2,)`` or ``(N, 2)`` gains [k_rho, k_phi] (1/s^2, 1/s).
        rho_min: where ``rho < rho_min`` (m) the law is singular; those vehicles get Law C
            instead (regular at VL1) and are flagged. rho_min = 0: no fallback (exact law).

    Returns:
        ``(a, r, degraded)``: ``(N,)`` acceleration, yaw rate and the bool fallback mask.
    """
    tv = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    vel = u[..., None] * tv
    s, sd = pos - r1, vel - v1
    rho = np.linalg.norm(s, axis=-1)
    degraded = rho < max(rho_min, 1e-12)
    rho_s = np.where(degraded, 1.0, rho)
    rho_d = np.sum(s * sd, axis=-1) / rho_s
    phi_d = cross2(s, sd) / rho_s ** 2
    e_rho = rho - distance
    e_phi = wrap(np.arctan2(s[..., 1], s[..., 0]) - phi_b - bearing)
    k0, k1 = np.broadcast_to(k0, pos.shape), np.broadcast_to(k1, pos.shape)
    rho_dd = -k0[..., 0] * e_rho - k1[..., 0] * rho_d
    phi_dd = omega_dot - k0[..., 1] * e_phi - k1[..., 1] * (phi_d - omega)
    beta1 = rho_s * rho_dd - (np.sum(sd * sd, axis=-1) - rho_d ** 2) + s @ a1
    beta2 = rho_s ** 2 * (phi_dd + 2.0 * rho_d * phi_d / rho_s) + cross2(s, a1)
    x = (beta1[..., None] * s + beta2[..., None] * rot90(s)) / rho_s[..., None] ** 2
    a = np.sum(tv * x, axis=-1)
    r = cross2(tv, x) * inv_speed(u, eps)
    if np.any(degraded):
        rd, vd, ad = virtual_leader_slot_rates_planar(
            r1, v1, a1, np.array([math.cos(phi_b), math.sin(phi_b)]),
            np.array([-math.sin(phi_b), math.cos(phi_b)]) * omega,
            np.array([-math.sin(phi_b), math.cos(phi_b)]) * omega_dot
            - np.array([math.cos(phi_b), math.sin(phi_b)]) * omega ** 2,
            distance, bearing)
        ac, rc = law_cartesian_2d(pos, psi, u, rd, vd, ad, k0, k1, eps)
        a, r = np.where(degraded, ac, a), np.where(degraded, rc, r)
    return a, r, degraded


def uuv_axes(theta: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal ``(N, 3)`` columns of the UUV input matrix: c_hat, e_theta, e_psi (spec §5.4).

    ``A = [c_hat | u e_theta | u cos(theta) e_psi]``, so ``A^-1 w = [c.w, e_t.w/u, e_p.w/(u c_t)]``.
    """
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    c = np.stack([ct * cp, ct * sp, st], axis=-1)
    et = np.stack([-st * cp, -st * sp, ct], axis=-1)
    ep = np.stack([-sp, cp, np.zeros_like(sp)], axis=-1)
    return c, et, ep


def law_uuv_3d(pos: np.ndarray, theta: np.ndarray, psi: np.ndarray, u: np.ndarray,
               rd: np.ndarray, vd: np.ndarray, ad: np.ndarray, k0: np.ndarray, k1: np.ndarray,
               eps: float = 0.0, cos_min: float = 0.05, pitch_limit: float = 1.3
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Feedback linearisation of the 3-D kinematic UUV (spec §5.4): ``E'' = -K E' - J E``.

    Args:
        pos: ``(N, 3)`` (m, z up); theta, psi, u: ``(N,)`` pitch (nose-up), yaw (rad), speed (m/s).
        rd, vd, ad: ``(N, 3)`` desired position, velocity, acceleration.
        k0, k1: J and K diagonals ``(3,)`` or ``(N, 3)``.
        eps: clamp of 1/u (m/s); cos_min: clamp of 1/cos(theta); pitch_limit: |theta| (rad)
            beyond which an outward pitch rate is cut to 0 (guards the theta = +-pi/2 singularity).

    Returns:
        ``(a, q, r, pitch_guard)``: ``(N,)`` u', theta', psi' and the bool mask of cut pitch rates.
    """
    c, et, ep = uuv_axes(theta, psi)
    e = pos - rd
    ed = u[..., None] * c - vd
    w = ad - k1 * ed - k0 * e
    iu = inv_speed(u, eps)
    a = np.sum(c * w, axis=-1)
    q = np.sum(et * w, axis=-1) * iu
    r = np.sum(ep * w, axis=-1) * iu / np.maximum(np.cos(theta), cos_min)
    guard = (np.abs(theta) >= pitch_limit) & (q * theta > 0.0)
    return a, np.where(guard, 0.0, q), r, guard

"""Analytic results of the schemes' papers that the tests check the controllers against (the
controllers compute them inline or in closed form): the NN scheme's formation rate [5.4] and
underactuated inversion [5.6] (seed 000 §5.2), the Lyapunov certificate of the virtual-leader
error dynamics (spec VIRTUAL_LEADER_FORMATION §5.2, §5.4), the multibody scheme's generic
actuated solve (spec MULTIBODY_CONSTRAINT_FORMATION §6.1). Tests import them as
``from support.analysis import ...``.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from formation_ctrl.geometry import wrap
from formation_ctrl.slots import leader_term


def los_velocity(u: np.ndarray, v: np.ndarray, phi_i: np.ndarray) -> np.ndarray:
    """``c = R^T(phi_i) [u, v]`` ``(..., 2)``: follower velocity in line-of-sight axes (m/s)."""
    return np.stack([u * np.cos(phi_i) + v * np.sin(phi_i),
                     -u * np.sin(phi_i) + v * np.cos(phi_i)], axis=-1)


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


def lyapunov_certificate(k0: Sequence[float], k1: Sequence[float]) -> dict[str, Any]:
    """Lyapunov certificate of ``e'' + K1 e' + K0 e = 0`` (spec §5.2, §5.4).

    Solves ``H^T P + P H = -I`` for ``H = [[0, I], [-K0, -K1]]`` (Kronecker form, exact) and
    returns ``{"P", "lambda_min", "lambda_max", "rate" = 1/(2 lambda_max) (1/s),
    "overshoot" = sqrt(lambda_max/lambda_min)}``: ``|X(t)| <= overshoot |X(0)| exp(-rate t)``.

    Raises:
        ValueError: a gain is not positive.
    """
    k0, k1 = np.asarray(k0, float), np.asarray(k1, float)
    if np.any(k0 <= 0) or np.any(k1 <= 0) or k0.shape != k1.shape:
        raise ValueError("Lyapunov certificate needs positive K0, K1 of equal size")
    n = k0.size
    eye = np.eye(n)
    h = np.block([[np.zeros((n, n)), eye], [-np.diag(k0), -np.diag(k1)]])
    m = 2 * n
    lhs = np.kron(np.eye(m), h.T) + np.kron(h.T, np.eye(m))
    p = np.linalg.solve(lhs, -np.eye(m).reshape(-1)).reshape(m, m)
    p = 0.5 * (p + p.T)
    lam = np.linalg.eigvalsh(p)
    return {"P": p, "lambda_min": float(lam[0]), "lambda_max": float(lam[-1]),
            "rate": 1.0 / (2.0 * float(lam[-1])), "overshoot": math.sqrt(lam[-1] / lam[0])}


def actuated_solve(w: np.ndarray, m_eta: np.ndarray, rb: np.ndarray, n_eta: np.ndarray,
                   wdot_etadot: np.ndarray, h_ddot: np.ndarray, c: np.ndarray, c_dot: np.ndarray,
                   kp: float, kd: float) -> np.ndarray:
    """Actuator values mu ``(k,)`` with the constraint force in range(R B) (§6.1).

    ``(W M^-1 R B) mu = W M^-1 n_eta - W' eta' + h'' - K_d C' - K_p C`` (square: k = p).
    """
    lhs = w @ np.linalg.solve(m_eta, rb)
    rhs = w @ np.linalg.solve(m_eta, n_eta) - wdot_etadot + h_ddot - kd * c_dot - kp * c
    return np.linalg.solve(lhs, rhs)

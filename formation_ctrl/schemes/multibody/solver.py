"""The constraint of a multibody follower and its Lagrange multipliers (spec
MULTIBODY_CONSTRAINT_FORMATION §5.3): the constraint C, its Jacobian W, W' eta', and the
Baumgarte-stabilised multiplier solve of the fully actuated body (the underactuated car's closed
form is :func:`formation_ctrl.schemes.multibody.car.car_command`). The slot h and its
derivatives are the BODY_OFFSET kind of :mod:`formation_ctrl.slots`. ROS-free; planar, inertial
frame (m, rad).
"""

from __future__ import annotations

import math

import numpy as np

from formation_ctrl.geometry import wrap


def constraint(eta: np.ndarray, h: np.ndarray, ell: float, psi_leader: float | None = None
               ) -> np.ndarray:
    """C ``(2,)`` or ``(3,)`` (with the heading row when ``psi_leader`` is given), m and rad."""
    c, s = math.cos(eta[2]), math.sin(eta[2])
    pos = np.array([eta[0] + ell * c - h[0], eta[1] + ell * s - h[1]])
    if psi_leader is None:
        return pos
    return np.append(pos, wrap(eta[2] - psi_leader))


def jacobian(eta: np.ndarray, ell: float, heading: bool) -> np.ndarray:
    """W = dC/d eta ``(p, 3)``, p = 3 with the heading row, else 2."""
    c, s = math.cos(eta[2]), math.sin(eta[2])
    w = np.array([[1.0, 0.0, -ell * s], [0.0, 1.0, ell * c], [0.0, 0.0, 1.0]])
    return w if heading else w[:2]


def jacobian_dot_eta_dot(eta: np.ndarray, eta_dot: np.ndarray, ell: float, heading: bool
                         ) -> np.ndarray:
    """W' eta' ``(p,)`` = ``-ell psi'^2 R2(psi) e1`` (+ 0)."""
    c, s = math.cos(eta[2]), math.sin(eta[2])
    out = -ell * eta_dot[2] ** 2 * np.array([c, s])
    return np.append(out, 0.0) if heading else out


def multiplier_solve(w: np.ndarray, m_eta: np.ndarray, tau0: np.ndarray, n_eta: np.ndarray,
                     wdot_etadot: np.ndarray, gamma: np.ndarray, c: np.ndarray, c_dot: np.ndarray,
                     kp: np.ndarray | float, kd: np.ndarray | float) -> np.ndarray:
    """Lagrange multipliers lambda ``(p,)`` of §5.3 (Baumgarte-stabilised).

    Solves ``(W M^-1 W^T) lambda = W M^-1 (tau0 - n_eta) + W' eta' + gamma + K_d C' + K_p C`` so
    that with ``tau_eta = tau0 - W^T lambda`` the constraint obeys ``C'' + K_d C' + K_p C = 0``.
    """
    m_inv_wt = np.linalg.solve(m_eta, w.T)
    rhs = w @ np.linalg.solve(m_eta, tau0 - n_eta) + wdot_etadot + gamma + kd * c_dot + kp * c
    return np.linalg.solve(w @ m_inv_wt, rhs)

"""The multibody controller's car model and its inversion (spec MULTIBODY_CONSTRAINT_FORMATION
§3.2/§3.4, §6.2, §6.4): the design model (linear tyres, LPV in u), the body <-> inertial frames
and the underactuated car's command ``(F_x, delta)`` of a desired acceleration. ROS-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

S3 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


@dataclass(frozen=True)
class DesignModel:
    """The controller's car model (spec §3.2/§3.4; linear tyres, LPV in u)."""

    m: float = 1500.0
    iz: float = 2500.0
    lf: float = 1.2
    lr: float = 1.5
    cf: float = 80_000.0
    cr: float = 100_000.0
    ca: float = 0.40
    fr: float = 0.015
    g: float = 9.81

    @property
    def mass_matrix(self) -> np.ndarray:
        """M = diag(m, m, I_z) ``(3, 3)``."""
        return np.diag([self.m, self.m, self.iz])

    @property
    def input_matrix(self) -> np.ndarray:
        """B ``(3, 2)`` mapping mu = [F_x, delta] to body forces (§3.2)."""
        return np.array([[1.0, 0.0], [0.0, self.cf], [0.0, self.lf * self.cf]])

    @property
    def understeer_gradient(self) -> float:
        """K (s^2/m)."""
        big_l = self.lf + self.lr
        return self.m * (self.lr * self.cr - self.lf * self.cf) / (big_l * self.cf * self.cr)

    def resistance(self, u: float) -> float:
        """F_res(u) = c_a u|u| + f_r m g tanh(u/0.5) (N); same smoothing as the plant."""
        return self.ca * u * abs(u) + self.fr * self.m * self.g * math.tanh(u / 0.5)

    def n_body(self, nu: np.ndarray, u_sched: float | None = None) -> np.ndarray:
        """n(nu) ``(3,)`` of §3.2 (Coriolis, resistance, tyres at delta = 0), body frame (N, N, N m).

        ``u_sched`` replaces u in the tyre denominators (speed floor); default u.
        """
        u, v, r = nu
        us = u if u_sched is None else u_sched
        yf = (v + self.lf * r) / us
        yr = (v - self.lr * r) / us
        return np.array([-self.m * v * r + self.resistance(u),
                         self.m * u * r + self.cf * yf + self.cr * yr,
                         self.lf * self.cf * yf - self.lr * self.cr * yr])


def rot2(psi: float) -> np.ndarray:
    """R2(psi) ``(2, 2)``, body -> inertial."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def rot3(psi: float) -> np.ndarray:
    """R(psi) ``(3, 3)``, body -> inertial (planar)."""
    out = np.eye(3)
    out[:2, :2] = rot2(psi)
    return out


def n_inertial(eta: np.ndarray, eta_dot: np.ndarray, n_b: np.ndarray, mass: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(M_eta, n_eta)`` of §4: ``M_eta = R M R^T``, ``n_eta = R n - M_eta psi' S3 eta'``."""
    rr = rot3(eta[2])
    m_eta = rr @ mass @ rr.T
    return m_eta, rr @ n_b - m_eta @ (eta_dot[2] * S3 @ eta_dot)


def car_command(a_des_body: np.ndarray, nu: np.ndarray, model: DesignModel, ell: float,
                u_sched: float, lateral_law: str = "exact") -> tuple[float, float]:
    """``(F_x, delta)`` (N, rad) of §6.2 (``"exact"``) or §6.4 (``"steady_state"``).

    Args:
        a_des_body: ``(2,)`` desired acceleration of P in the body frame,
            ``R2(psi)^T (h'' - K_d C' - K_p C)`` (m/s^2).
        nu: ``(3,)`` [u, v, r] (m/s, m/s, rad/s).
        u_sched: scheduling speed ``max(u, u_min)`` (m/s).
    """
    u, v, r = nu
    fx = model.m * (a_des_body[0] + ell * r * r) + model.resistance(u)
    if lateral_law == "steady_state":
        big_l = model.lf + model.lr
        return fx, a_des_body[1] * (big_l + model.understeer_gradient * u_sched ** 2) / u_sched ** 2
    fyr = -model.cr * (v - model.lr * r) / u_sched
    fyf = ((a_des_body[1] - fyr * (1.0 / model.m - ell * model.lr / model.iz))
           / (1.0 / model.m + ell * model.lf / model.iz))
    return fx, (v + model.lf * r) / u_sched + fyf / model.cf

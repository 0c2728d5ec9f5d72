"""What a multibody follower estimates from the pose streams (spec
MULTIBODY_CONSTRAINT_FORMATION §9.3, decisions in :mod:`~formation_ctrl.schemes.multibody.
controller`): the leader's eta_L, eta_L', eta_L'' (a constant-jerk Kalman filter per coordinate)
and its own velocity (a three-point backward difference). ROS-free.
"""

from __future__ import annotations

import numpy as np

from formation_ctrl.geometry import wrap


class LeaderKalman:
    """Kalman filter for the leader's eta_L, eta_L', eta_L'' from its pose samples.

    One constant-jerk model per coordinate (x, y, unwrapped psi): the state is [q, q', q'', q'''],
    driven by white snap of spectral density ``snap_density[j]^2``. Position is measured with
    standard deviation ``meas_std[j]``. Diffuse start (large initial covariance), exact
    discretisation over the actual sample interval.
    """

    def __init__(self, meas_std: tuple[float, float, float], snap_density: tuple[float, float, float],
                 initial_std: tuple[float, float, float, float] = (0.0, 50.0, 20.0, 20.0)) -> None:
        self._r = np.asarray(meas_std, float) ** 2          # (3,)
        self._q = np.asarray(snap_density, float) ** 2      # (3,)
        self._p0 = np.asarray(initial_std, float) ** 2
        self.z: np.ndarray | None = None                    # (3, 4) state per coordinate
        self.cov: np.ndarray | None = None                  # (3, 4, 4)
        self.t: float | None = None

    def update(self, t: float, eta: np.ndarray) -> None:
        """Feed the pose sample eta ``(3,)`` (psi already unwrapped) taken at time t (s)."""
        if self.z is None:
            self.z = np.zeros((3, 4))
            self.z[:, 0] = eta
            p0 = np.diag(self._p0)
            self.cov = np.broadcast_to(p0, (3, 4, 4)).copy()
            self.cov[:, 0, 0] = self._r
            self.t = t
            return
        h = t - self.t
        self.t = t
        f = np.array([[1.0, h, h * h / 2, h ** 3 / 6], [0, 1, h, h * h / 2], [0, 0, 1, h], [0, 0, 0, 1]])
        i = np.arange(4)
        e = 7 - i[:, None] - i[None, :]
        fact = np.array([6.0, 2.0, 1.0, 1.0])
        qd = h ** e / (fact[:, None] * fact[None, :] * e)        # (4, 4) unit-density noise
        self.z = self.z @ f.T
        self.cov = f @ self.cov @ f.T + self._q[:, None, None] * qd
        s = self.cov[:, 0, 0] + self._r                          # (3,)
        gain = self.cov[:, :, 0] / s[:, None]                    # (3, 4)
        innov = eta - self.z[:, 0]
        self.z = self.z + gain * innov[:, None]
        self.cov = self.cov - gain[:, :, None] * self.cov[:, 0, None, :]

    def estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(eta, eta', eta'', eta''')`` ``(3,)`` each, inertial."""
        return tuple(self.z[:, j].copy() for j in range(4))


class BackwardDifferentiator:
    """Velocity at the newest sample from the last three samples (quadratic fit), ``(3,)``."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._x: list[np.ndarray] = []

    def update(self, t: float, x: np.ndarray) -> np.ndarray | None:
        """Add sample x ``(n,)`` at t (s); return dx/dt at t (None with only one sample)."""
        self._t = (self._t + [t])[-3:]
        self._x = (self._x + [np.asarray(x, float)])[-3:]
        if len(self._t) == 1:
            return None
        if len(self._t) == 2:
            return (self._x[1] - self._x[0]) / (self._t[1] - self._t[0])
        t0, t1, t2 = self._t
        x0, x1, x2 = self._x
        return (x0 * (t2 - t1) / ((t0 - t1) * (t0 - t2)) + x1 * (t2 - t0) / ((t1 - t0) * (t1 - t2))
                + x2 * (1.0 / (t2 - t0) + 1.0 / (t2 - t1)))


def unwrap(psi: float, previous: float | None) -> float:
    """psi (rad) continued from the previous unwrapped value (no jump of 2 pi)."""
    if previous is None:
        return psi
    return previous + wrap(psi - previous)

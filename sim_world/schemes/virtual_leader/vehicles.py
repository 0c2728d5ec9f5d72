"""World models of the virtual-leader scheme (spec VIRTUAL_LEADER_FORMATION §5.1, §5.4), ROS-free.

* :class:`SpeedUnicycleWorld` (2-D USV): state ``[x, y, psi, u]`` with ``x' = u cos psi``,
  ``y' = u sin psi``, ``psi' = r``, ``u' = a``.
* :class:`UUVWorld` (3-D kinematic UUV, z up): state ``[x, y, z, theta, psi, u]`` with
  ``x' = u c_t c_p``, ``y' = u c_t s_p``, ``z' = u s_t``, ``theta' = q``, ``psi' = r``, ``u' = a``.

Command (body twist ``(6,)``, held over one step dt): ``linear.x`` is the forward speed to reach
at the end of the step, so ``a = (u_cmd - u)/dt`` is applied constantly over the step;
2-D ``angular.z = r``; 3-D ``theta' = -angular.y`` and ``psi' = angular.x sin(theta) +
angular.z cos(theta)`` (the exact inverse of the no-roll body rates, singularity-free).
Integration over the held step is **exact** (closed form: the position integrals are sums of
``int (u0 + a s) exp(i(alpha0 + beta s)) ds``), hence deterministic and step-size consistent.
A command row that is not finite is treated as "hold" (a = 0, no rotation).
All methods are vectorized over the vehicle axis.

Sensing: a world built with a :class:`sim_world.range_sensor.RangeSensor` offers
``neighbors() -> list of (m_i, 3)``: per follower (all vehicles of these worlds are followers, in
order) the body-frame relative positions of the other vehicles it detects at the current step.
The sensor is sampled once per step and cached, so repeated calls within a step agree.
"""

from __future__ import annotations

import numpy as np

from formation_ctrl.pose import TWIST_SIZE, euler_to_quat, from_planar
from sim_world.range_sensor import RangeSensor


def _series_f1_f2(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``f1 = sum z^k/(k+1)!``, ``f2 = sum z^k/(k! (k+2))`` (10 terms: |z| < 0.1)."""
    s1 = np.zeros_like(z)
    s2 = np.zeros_like(z)
    term = np.ones_like(z)
    for k in range(10):
        if k > 0:
            term = term * z / k                       # z^k / k!
        s1 = s1 + term / (k + 1)
        s2 = s2 + term / (k + 2)
    return s1, s2


def held_integral(u0: np.ndarray, a: np.ndarray, alpha0: np.ndarray, beta: np.ndarray,
                  h: float) -> np.ndarray:
    """Complex ``int_0^h (u0 + a s) exp(i (alpha0 + beta s)) ds``, elementwise (series near 0).

    Each of the two forms is evaluated only when some element needs it (the usual rates all
    take the series)."""
    z = 1j * np.asarray(beta, float) * h
    small = np.abs(z) < 0.1
    if np.all(small):
        f1, f2 = _series_f1_f2(z)
    else:
        zs = np.where(small, 0.0, z)
        with np.errstate(invalid="ignore", divide="ignore"):
            f1 = np.where(small, 0.0, (np.exp(zs) - 1.0) / np.where(small, 1.0, zs))
            f2 = np.where(small, 0.0,
                          (np.exp(zs) * (zs - 1.0) + 1.0) / np.where(small, 1.0, zs) ** 2)
        if np.any(small):
            s1, s2 = _series_f1_f2(z)
            f1 = np.where(small, s1, f1)
            f2 = np.where(small, s2, f2)
    return np.exp(1j * np.asarray(alpha0, float)) * (u0 * h * f1 + a * h * h * f2)


def _decode(commands: np.ndarray, u: np.ndarray, dt: float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Acceleration and the two rates rows; non-finite rows hold."""
    cmd = np.asarray(commands, float)
    ok = np.all(np.isfinite(cmd), axis=-1)
    cmd = np.where(ok[:, None], cmd, 0.0)
    a = np.where(ok, (cmd[:, 0] - u) / dt, 0.0)
    return a, cmd, ok


class _Sensing:
    """``neighbors()`` of a world with an optional range sensor (cached per step)."""

    sensor: RangeSensor | None
    _k: int

    def _init_sensing(self, sensor: RangeSensor | None) -> None:
        self.sensor = sensor
        self._sensed: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None

    def neighbors_dense(self) -> tuple[np.ndarray, np.ndarray]:
        """Padded detections of the current step: ``rel (N, K, 3)`` body frame (m, NaN where
        invalid) and ``valid (N, K)``; see :meth:`RangeSensor.measure_dense`.

        Raises:
            RuntimeError: the world has no sensor (no ``sensing`` section).
        """
        if self.sensor is None:
            raise RuntimeError("this world has no range sensor (scenario without 'sensing')")
        if self._sensed is None or self._sensed[0] != self._k:
            self._sensed = (self._k, self.sensor.measure_dense(self.poses()))
        return self._sensed[1]

    def neighbors(self) -> list[np.ndarray]:
        """Per follower an ``(m_i, 3)`` array of detected relative positions, body frame (m)."""
        rel, valid = self.neighbors_dense()
        return [rel[i][valid[i]] for i in range(len(rel))]


class SpeedUnicycleWorld(_Sensing):
    """2-D unicycle with a speed state, a batch of N followers (a :class:`World`).

    Args:
        states: ``(N, 4)`` initial [x, y, psi, u] (m, m, rad, m/s).
        dt: step (s); t0: scenario time of the initial state (s).
        sensor: optional range sensor for :meth:`neighbors`.
    """

    state_size = 4

    def __init__(self, states: np.ndarray, dt: float, t0: float = 0.0,
                 sensor: RangeSensor | None = None) -> None:
        self._init_sensing(sensor)
        self.x = np.array(states, float).reshape(-1, 4)
        self.dt, self.t, self._k, self.t0 = float(dt), float(t0), 0, float(t0)
        self.rates = np.zeros(len(self.x))

    def poses(self) -> np.ndarray:
        """``(N, 7)`` poses, map frame."""
        return from_planar(self.x[:, 0:3])

    def twists(self) -> np.ndarray:
        """``(N, 6)`` body twists: [u, 0, 0, 0, 0, r] (r of the last held command)."""
        out = np.zeros((len(self.x), TWIST_SIZE))
        out[:, 0], out[:, 5] = self.x[:, 3], self.rates
        return out

    def step(self, commands: np.ndarray) -> None:
        """Hold ``commands`` ``(N, 6)`` for dt and integrate exactly."""
        u, psi = self.x[:, 3], self.x[:, 2]
        a, cmd, _ = _decode(commands, u, self.dt)
        r = cmd[:, 5]
        dz = held_integral(u, a, psi, r, self.dt)
        self.x = np.stack([self.x[:, 0] + dz.real, self.x[:, 1] + dz.imag, psi + r * self.dt,
                           u + a * self.dt], axis=-1)
        self.rates = r
        self._k += 1
        self.t = self.t0 + self._k * self.dt


class UUVWorld(_Sensing):
    """3-D kinematic UUV with a speed state (spec §5.4), a batch of N followers.

    Args:
        states: ``(N, 6)`` initial [x, y, z, theta, psi, u] (m, rad nose-up, rad, m/s), z up.
        dt: step (s); t0: scenario time of the initial state (s).
        sensor: optional range sensor for :meth:`neighbors`.
    """

    state_size = 6

    def __init__(self, states: np.ndarray, dt: float, t0: float = 0.0,
                 sensor: RangeSensor | None = None) -> None:
        self._init_sensing(sensor)
        self.x = np.array(states, float).reshape(-1, 6)
        self.dt, self.t, self._k, self.t0 = float(dt), float(t0), 0, float(t0)
        self.rates = np.zeros((len(self.x), 2))   # [theta', psi'] of the last held command

    def poses(self) -> np.ndarray:
        """``(N, 7)`` poses (quaternion of roll 0, pitch -theta about body y-left, yaw psi)."""
        out = np.zeros((len(self.x), 7))
        out[:, 0:3] = self.x[:, 0:3]
        out[:, 3:7] = euler_to_quat(np.zeros(len(self.x)), -self.x[:, 3], self.x[:, 4])
        return out

    def twists(self) -> np.ndarray:
        """``(N, 6)`` body twists [u, 0, 0, psi' s_t, -theta', psi' c_t]."""
        th = self.x[:, 3]
        out = np.zeros((len(self.x), TWIST_SIZE))
        out[:, 0] = self.x[:, 5]
        out[:, 3] = self.rates[:, 1] * np.sin(th)
        out[:, 4] = -self.rates[:, 0]
        out[:, 5] = self.rates[:, 1] * np.cos(th)
        return out

    def step(self, commands: np.ndarray) -> None:
        """Hold ``commands`` ``(N, 6)`` for dt and integrate exactly."""
        x, y, z, th, psi, u = self.x.T
        a, cmd, _ = _decode(commands, u, self.dt)
        q = -cmd[:, 4]
        r = cmd[:, 3] * np.sin(th) + cmd[:, 5] * np.cos(th)
        h = self.dt
        hor = 0.5 * (held_integral(u, a, psi + th, r + q, h) + held_integral(u, a, psi - th,
                                                                             r - q, h))
        ver = held_integral(u, a, th, q, h).imag
        self.x = np.stack([x + hor.real, y + hor.imag, z + ver, th + q * h, psi + r * h,
                           u + a * h], axis=-1)
        self.rates = np.stack([q, r], axis=-1)
        self._k += 1
        self.t = self.t0 + self._k * self.dt

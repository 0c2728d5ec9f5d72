"""Motion of a planar vehicle (the leader) estimated from its stamped poses (ROS-free).

DRAFT (math to be written out once measured).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation_ctrl.geometry import wrap

CHANNELS = 3        # x, y, psi


@dataclass(frozen=True)
class MotionEstimate:
    """The estimated motion of B vehicles at time ``t`` (arrays with leading B; map frame).

    Attributes:
        t: ``(B,)`` time of the estimate (s).
        position: ``(B, 2)`` [x, y] (m).
        yaw: ``(B,)`` psi, unwrapped (rad).
        velocity: ``(B, 2)`` inertial velocity (m/s).
        yaw_rate: ``(B,)`` (rad/s).
        acceleration: ``(B, 2)`` inertial acceleration (m/s^2).
        yaw_acceleration: ``(B,)`` (rad/s^2).
        jerk: ``(B, 2)`` (m/s^3); zero for order 3.
        yaw_jerk: ``(B,)`` (rad/s^3); zero for order 3.
    """

    t: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    velocity: np.ndarray
    yaw_rate: np.ndarray
    acceleration: np.ndarray
    yaw_acceleration: np.ndarray
    jerk: np.ndarray
    yaw_jerk: np.ndarray

    def planar(self) -> np.ndarray:
        """``(B, 3)`` [x, y, psi] (psi wrapped)."""
        return np.concatenate([self.position, wrap(self.yaw)[:, None]], axis=1)

    def body_velocity(self) -> np.ndarray:
        """``(B, 3)`` [u, v, r]: the velocity in the vehicle's body axes (m/s) and yaw rate."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        vx, vy = self.velocity[:, 0], self.velocity[:, 1]
        return np.stack([c * vx + s * vy, -s * vx + c * vy, self.yaw_rate], axis=1)


def transition(h: float, order: int) -> np.ndarray:
    """``F(h)`` ``(order, order)`` of the chain of integrators over h (s)."""
    f = np.eye(order)
    for a in range(order):
        for b in range(a + 1, order):
            f[a, b] = h ** (b - a) / math.factorial(b - a)
    return f


def process_noise(h: float, order: int) -> np.ndarray:
    """``Q(h)`` ``(order, order)`` for unit density of the white top derivative (exact)."""
    n = order
    q = np.empty((n, n))
    for a in range(n):
        for b in range(n):
            e = 2 * n - 1 - a - b
            q[a, b] = h ** e / (math.factorial(n - 1 - a) * math.factorial(n - 1 - b) * e)
    return q


def divided_difference_weights(t: np.ndarray) -> np.ndarray:
    """Weights ``(..., m)`` of the (m-1)-th divided difference at the times ``t`` ``(..., m)``
    scaled by (m-1)!: ``sum_j w_j q(t_j) = q^(m-1)`` exactly for a polynomial of degree m-1."""
    m = t.shape[-1]
    w = np.ones(t.shape)
    for j in range(m):
        for i in range(m):
            if i != j:
                w[..., j] = w[..., j] / (t[..., j] - t[..., i])
    return w * math.factorial(m - 1)


class PolynomialKalman:
    """Kalman filters of B x k scalar signals (k coordinates of B streams), each modelled as a
    chain of ``order`` integrators driven by white noise of density ``density`` (see module).

    The coordinates of one row share the stamps; the covariance is kept per row and coordinate
    (the adaptive noise makes the gains differ). ``angular`` wraps the innovation (rad).
    """

    def __init__(self, batch: int, coords: int, order: int, std: float, density: float,
                 adaptive: bool, floor: float, noise_time: float,
                 initial_std: tuple[float, ...], angular: bool = False,
                 gate: float = 10.0, confirm: int = 2) -> None:
        if order not in (2, 3, 4):
            raise ValueError("order must be 2, 3 or 4")
        if std <= 0 or density <= 0 or floor <= 0:
            raise ValueError("noise parameters must be > 0")
        self.order, self.angular, self.adaptive = order, angular, adaptive
        self.gate2, self.confirm = float(gate) ** 2, int(confirm)
        self.count = np.zeros(batch, dtype=int)              # samples since the (re)start
        self.passed = np.zeros(batch, dtype=int)             # confirming samples in the gate
        self.restarts = np.zeros(batch, dtype=int)           # failed confirmations so far
        self.density2 = float(density) ** 2
        self.prior_var = float(std) ** 2
        self.meas_var = np.full((batch, coords), self.prior_var)
        self.floor_var, self.noise_time = float(floor) ** 2, float(noise_time)
        self.initial_var = np.asarray(initial_std, float)[:order - 1] ** 2
        self.z = np.zeros((batch, coords, order))
        self.cov = np.zeros((batch, coords, order, order))
        self._noise_var = np.zeros((batch, coords))          # unfloored noise estimate
        self._noise_n = np.zeros(batch)                      # noise samples so far
        self._hist_t = np.full((batch, 4), np.nan)          # last 4 accepted samples
        self._hist_y = np.zeros((batch, 4, coords))
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def _model(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        key = round(h, 12)
        got = self._fq.get(key)
        if got is None:
            got = (transition(h, self.order), self.density2 * process_noise(h, self.order))
            if len(self._fq) < 256:
                self._fq[key] = got
        return got

    def _diff(self, a: np.ndarray) -> np.ndarray:
        return wrap(a) if self.angular else a

    def start(self, rows: np.ndarray, t: np.ndarray, y: np.ndarray) -> None:
        """First sample ``y`` ``(r, k)`` of the rows ``rows`` (bool ``(B,)``) at times t."""
        n = self.order
        self.z[rows] = 0.0
        self.z[rows, :, 0] = y
        self.meas_var[rows] = self.prior_var          # the noise is learnt again from here
        cov = np.zeros((int(rows.sum()),) + self.cov.shape[1:])
        cov[:, :, 0, 0] = self.prior_var
        cov[:, :, range(1, n), range(1, n)] = self.initial_var
        self.cov[rows] = cov
        self.count[rows] = 1
        self.passed[rows] = 0
        self._noise_n[rows] = 0
        self._hist_t[rows] = np.nan
        self._push(rows, t, y)

    def _push(self, rows: np.ndarray, t: np.ndarray, y: np.ndarray) -> None:
        if rows.all():
            self._hist_t[:, :-1] = self._hist_t[:, 1:]
            self._hist_y[:, :-1] = self._hist_y[:, 1:]
            self._hist_t[:, -1], self._hist_y[:, -1] = t, y
            return
        self._hist_t[rows] = np.roll(self._hist_t[rows], -1, axis=1)
        self._hist_y[rows] = np.roll(self._hist_y[rows], -1, axis=1)
        self._hist_t[rows, -1] = t
        self._hist_y[rows, -1] = y

    def _estimate_noise(self, idx: np.ndarray, h: np.ndarray, t: np.ndarray,
                        y: np.ndarray) -> None:
        """Measurement variance from the normalised third divided difference of the newest
        four samples, ``E[(sum_j w_j y_j)^2] / sum_j w_j^2 = sigma^2`` when the motion's third
        derivative is negligible (jerk dt^3 << sigma), averaged over ``noise_time``."""
        full = np.isfinite(self._hist_t[idx, 1])
        if not full.any():
            return
        h, t, y = h[full], t[full], y[full]
        rows = idx[full]
        tt = np.concatenate([self._hist_t[rows, 1:], t[:, None]], axis=1)          # (r, 4)
        yy = np.concatenate([self._hist_y[rows, 1:], y[:, None]], axis=1)          # (r, 4, k)
        yy = yy[:, -1:] + self._diff(yy - yy[:, -1:])
        rel = tt - tt[:, -1:]
        if np.all(rel == rel[0]):                       # one stamp pattern: weights once
            w1 = divided_difference_weights(rel[:1])
            d3 = np.einsum("j,rjc->rc", w1[0], yy)
            sample = d3 * d3 / np.sum(w1 * w1)
        else:
            w = divided_difference_weights(rel)
            d3 = np.einsum("rj,rjc->rc", w, yy)
            sample = d3 * d3 / np.sum(w * w, axis=1)[:, None]
        self._noise_n[rows] += 1
        # running mean over the first noise_time, then exponential forgetting
        gain = np.maximum(np.minimum(1.0, h / self.noise_time), 1.0 / self._noise_n[rows])
        var = self._noise_var[rows] + gain[:, None] * (sample - self._noise_var[rows])
        self._noise_var[rows] = var
        self.meas_var[rows] = np.maximum(var, self.floor_var)

    def advance(self, rows: np.ndarray, t: np.ndarray, y: np.ndarray, h: np.ndarray) -> None:
        """Predict the rows ``rows`` (bool ``(B,)``) over h ``(r,)`` (s) and correct with the
        samples y ``(r, k)`` taken at t ``(r,)``.

        Track confirmation: once ``order`` samples determine the state, the next ``confirm``
        samples must fall inside ``gate`` sigmas of the prediction (then :attr:`ready`); one
        outside restarts the row from it (a bad sample among the first ones, e.g. a stale
        pose the receiver held, would otherwise fix a wrong velocity). A confirmed row takes
        every sample (a receiver's own outlier guard sits before it).
        """
        idx = np.flatnonzero(rows)
        if self.adaptive:                  # learnt on confirmed rows only (else the gate's σ)
            sure = self.passed[idx] >= self.confirm
            self._estimate_noise(idx[sure], h[sure], t[sure], y[sure])
        z, cov = self.z[idx], self.cov[idx]
        if np.all(h == h[0]):
            f, q = self._model(float(h[0]))
            z = z @ f.T
            cov = f @ cov @ f.T + q
        else:
            fq = [self._model(float(v)) for v in h]
            fs = np.stack([x[0] for x in fq])
            qs = np.stack([x[1] for x in fq])
            z = np.einsum("rab,rcb->rca", fs, z)
            cov = np.einsum("rab,rcbd,red->rcae", fs, cov, fs) + qs[:, None]
        innov = self._diff(y - z[..., 0])                                      # (r, k)
        s = cov[..., 0, 0] + self.meas_var[idx]
        gain = cov[..., :, 0] / s[..., None]
        z = z + gain * innov[..., None]
        cov = cov - gain[..., :, None] * cov[..., None, 0, :]
        self.z[idx], self.cov[idx] = z, 0.5 * (cov + np.swapaxes(cov, -1, -2))
        self._push(rows, t, y)
        determined = self.count[idx] >= self.order
        confirming = determined & (self.passed[idx] < self.confirm)
        outside = np.any(innov * innov > self.gate2 * s, axis=1)
        self.count[idx] += 1
        self.passed[idx] += confirming & ~outside
        restart = np.zeros(len(rows), bool)
        restart[idx] = confirming & outside
        if restart.any():
            self.restarts[restart] += 1
            self.start(restart, t[restart[idx]], y[restart[idx]])

    @property
    def ready(self) -> np.ndarray:
        """``(B,)`` True where the state is determined and confirmed (see :meth:`advance`)."""
        return self.passed >= self.confirm

    def state(self, tau: np.ndarray) -> np.ndarray:
        """``(B, k, 4)`` value and derivatives 1..3 at ``tau`` ``(B,)`` s after the newest
        sample (the model's extrapolation; derivatives beyond the order are 0)."""
        n = self.order
        out = np.zeros(self.z.shape[:2] + (4,))
        out[..., :n] = self.z
        if np.any(tau != 0):
            for a in range(n - 1):
                for m in range(1, n - a):
                    out[..., a] += self.z[..., a + m] * (tau ** m / math.factorial(m))[:, None]
        return out


class LeaderMotionEstimator:
    """Motion of B vehicles from their stamped planar poses (see the module docstring): one
    :class:`PolynomialKalman` for x, y and one for psi.

    Args:
        batch: number B of independent pose streams.
        position_order, yaw_order: model orders (2: constant rate, 3: constant acceleration,
            4: constant jerk).
        position_std: sigma of the measured x, y (m): the assumed value, and the start of the
            estimated one with ``adaptive_noise``.
        yaw_std: the same for psi (rad).
        position_density: s of the white top derivative of x, y (m/s^order/sqrt(Hz)).
        yaw_density: the same for psi (rad/s^order/sqrt(Hz)).
        adaptive_noise: estimate the measurement noise from the stream (third divided
            differences) instead of assuming ``position_std`` / ``yaw_std``.
        noise_floor: smallest noise sigma the adaptive estimate may reach (m, rad): it caps the
            bandwidth on a noise-free stream.
        noise_time: time constant of the adaptive noise estimate (s).
        initial_std: standard deviations of the derivatives 1..3 at the first sample (units/s^j).
    """

    def __init__(self, batch: int = 1, position_order: int = 4, yaw_order: int = 3,
                 position_std: float = 0.01, yaw_std: float = 0.002,
                 position_density: float = 10.0, yaw_density: float = 0.1,
                 adaptive_noise: bool = True, noise_floor: tuple[float, float] = (1e-4, 1e-5),
                 noise_time: float = 1.0,
                 initial_std: tuple[float, ...] = (50.0, 20.0, 20.0)) -> None:
        self.batch = int(batch)
        self.position = PolynomialKalman(self.batch, 2, position_order, position_std,
                                         position_density, adaptive_noise, noise_floor[0],
                                         noise_time, initial_std)
        self.yaw = PolynomialKalman(self.batch, 1, yaw_order, yaw_std, yaw_density,
                                    adaptive_noise, noise_floor[1], noise_time, initial_std,
                                    angular=True)
        self.t = np.full(self.batch, np.nan)
        self.samples = np.zeros(self.batch, dtype=int)

    @property
    def ready(self) -> np.ndarray:
        """``(B,)`` True where both filters are determined and confirmed: their state fits
        the last samples (see :meth:`PolynomialKalman.advance`)."""
        return self.position.ready & self.yaw.ready

    @property
    def noise_std(self) -> np.ndarray:
        """``(B, 3)`` measurement noise sigma in use (x, y: m; psi: rad)."""
        return np.sqrt(np.concatenate([self.position.meas_var, self.yaw.meas_var], axis=1))

    def update(self, t: np.ndarray | float, poses: np.ndarray,
               valid: np.ndarray | None = None) -> np.ndarray:
        """Feed one sample per row: ``poses`` ``(B, 3)`` [x, y, psi] (m, m, rad, map) stamped
        ``t`` (s, scalar or ``(B,)``); rows with ``valid`` False skip it.

        Returns:
            ``(B,)`` bool: the rows that took the sample (stamp newer than the last, finite).
        """
        b = self.batch
        t = np.broadcast_to(np.asarray(t, float), (b,))
        poses = np.asarray(poses, float).reshape(b, CHANNELS)
        ok = np.all(np.isfinite(poses), axis=1) & np.isfinite(t)
        if valid is not None:
            ok &= np.asarray(valid, bool)
        ok &= ~(self.t >= t)                         # the stamp must increase (NaN: no sample)
        first = ok & (self.samples == 0)
        later = ok & ~first
        if first.any():
            self.position.start(first, t[first], poses[first, 0:2])
            self.yaw.start(first, t[first], poses[first, 2:3])
        if later.any():
            h = (t - self.t)[later]
            self.position.advance(later, t[later], poses[later, 0:2], h)
            self.yaw.advance(later, t[later], poses[later, 2:3], h)
        self.t = np.where(ok, t, self.t)
        self.samples = self.samples + ok
        return ok

    def estimate(self, ahead: np.ndarray | float = 0.0) -> MotionEstimate:
        """The motion at ``t + ahead`` (s; scalar or ``(B,)``) extrapolated with the model
        (``ahead = 0``: at the newest sample). NaN rows before their first sample."""
        tau = np.broadcast_to(np.asarray(ahead, float), (self.batch,))
        seen = (self.samples > 0)[:, None, None]
        p = np.where(seen, self.position.state(tau), np.nan)
        y = np.where(seen, self.yaw.state(tau), np.nan)[:, 0]
        return MotionEstimate(
            t=self.t + tau, position=p[:, :, 0], yaw=y[:, 0], velocity=p[:, :, 1],
            yaw_rate=y[:, 1], acceleration=p[:, :, 2], yaw_acceleration=y[:, 2],
            jerk=p[:, :, 3], yaw_jerk=y[:, 3])

"""Motion of planar vehicles (a leader) estimated from their stamped poses (ROS-free).

Each coordinate q of a pose [x, y, psi] (map frame) is a chain of n integrators driven by white
noise w of density s (x, y: n = 4, constant jerk; psi: n = 3, constant yaw acceleration, by
default), sampled with white noise of variance sigma^2:

    z = [q, q', ..., q^(n-1)],   z' = A z + e_n w,   E[w w] = s^2 delta,   y_j = q(t_j) + v_j

discretised exactly over each stamp interval h (an irregular rate or a lost sample is a longer
h): ``F(h)_ab = h^(b-a)/(b-a)!``, ``Q(h)_ab = s^2 h^(2n-1-a-b) / ((n-1-a)! (n-1-b)! (2n-1-a-b))``.
The yaw innovation is wrapped (psi tracked unwrapped). The filter is exact for polynomial
motion of degree < n; in steady state a low-pass of bandwidth about ``(s^2/(sigma^2 h))^(1/2n)``.

The pose noise is estimated from the stream (``adaptive_noise``): for motion whose third
derivative is small (``|q'''| h^3 << sigma``) the third divided difference of the four newest
samples, normalised by its weights, ``(sum_j w_j y_j)^2 / sum_j w_j^2``, has expectation sigma^2
(irregular stamps included); its running mean over the first ``noise_time``, then an
exponential average, floored, is the filter's sigma^2.

Track confirmation: once n samples determine a row, the next ``confirm`` must fall inside
``gate`` sigmas of the prediction, or the row restarts from the one that did not (a stale first
pose a receiver held would otherwise fix a wrong velocity); :attr:`LeaderMotionEstimator.ready`.

Cost: all coordinates of all rows are one set of array operations (states padded to 4, the
padding's rows and columns zero); the models and the divided-difference weights are cached per
stamp interval, and once the covariance of every row has reached its fixed point (the same h
and noise variance, steady state to 1e-13) the Riccati step is skipped and the gains reused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from formation_ctrl.geometry import wrap

CHANNELS = 3        # x, y, psi
STATE = 4           # value and derivatives 1..3 (a lower order pads with zeros)
HISTORY = 4         # samples of the noise estimate (third divided difference)
STEADY_TOL = 1e-13  # relative change of the covariance below which its fixed point is reached
_CACHE = 256        # stamp intervals / patterns cached at most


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

    @classmethod
    def from_state(cls, t: np.ndarray, s: np.ndarray) -> MotionEstimate:
        """From the ``(B, 3, 4)`` states [x, y, psi] x [value, d/dt, d2/dt2, d3/dt3]."""
        return cls(t, s[:, 0:2, 0], s[:, 2, 0], s[:, 0:2, 1], s[:, 2, 1], s[:, 0:2, 2],
                   s[:, 2, 2], s[:, 0:2, 3], s[:, 2, 3])

    def planar(self) -> np.ndarray:
        """``(B, 3)`` [x, y, psi] (psi wrapped)."""
        out = np.empty((len(self.yaw), 3))
        out[:, 0:2] = self.position
        out[:, 2] = wrap(self.yaw)
        return out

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


def _padded(blocks: Sequence[np.ndarray]) -> np.ndarray:
    """``(C, STATE, STATE)`` from square blocks of size <= STATE (zeros around them)."""
    out = np.zeros((len(blocks), STATE, STATE))
    for c, blk in enumerate(blocks):
        n = len(blk)
        out[c, :n, :n] = blk
    return out


class PolynomialKalman:
    """Kalman filters of B rows x C scalar channels (the coordinates of B pose streams; the
    channels of a row share its stamps), channel c a chain of ``orders[c]`` integrators (see
    the module docstring). States ``z`` ``(B, C, 4)``, covariances ``cov`` ``(B, C, 4, 4)``
    (padded), measurement variances ``meas_var`` ``(B, C)``.

    Args:
        orders: model order per channel (2, 3 or 4).
        std: per channel, the measurement sigma assumed (the start of the adaptive estimate).
        density: per channel, the density s of the white top derivative.
        floor: per channel, the smallest sigma the adaptive estimate may reach.
        angular: per channel, True where the values are angles (innovations wrapped, rad).
        initial_std: sigma of the derivatives 1..3 at a (re)start (units/s^j).
    """

    def __init__(self, batch: int, orders: Sequence[int], std: Sequence[float],
                 density: Sequence[float], floor: Sequence[float], angular: Sequence[bool],
                 adaptive: bool = True, noise_time: float = 1.0,
                 initial_std: Sequence[float] = (50.0, 20.0, 20.0),
                 gate: float = 10.0, confirm: int = 2) -> None:
        self.orders = tuple(int(n) for n in orders)
        if any(n not in (2, 3, 4) for n in self.orders):
            raise ValueError("order must be 2, 3 or 4")
        std, density, floor = (np.asarray(v, float) for v in (std, density, floor))
        if np.any(std <= 0) or np.any(density <= 0) or np.any(floor <= 0):
            raise ValueError("noise parameters must be > 0")
        b, c = int(batch), len(self.orders)
        self.batch, self.adaptive = b, bool(adaptive)
        ang = [i for i, a in enumerate(angular) if a]
        contiguous = ang == list(range(ang[0], ang[-1] + 1)) if ang else False
        self.angular: list[int] | slice | None = (
            slice(ang[0], ang[-1] + 1) if contiguous else ang or None)
        self._meas_changed = True                         # meas_var since the last step
        self._hist_full = False               # every row has 4 samples since its (re)start
        self._noise_settled = False           # every row past the running mean: gain h / T
        self._at_floor = False                # every row's meas_var at its floor
        self.gate2, self.confirm = float(gate) ** 2, int(confirm)
        self.count = np.zeros(b, dtype=int)     # samples since the (re)start, until ready
        self.passed = np.zeros(b, dtype=int)              # confirming samples in the gate
        self.restarts = np.zeros(b, dtype=int)            # failed confirmations so far
        self.density2 = density ** 2
        self.prior_var = std ** 2
        self.floor_var, self.noise_time = floor ** 2, float(noise_time)
        init = np.asarray(initial_std, float) ** 2
        self._start_cov = _padded([np.diag(np.concatenate([[v], init[:n - 1]]))
                                   for n, v in zip(self.orders, self.prior_var)])
        self.meas_var = np.tile(self.prior_var, (b, 1))
        self.z = np.zeros((b, c, STATE))
        self.cov = np.zeros((b, c, STATE, STATE))
        self._noise_var = np.zeros((b, c))                # unfloored noise estimate
        self._noise_n = np.zeros(b)                       # noise samples so far
        self._hist_t = np.full((b, HISTORY), np.nan)      # the newest accepted samples
        self._hist_y = np.zeros((b, HISTORY, c))
        self._models: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._weights: dict[tuple[int, ...], tuple[np.ndarray, float]] = {}
        self._all_ready = False
        self._steady: tuple | None = None   # (h key, gain, s) at the covariance's fixed point

    def _model(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """``(F(h)^T (4, 4), Q(h) (C, 4, 4))``: one transition serves every channel (a lower
        order's padding is zero in z, cov and Q, so F of order 4 leaves it zero)."""
        key = round(h, 12)
        got = self._models.get(key)
        if got is None:
            got = (transition(h, STATE).T.copy(),
                   _padded([d * process_noise(h, n) for n, d in zip(self.orders,
                                                                     self.density2)]))
            if len(self._models) < _CACHE:
                self._models[key] = got
        return got

    def start(self, rows: np.ndarray, t: np.ndarray, y: np.ndarray) -> None:
        """First sample ``y`` ``(r, C)`` of the rows ``rows`` (bool ``(B,)``) at times t."""
        self.z[rows] = 0.0
        self.z[rows, :, 0] = y
        self.meas_var[rows] = self.prior_var          # the noise is learnt again from here
        self.cov[rows] = self._start_cov
        self.count[rows] = 1
        self.passed[rows] = 0
        self._noise_n[rows] = 0
        self._hist_t[rows] = np.nan
        self._push(rows, t, y, rows.all())
        self._all_ready = False
        self._steady = None
        self._meas_changed = True
        self._hist_full = self._noise_settled = self._at_floor = False

    def _push(self, rows: np.ndarray, t: np.ndarray, y: np.ndarray, full: bool) -> None:
        ht, hy = self._hist_t, self._hist_y
        if full:
            ht[:, :-1] = ht[:, 1:]
            hy[:, :-1] = hy[:, 1:]
            ht[:, -1], hy[:, -1] = t, y
            return
        ht[rows] = np.roll(ht[rows], -1, axis=1)
        hy[rows] = np.roll(hy[rows], -1, axis=1)
        ht[rows, -1] = t
        hy[rows, -1] = y

    def _dd_weights(self, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray | float]:
        """Weights ``(4,)`` or ``(r, 4)`` of the stamps relative to the newest ``rel`` ``(r, 4)``
        (s) and the reciprocal of their sum of squares; one pattern for all rows is cached
        (keyed to the nanosecond)."""
        if len(rel) == 1 or np.all(rel == rel[0]):
            key = tuple(int(round(v * 1e9)) for v in rel[0].tolist())
            got = self._weights.get(key)
            if got is None:
                w = divided_difference_weights(rel[0])
                got = (w, 1.0 / float(np.dot(w, w)))
                if len(self._weights) < _CACHE:
                    self._weights[key] = got
            return got
        w = divided_difference_weights(rel)
        return w, 1.0 / np.einsum("rj,rj->r", w, w)[:, None]

    def _estimate_noise(self, rows: np.ndarray | slice, h: np.ndarray,
                        uniform: bool = False) -> None:
        """Measurement variance of the rows ``rows`` from the normalised third divided
        difference of their newest four samples (module docstring), averaged over
        ``noise_time``: a running mean first, then exponential forgetting; floored."""
        ht = self._hist_t[rows]
        if not self._hist_full:
            full = np.isfinite(ht[:, 0])
            if not full.all():
                if not full.any():
                    return
                rows = np.arange(self.batch)[rows][full]
                ht, h = ht[full], h[full]
            elif isinstance(rows, slice):
                self._hist_full = True
        w, inv_sw2 = self._dd_weights(ht - ht[:, -1:])
        hy = self._hist_y[rows]               # angles unwrapped (see advance); sum_j w_j = 0
        d3 = np.matmul(w, hy) if w.ndim == 1 else np.matmul(w[:, None], hy)[:, 0]
        sample = d3 * d3 * inv_sw2
        var = self._noise_var[rows]
        if self._noise_settled and uniform and isinstance(rows, slice):
            var = var + (float(h[0]) / self.noise_time) * (sample - var)
        else:
            n = self._noise_n[rows] + 1.0
            self._noise_n[rows] = n
            gain = np.maximum(np.minimum(1.0, h / self.noise_time), 1.0 / n)
            var = var + gain[:, None] * (sample - var)
            self._noise_settled = bool(np.all(self._noise_n * h.min() >= self.noise_time))
        self._noise_var[rows] = var
        at_floor = bool((var <= self.floor_var).all())
        if not (at_floor and self._at_floor):
            self.meas_var[rows] = np.maximum(var, self.floor_var)
            self._meas_changed = True
        self._at_floor = at_floor and isinstance(rows, slice)

    def advance(self, rows: np.ndarray, t: np.ndarray, y: np.ndarray, h: np.ndarray) -> None:
        """Predict the rows ``rows`` (bool ``(B,)``) over h ``(r,)`` (s) and correct with the
        samples y ``(r, C)`` taken at t ``(r,)``; track confirmation (module docstring; a
        confirmed row takes every sample: a receiver's outlier guard sits before it)."""
        full = bool(rows.all())
        sel: np.ndarray | slice = slice(None) if full else np.flatnonzero(rows)
        if self.angular is not None:      # unwrapped to within pi of the estimate (|r h| << pi)
            ang = self.angular
            z0 = self.z[sel][:, ang, 0]
            y = y.copy()
            y[:, ang] = z0 + wrap(y[:, ang] - z0)
        self._push(rows, t, y, full)
        uniform = len(h) == 1 or bool(np.all(h == h[0]))
        if self.adaptive:                  # learnt on confirmed rows only (else the gate's σ)
            if self._all_ready:
                self._estimate_noise(sel, h, uniform)
            else:
                idx = np.arange(self.batch)[sel]
                sure = self.passed[idx] >= self.confirm
                if sure.any():
                    self._estimate_noise(idx[sure], h[sure])
        z, cov, meas_var = self.z[sel], self.cov[sel], self.meas_var[sel]
        if uniform:
            ft, q = self._model(float(h[0]))
            z = z @ ft
        else:
            fq = [self._model(float(v)) for v in h]
            ft = np.stack([x[0] for x in fq])[:, None]                        # (r, 1, 4, 4)
            q = np.stack([x[1] for x in fq])
            z = np.matmul(z[:, :, None, :], ft)[:, :, 0]
        innov = y - z[..., 0]                                                   # (r, C)
        steady = self._steady
        key = round(float(h[0]), 12)
        if (full and uniform and steady is not None and steady[0] == key
                and not self._meas_changed):
            gain, s = steady[1], steady[2]
        else:
            cov = np.swapaxes(ft, -1, -2) @ cov @ ft + q
            s = cov[..., 0, 0] + meas_var
            gain = cov[..., :, 0] / s[..., None]
            cov = cov - gain[..., :, None] * cov[..., None, 0, :]
            cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
            self._steady = None
            if full and uniform and self._all_ready:
                self._note_steady(key, gain, cov, s)
            self.cov[sel] = cov
        self.z[sel] = z + gain * innov[..., None]
        self._meas_changed = False
        if not self._all_ready:
            self.count[sel] += 1
            self._confirm(sel, rows, t, y, innov, s)

    def _note_steady(self, h: float, gain: np.ndarray, cov: np.ndarray, s: np.ndarray) -> None:
        """Remember the step's gains when the covariance did not change (its fixed point)."""
        old = self.cov
        if np.all(np.abs(cov - old) <= STEADY_TOL * np.abs(old)):
            self._steady = (h, gain, s)

    def _confirm(self, sel: np.ndarray | slice, rows: np.ndarray, t: np.ndarray,
                 y: np.ndarray, innov: np.ndarray, s: np.ndarray) -> None:
        """Track confirmation of the rows still confirming; a failed one restarts its row."""
        determined = self.count[sel] > max(self.orders)     # every channel determined
        confirming = determined & (self.passed[sel] < self.confirm)
        outside = np.any(innov * innov > self.gate2 * s, axis=1)
        self.passed[sel] += confirming & ~outside
        restart = np.zeros(self.batch, bool)
        restart[sel] = confirming & outside
        if restart.any():
            self.restarts[restart] += 1
            take = restart[sel]
            self.start(restart, t[take], y[take])
        self._all_ready = bool(self.ready.all())

    @property
    def ready(self) -> np.ndarray:
        """``(B,)`` True where the state is determined and confirmed (see :meth:`advance`)."""
        return self.passed >= self.confirm

    def state(self, tau: np.ndarray | float) -> np.ndarray:
        """``(B, C, 4)`` value and derivatives 1..3 at ``tau`` (s; scalar or ``(B,)``) after
        the newest sample (the model's extrapolation; derivatives beyond the order are 0)."""
        if np.ndim(tau) == 0:
            if tau == 0:
                return self.z.copy()
            f = self._extrapolation(float(tau))
            return np.matmul(self.z, f.T)
        tau = np.asarray(tau, float)
        f = np.zeros((len(tau), STATE, STATE))
        for a in range(STATE):
            for b in range(a, STATE):
                f[:, a, b] = tau ** (b - a) / math.factorial(b - a)
        return np.matmul(f[:, None], self.z[..., None])[..., 0]

    def _extrapolation(self, tau: float) -> np.ndarray:
        key = ("ahead", round(tau, 12))
        got = self._models.get(key)
        if got is None:
            got = transition(tau, STATE)
            if len(self._models) < _CACHE:
                self._models[key] = got
        return got


class LeaderMotionEstimator:
    """Motion of B vehicles from their stamped planar poses (module docstring): one
    :class:`PolynomialKalman` of the channels x, y, psi.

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
        self.filter = PolynomialKalman(
            self.batch, (position_order, position_order, yaw_order),
            std=(position_std, position_std, yaw_std),
            density=(position_density, position_density, yaw_density),
            floor=(noise_floor[0], noise_floor[0], noise_floor[1]),
            angular=(False, False, True), adaptive=adaptive_noise, noise_time=noise_time,
            initial_std=initial_std)
        self.t = np.full(self.batch, np.nan)
        self.samples = np.zeros(self.batch, dtype=int)
        self._all_seen = False

    @property
    def ready(self) -> np.ndarray:
        """``(B,)`` True where the filter is determined and confirmed: its state fits the last
        samples (module docstring)."""
        return self.filter.ready

    @property
    def all_ready(self) -> bool:
        """Every row :attr:`ready`."""
        return self.filter._all_ready

    @property
    def noise_std(self) -> np.ndarray:
        """``(B, 3)`` measurement noise sigma in use (x, y: m; psi: rad)."""
        return np.sqrt(self.filter.meas_var)

    def update(self, t: np.ndarray | float, poses: np.ndarray,
               valid: np.ndarray | None = None) -> np.ndarray:
        """Feed one sample per row: ``poses`` ``(B, 3)`` [x, y, psi] (m, m, rad, map) stamped
        ``t`` (s, scalar or ``(B,)``); rows with ``valid`` False skip it.

        Returns:
            ``(B,)`` bool: the rows that took the sample (stamp newer than the last, finite).
        """
        b = self.batch
        poses = np.asarray(poses, float).reshape(b, CHANNELS)
        if isinstance(t, (float, int)):
            t = np.full(b, float(t))
        else:
            t = np.broadcast_to(np.asarray(t, float), (b,))
        ok = np.isfinite(poses).all(axis=1) & np.isfinite(t)
        if valid is not None:
            ok &= np.asarray(valid, bool)
        ok &= ~(self.t >= t)                         # the stamp must increase (NaN: no sample)
        if ok.all() and self._all_seen:
            self.filter.advance(ok, t, poses, t - self.t)
            self.t = t
            self.samples += 1
            return ok
        first = ok & (self.samples == 0)
        later = ok & ~first
        if first.any():
            self.filter.start(first, t[first], poses[first])
        if later.all():
            self.filter.advance(later, t, poses, t - self.t)
        elif later.any():
            self.filter.advance(later, t[later], poses[later], (t - self.t)[later])
        self.t = np.where(ok, t, self.t)
        self.samples += ok
        self._all_seen = bool(self.samples.all())
        return ok

    def estimate(self, ahead: np.ndarray | float = 0.0) -> MotionEstimate:
        """The motion at ``t + ahead`` (s; scalar or ``(B,)``) extrapolated with the model
        (``ahead = 0``: at the newest sample). NaN rows before their first sample."""
        s = self.filter.state(ahead)
        if not self._all_seen:
            s[self.samples == 0] = np.nan
        return MotionEstimate.from_state(self.t + ahead, s)

"""The motion in a recorded pose stream: smoothed velocities, their statistics, and the vehicle
class they fit (ROS-free).

A recorded pose carries localisation noise (centimetres, hundredths of a radian). Differencing
consecutive poses turns it into velocity noise of sigma sqrt(2) / T: 1.4 m/s for 2 cm at 50 Hz,
more than a ground robot's top speed. :func:`fit_rates` instead fits a straight line to every
pose value over a window of +-``half_window`` s around each pose (local linear least squares on
the header stamps, so jittered stamps need no resampling; centred, hence unbiased under
constant acceleration) and takes its slope. The window never reaches across a gap: a recording
is fitted piece by piece. With the default window (+-0.5 s, at least +-2 periods) 2 cm of noise
leaves about 0.01 m/s at 50 Hz, 0.02 m/s at 10 Hz.

:func:`motion_stats` condenses a recording's motion (top speed, reversing, yaw rates, turning in
place, tightest radius at speed, lateral acceleration, pose rate) and :func:`detect_class` picks
the vehicle class whose envelope holds it: the class with the lowest top speed among those
whose limits the recording respects (a 10 % margin), or, when none does, the one it exceeds
least.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from formation_ctrl.vehicle_class import VehicleClass, class_names, load_vehicle_class

HALF_WINDOW = 0.5      # s, the fit window is +-max(HALF_WINDOW, 2 periods)
WINDOW_PERIODS = 2.0
MOVING = 0.05          # m/s: slower is "at rest" for the statistics
TURNING = 0.2          # rad/s: faster is "turning" (at rest: turning in place)
FIT_MARGIN = 1.1       # a recording fits a class when within 110 % of each of its limits
PERCENTILE = 99.0      # the "top" of a figure: its 99th percentile (robust to a stray pose)
NOISE_SIGMAS = 3.0     # a figure's noise allowance: standard deviations of its estimate


class Fit(NamedTuple):
    """What :func:`fit_rates` returns (``(N, m)`` arrays, ``(m,)`` noise)."""

    slope: np.ndarray      # the derivatives (units of the values per s)
    mean: np.ndarray       # the line at the window's mean time (the time the slope belongs to)
    slope_noise: np.ndarray  # typical standard deviation of a slope from the pose noise


def fit_rates(t: np.ndarray, values: np.ndarray, half_window: float,
              pieces: Sequence[tuple[int, int]] | None = None) -> Fit:
    """Time derivatives of ``values`` at the stamps ``t``: the slope of the least-squares line
    through the samples within +-``half_window`` s (of the same piece).

    Args:
        t: ``(N,)`` increasing stamps (s); values: ``(N, m)``.
        half_window: s.
        pieces: ``[(start, stop), ...]`` index ranges fitted separately (default one piece).

    Returns:
        :class:`Fit`: ``slope`` (0 where a window holds a single sample); ``mean``, the line's
        value at the window's mean time, the time the slope belongs to (the stamp itself for a
        centred window; earlier near the end of a piece); ``slope_noise``, the noise of the
        values (robust spread of the residuals about the lines) over the median
        sqrt(sum (t - t_mean)^2) of the windows.
    """
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    out, means = np.zeros_like(values), values.copy()
    residual, spread = np.zeros_like(values), np.full(len(t), np.nan)
    for start, stop in pieces or [(0, len(t))]:
        tt = t[start:stop] - t[start]
        vv = values[start:stop]
        lo = np.searchsorted(tt, tt - half_window, "left")
        hi = np.searchsorted(tt, tt + half_window, "right")

        def window_sum(a: np.ndarray) -> np.ndarray:
            c = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
            return c[hi] - c[lo]
        n = (hi - lo).astype(float)
        st, stt = window_sum(tt), window_sum(tt * tt)
        sx, stx = window_sum(vv), window_sum(tt[:, None] * vv)
        den = n * stt - st * st
        ok = (n >= 2) & (den > 1e-12 * np.maximum(n * stt, 1e-300))
        slope = np.zeros_like(vv)
        slope[ok] = (n[ok, None] * stx[ok] - st[ok, None] * sx[ok]) / den[ok, None]
        out[start:stop] = slope
        means[start:stop] = sx / n[:, None]
        residual[start:stop] = vv - means[start:stop] - slope * (tt - st / n)[:, None]
        spread[start:stop] = np.where(ok, np.sqrt(np.maximum(den, 0.0) / n), np.nan)
    mad = 1.4826 * np.median(np.abs(residual - np.median(residual, axis=0)), axis=0)
    typical = np.nanmedian(spread) if np.isfinite(spread).any() else np.inf
    return Fit(out, means, mad / typical)


def half_window(t: np.ndarray) -> float:
    """The fit half-window for stamps ``t`` (s): max(HALF_WINDOW, WINDOW_PERIODS median
    periods)."""
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return max(HALF_WINDOW, WINDOW_PERIODS * period)


def body_rates(t: np.ndarray, pose: np.ndarray,
               pieces: Sequence[tuple[int, int]] | None = None) -> np.ndarray:
    """``(N, 3)`` body velocity [u, v, r] (m/s, m/s, rad/s) at each pose of ``pose`` ``(N, 3)``
    [x, y, psi unwrapped] (stamps ``t`` s): :func:`fit_rates` of x, y, psi, the velocity
    rotated into the fitted heading of the time it belongs to (so a one-sided window at the
    end of a turn does not see a sideslip)."""
    return _body(fit_rates(t, pose, half_window(t), pieces))


def _body(fit: Fit) -> np.ndarray:
    rates, heading = fit.slope, fit.mean[:, 2]
    c, s = np.cos(heading), np.sin(heading)
    return np.column_stack([c * rates[:, 0] + s * rates[:, 1],
                            -s * rates[:, 0] + c * rates[:, 1], rates[:, 2]])


@dataclass(frozen=True)
class MotionStats:
    """Figures of a recording's motion (robust tops: 99th percentiles).

    Attributes:
        duration (s), rate (Hz, from the median period), distance (m, the fitted speed
            integrated: pose noise does not add to it).
        top_speed, top_reverse_speed (m/s, >= 0), top_yaw_rate (rad/s).
        top_yaw_rate_at_rest: the top yaw rate while slower than MOVING (rad/s; turning in
            place).
        share_at_rest: share of the time slower than MOVING.
        top_lateral_acceleration: |u r| (m/s^2).
        tightest_radius: the smallest |u / r| while moving at >= 1 m/s and turning (m; inf if
            never).
        speed_noise (m/s), yaw_rate_noise (rad/s): the standard deviations the pose noise
            leaves in the fitted speeds and yaw rates.
    """

    duration: float
    rate: float
    distance: float
    top_speed: float
    top_reverse_speed: float
    top_yaw_rate: float
    top_yaw_rate_at_rest: float
    share_at_rest: float
    top_lateral_acceleration: float
    tightest_radius: float
    speed_noise: float = 0.0
    yaw_rate_noise: float = 0.0

    def describe(self) -> str:
        """One line for a user."""
        parts = [f"{self.duration:.1f} s at {self.rate:.3g} Hz, {self.distance:.1f} m",
                 f"speed up to {self.top_speed:.2f} m/s", f"yaw rate up to "
                 f"{self.top_yaw_rate:.2f} rad/s"]
        if self.top_yaw_rate_at_rest > TURNING:
            parts.append(f"turns in place (at {self.top_yaw_rate_at_rest:.2f} rad/s)")
        if self.top_reverse_speed > MOVING:
            parts.append(f"reverses (at {self.top_reverse_speed:.2f} m/s)")
        if self.share_at_rest > 0.05:
            parts.append(f"at rest {100 * self.share_at_rest:.0f} % of the time")
        return ", ".join(parts)


def _top(values: np.ndarray) -> float:
    return float(np.percentile(values, PERCENTILE)) if len(values) else 0.0


def motion_stats(t: np.ndarray, pose: np.ndarray,
                 pieces: Sequence[tuple[int, int]] | None = None) -> MotionStats:
    """:class:`MotionStats` of poses ``(N, 3)`` [x, y, psi unwrapped] at stamps ``t`` (s)."""
    fit = fit_rates(t, pose, half_window(t), pieces)
    nu = _body(fit)
    u, r = nu[:, 0], nu[:, 2]
    speed = np.hypot(u, nu[:, 1])
    weight = np.gradient(t) if len(t) > 1 else np.ones(1)    # time share of each pose
    rest = speed < MOVING
    fast = (np.abs(u) >= 1.0) & (np.abs(r) > 1e-3)
    distance = float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t)))   # of the fit
    return MotionStats(
        duration=float(t[-1] - t[0]), rate=1.0 / float(np.median(np.diff(t))) if len(t) > 1
        else 0.0, distance=distance, top_speed=_top(speed), top_reverse_speed=_top(
            np.maximum(-u, 0.0)), top_yaw_rate=_top(np.abs(r)),
        top_yaw_rate_at_rest=_top(np.abs(r[rest])) if rest.any() else 0.0,
        share_at_rest=float(np.sum(weight[rest]) / np.sum(weight)),
        top_lateral_acceleration=_top(np.abs(u * r)),
        tightest_radius=float(np.percentile(np.abs(u[fast] / r[fast]), 100 - PERCENTILE))
        if fast.sum() >= 3 else float("inf"),
        speed_noise=float(max(fit.slope_noise[0], fit.slope_noise[1])),
        yaw_rate_noise=float(fit.slope_noise[2]))


def violations(stats: MotionStats, cls: VehicleClass, margin: float = FIT_MARGIN) -> list[str]:
    """What of a recording's motion lies outside a class's limits: by more than ``margin``
    times the limit plus three standard deviations of the estimate's noise."""
    out = []
    dv, dr = NOISE_SIGMAS * stats.speed_noise, NOISE_SIGMAS * stats.yaw_rate_noise
    for what, value, limit, slack in (
            ("speed", stats.top_speed, cls.max_speed, dv),
            ("reverse speed", stats.top_reverse_speed, cls.max_reverse_speed, dv + MOVING),
            ("yaw rate", stats.top_yaw_rate, cls.max_yaw_rate, dr),
            ("lateral acceleration", stats.top_lateral_acceleration,
             cls.max_lateral_acceleration, dv * dr)):
        if value > margin * limit + slack:
            out.append(f"{what} {value:.3g} > {limit:.3g}")
    if not cls.turns_in_place and stats.top_yaw_rate_at_rest > TURNING + dr:
        out.append(f"turns in place ({stats.top_yaw_rate_at_rest:.2f} rad/s at rest)")
    if stats.tightest_radius * margin < cls.min_turn_radius:
        out.append(f"turn radius {stats.tightest_radius:.3g} m < {cls.min_turn_radius:.3g} m")
    return out


@dataclass(frozen=True)
class ClassMatch:
    """The class a recording fits: ``cls``; ``fits`` False when no candidate holds it (then
    ``cls`` is the one it exceeds least); ``stats``; ``violations`` per candidate name."""

    cls: VehicleClass
    fits: bool
    stats: MotionStats
    violations: dict[str, list[str]]

    def describe(self) -> str:
        """One line: the class and why."""
        if self.fits:
            return f"class {self.cls.name} ({self.stats.describe()})"
        return (f"class {self.cls.name}, the nearest; no class holds this motion: "
                f"{'; '.join(self.violations[self.cls.name])} ({self.stats.describe()})")


def detect_class(stats: MotionStats, candidates: Sequence[str | VehicleClass] | None = None
                 ) -> ClassMatch:
    """The vehicle class of a recording with motion ``stats``: among ``candidates`` (default
    the shipped classes) the one with the lowest top speed whose limits hold the motion
    (:func:`violations` empty), else the one whose limits it exceeds least (the sum of the
    relative excesses of speed, yaw rate and lateral acceleration, plus one per capability it
    lacks)."""
    classes = [c if isinstance(c, VehicleClass) else load_vehicle_class(c)
               for c in (candidates or class_names())]
    if not classes:
        raise ValueError("no vehicle class to choose from")
    found = {c.name: violations(stats, c) for c in classes}
    fitting = [c for c in classes if not found[c.name]]
    if fitting:
        return ClassMatch(min(fitting, key=lambda c: c.max_speed), True, stats, found)

    def excess(c: VehicleClass) -> float:
        ratios = (stats.top_speed / c.max_speed, stats.top_yaw_rate / c.max_yaw_rate,
                  stats.top_lateral_acceleration / c.max_lateral_acceleration)
        return sum(max(0.0, x - 1.0) for x in ratios) + len(found[c.name])
    return ClassMatch(min(classes, key=excess), False, stats, found)

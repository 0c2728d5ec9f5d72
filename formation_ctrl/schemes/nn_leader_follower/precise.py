"""Leader-motion feed-forward, yaw-lag inverse and mid-step evaluation of law [5.18] (ROS-free).

The preset ``precise`` of :mod:`.controller` (parameters ``feedforward.*``, ``estimator.*``)
keeps the spec's law, NN and tuning laws and adds what a control engineer adds to it; the
derivation, the margins and the measurements are in ``docs/precision.md``.

1. **Leader motion, estimated.** :class:`formation_ctrl.leader_motion.LeaderMotionEstimator`
   (Kalman filters on the leader's stamped poses: x, y constant jerk, psi constant
   acceleration, pose noise estimated from the stream) gives p_L, psi_L, v_L (map), r_L and
   their derivatives. The law uses the filtered pose for f, e and x̄ (a 2 mrad heading noise is
   3 cm at the 15.7 m of the rear followers); the status keeps the measured one.
2. **Feed-forward, the NN learns the residual.** The leader term [5.4] of the estimated motion,

       Delta_ff = [ v_L . e_g ,  (v_L . e_g_perp) / d - r_L ],   e_g = [cos gamma, sin gamma],

   is added to the network: ``Delta_hat = Delta_ff + W^T sigma`` in [5.18]; the tuning laws are
   unchanged, so the NN learns Delta - Delta_ff. The sigma-mod floor of spec §14,
   ``||e|| = k_W ||W^T a|| / ||a||^2``, now scales with that residual (mm/s) instead of
   |Delta_1| ~ 30 m/s, so a moderate leakage (k_W = 0.1) costs nothing and forgets a start
   transient in 1/(F k_W) = 20 s.
3. **Mid-step evaluation.** The world holds [ū, r̄] over [t, t + Ts] (exact arc): the chord is
   ``Ts ū sinc(r̄ Ts/2) [cos, sin](psi + r̄ Ts/2)``. The law is evaluated a second time at
   ``t + Ts/2`` on predicted poses -- the leader by the estimator's model, the follower by the
   arc of the provisional command, ``f_d + (Ts/2) f_d_dot`` -- and ``ū = |c̄(t + Ts/2)|``. This
   removes the O(Ts) hold error ``Ts Delta_dot / (2k)`` of spec §14 (3.8 mm); O(Ts^2) is left.
4. **Yaw-lag inverse.** Filter [5.35], ``r̄ = wrap(psi_bar - psi_F)/T_d``, makes the heading
   follow psi_bar with the lag T_d (0.07 m lateral in the turns, spec §14). The feed-forward of
   the command's own rate,

       r̄ = psi_bar_dot + wrap(psi_bar - psi_F) / T_d,
       psi_bar_dot = 2 wrap(psi_bar(t + Ts/2) - psi_bar(t)) / Ts,

   turns the heading error eps = psi_bar - psi into ``eps_dot = -eps / T_d`` (it decays instead
   of being driven by psi_bar_dot). psi_bar_dot is the law's own prediction over the step, so
   it carries the leader's estimated acceleration and yaw acceleration and the follower's
   predicted motion, and no differentiated noise (both evaluations use the same
   measurements). With 3. and 4. the heading at the end of the step is
   ``2 psi_bar(t + Ts/2) - psi_bar(t) = psi_bar(t + Ts) + O(Ts^2)`` and the chord points along
   psi_bar(t + Ts/2).
5. **Stability** (:func:`lateral_loop_matrix`: the loop linearised about straight driving at
   speed U, small angles, lateral error y_e, the NN as an integral action on y_e of gain
   ``K_I ~ F ||a||^2 <= F (N2 + 1)``). Without 4. the loop is ``T_d s^3 + s^2 + k s + K_I``:
   ``K_I < k / T_d = 30`` (spec §14; 28.2 sampled at Ts = 0.01). With 4. the k-part of
   psi_bar_dot is fed forward; the NN part is not (its output is held over the step), so a
   limit remains: K_I < 36.3 (28.2 with an unknown one-step delay and a 10 ms yaw-rate lag).
   The preset's F = 0.5 gives K_I <= 5.5: a gain margin of 6.6 (5.1). With K_I = 5.5 the loop
   stays stable up to 28 steps (0.28 s) of unknown delay (engineered, F = 2: 2 steps).
6. **No new failure mode.** Limits, the heading hold below ``limits.speed_hold``, the flip
   alarm (on c̄_1 at t), the weight projections and the health monitor are untouched; the lead
   is added before the yaw-rate clamp.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.geometry import wrap
from formation_ctrl.leader_motion import LeaderMotionEstimator, MotionEstimate


class _ScalarMath:
    """The functions of the law on Python floats (one row: no array overhead)."""

    cos, sin, hypot, arctan2 = math.cos, math.sin, math.hypot, math.atan2

    @staticmethod
    def maximum(a: float, b: float) -> float:
        return a if a >= b else b

    @staticmethod
    def clip(a: float, lo: float, hi: float) -> float:
        return lo if a < lo else hi if a > hi else a

    @staticmethod
    def where(cond: bool, a: float, b: float) -> float:
        return a if cond else b

    @staticmethod
    def sinc(x: float) -> float:
        if x == 0.0:
            return 1.0
        y = math.pi * x
        return math.sin(y) / y

    @staticmethod
    def wrap(a: float) -> float:
        return math.atan2(math.sin(a), math.cos(a))


class _ArrayMath:
    """The same functions on ``(B,)`` arrays."""

    cos, sin, hypot, arctan2 = np.cos, np.sin, np.hypot, np.arctan2
    maximum, clip, where, sinc = np.maximum, np.clip, np.where, np.sinc
    wrap = staticmethod(wrap)


def _leader_term(m: Any, d: Any, gamma: Any, vx: Any, vy: Any, rate: Any) -> tuple[Any, Any]:
    c, s = m.cos(gamma), m.sin(gamma)
    return vx * c + vy * s, (-vx * s + vy * c) / d - rate


def leader_term_ff(d: np.ndarray, gamma: np.ndarray, velocity: np.ndarray,
                   yaw_rate: np.ndarray) -> np.ndarray:
    """Delta ``(B, 2)`` of [5.4] from the leader's inertial velocity ``(B, 2)`` (m/s) and yaw rate
    ``(B,)``: ``[v_L . e_gamma, (v_L . e_gamma_perp) / d - r_L]`` (equals
    :func:`formation_ctrl.geometry.leader_term` with the body velocity)."""
    return np.stack(_leader_term(_ArrayMath, d, gamma, velocity[:, 0], velocity[:, 1],
                                 yaw_rate), axis=1)


def _law(m: Any, d: Any, gamma: Any, e: tuple, lead: tuple, fd_dot: tuple, k: Any,
         nn: tuple, d_min: float) -> tuple:
    """Law [5.18] with ``Delta_hat = Delta(v_L_hat, r_L_hat) + Delta_NN`` and inversion [5.6]
    on columns (floats or ``(B,)`` arrays): e, fd_dot, nn = (distance, bearing) parts, lead =
    (vx, vy, r) of the leader (map). Returns ``(c1, c2, ff1, ff2, speed, heading)``."""
    dd = m.maximum(d, d_min)
    ff1, ff2 = _leader_term(m, dd, gamma, lead[0], lead[1], lead[2])
    c1 = -(fd_dot[0] + k * e[0] - ff1 - nn[0])
    c2 = -(fd_dot[1] + k * e[1] - ff2 - nn[1]) * dd
    return c1, c2, ff1, ff2, m.hypot(c1, c2), m.wrap(m.arctan2(c2, c1) + gamma)


def _geometry(m: Any, leader: tuple, own: tuple, f_d: tuple) -> tuple:
    """``(d, gamma, e)`` of the leader at (x, y, psi), the follower at (x, y), the command
    f_d = (d, phi): distance (m), LOS angle (rad), e = f_d - f (phi wrapped)."""
    dx, dy = leader[0] - own[0], leader[1] - own[1]
    d, gamma = m.hypot(dx, dy), m.arctan2(dy, dx)
    return d, gamma, (f_d[0] - d, m.wrap(f_d[1] - m.wrap(gamma - leader[2])))


def predictive_command(m: Any, c: Mapping[str, Any], own: tuple, psi_f: Any, geometry: tuple,
                       lead_now: tuple, lead_half: tuple, f_d: tuple, fd_dot: tuple, k: Any,
                       nn: tuple, psi_held: Any, rate_ff: Any) -> tuple:
    """The precise command on columns (floats for one row, ``(B,)`` arrays for a batch): law
    [5.18] with the feed-forward at t, the heading held below ``speed_hold``, then (module
    docstring, 3. and 4.) the law at t + dt/2 on the predicted leader ``lead_half`` (x, y, psi,
    vx, vy, r) and own position (the arc of the provisional command).

    Args:
        c: the constants d_min, speed_hold, dt, td, r_max, mid_step, heading_rate.
        geometry: (d, gamma, e) at t (filtered leader); lead_now = (vx, vy, r) at t.

    Returns:
        ``(u_raw, r_raw, (c1, c2), psi_bar, hold, (delta1, delta2), rate_ff)``.
    """
    d, gamma, e = geometry
    c1, c2, ff1, ff2, speed, heading = _law(m, d, gamma, e, lead_now, fd_dot, k, nn,
                                            c["d_min"])
    hold = speed < c["speed_hold"]
    psi_bar = m.where(hold, psi_held, heading)
    r_lag = m.wrap(psi_bar - psi_f) / c["td"]
    u_raw, r_raw = speed, r_lag
    if c["mid_step"] or c["heading_rate"]:
        dt = c["dt"]
        tau = 0.5 * dt
        th = m.clip(r_lag + rate_ff, -c["r_max"], c["r_max"]) * tau
        arc = (tau * speed) * m.sinc(th / (2.0 * math.pi))
        mid = psi_f + 0.5 * th
        own_half = (own[0] + arc * m.cos(mid), own[1] + arc * m.sin(mid))
        fd_half = (f_d[0] + tau * fd_dot[0], m.wrap(f_d[1] + tau * fd_dot[1]))
        d_h, gamma_h, e_h = _geometry(m, lead_half, own_half, fd_half)
        half = _law(m, d_h, gamma_h, e_h, lead_half[3:], fd_dot, k, nn, c["d_min"])
        if c["mid_step"]:
            u_raw = half[4]
        if c["heading_rate"]:          # no lead where a heading is held (undefined at rest)
            held = hold | (half[4] < c["speed_hold"])
            rate_ff = m.where(held, 0.0, 2.0 * m.wrap(half[5] - psi_bar) / dt)
        else:
            rate_ff = 0.0 * r_lag
        r_raw = r_lag + rate_ff
    return u_raw, r_raw, (c1, c2), psi_bar, hold, (ff1 + nn[0], ff2 + nn[1]), rate_ff


class PrecisionLayer:
    """Leader-motion estimate and the predictive evaluation of the law for a batch."""

    def __init__(self, batch: int, p: Mapping[str, Any]) -> None:
        self.estimator = LeaderMotionEstimator(
            batch, position_order=p["estimator.position_order"],
            yaw_order=p["estimator.yaw_order"], position_std=p["estimator.position_noise"],
            yaw_std=p["estimator.yaw_noise"], position_density=p["estimator.position_density"],
            yaw_density=p["estimator.yaw_density"], adaptive_noise=p["estimator.adaptive_noise"],
            noise_floor=(p["estimator.noise_floor_position"], p["estimator.noise_floor_yaw"]))
        self.load(p)
        self.rate_ff = np.zeros(batch)
        self.lever = np.zeros(batch)    # m: a point this far ahead of the pivot (path slots)
        self.ready = np.zeros(batch, dtype=bool)
        self.all_ready = False
        self._ones = np.ones(batch, dtype=bool)
        self.t_prev: float | None = None
        self.measured = np.zeros((batch, 3))
        self.motion: MotionEstimate | None = None

    def load(self, p: Mapping[str, Any]) -> None:
        self.ff_leader = p["feedforward.leader"]
        self.mid_step = p["feedforward.mid_step"]
        self.heading_rate = p["feedforward.heading_rate"]
        self.t_o = p["filter.heading_correction"]
        # a path slot's virtual leader (d ahead of the slot, along the path's direction there)
        # swings across its heading at d r and, on an outer offset, drives faster than the
        # leader: its surge is bounded by the follower's own top speed
        path = p["slot.kind"] == "path"
        self.bounds = ((p["estimator.reverse_max"],
                        max(p["estimator.speed_max"], p["limits.speed_max"]) if path
                        else p["estimator.speed_max"], p["estimator.yaw_rate_max"])
                       if p["estimator.along_heading"] else None)
        self._consts = {"d_min": p["limits.distance_min"], "speed_hold": p["limits.speed_hold"],
                        "dt": p["dt"], "td": p["filter.yaw_time_constant"],
                        "r_max": p["limits.yaw_rate_max"], "mid_step": self.mid_step,
                        "heading_rate": self.heading_rate}

    def observe(self, t: float, leader: np.ndarray) -> np.ndarray:
        """Feed the measured leader ``(B, 3)``; returns the leader the law uses ``(B, 3)``:
        the filtered pose where the estimate is ready, else the measured one (and no motion:
        the NN alone, as without feed-forward)."""
        self.estimator.update(t, leader)
        self.all_ready = self.estimator.all_ready
        self.ready = self._ones if self.all_ready else self.estimator.ready
        self.measured = leader
        self.motion = self._bounded(self._gated(self.estimator.estimate()))
        return self.motion.planar()

    def _bounded(self, m: MotionEstimate) -> MotionEstimate:
        """``m`` within the leader's class (``estimator.along_heading``): surge u along the
        estimated heading in [-reverse_max, speed_max], the yaw rate r within +-yaw_rate_max,
        sideways only ``lever`` r (a path slot's virtual leader, :attr:`lever` ahead of the
        slot that moves along the path; 0 for the leader itself), the acceleration's normal
        part u r + lever r_dot (map frame). A filter lags a stop and overshoots it (a
        constant-jerk model predicts the deceleration going on), and a noisy stream reads as
        sideways motion: bounded, a stopping car is estimated standing, not reversing at
        0.2 m/s."""
        if self.bounds is None:
            return m
        reverse, top, r_max = self.bounds
        c, s = np.cos(m.yaw), np.sin(m.yaw)
        u = np.clip(m.velocity[:, 0] * c + m.velocity[:, 1] * s, -reverse, top)
        r = np.clip(m.yaw_rate, -r_max, r_max)
        w = self.lever * r
        a_t = m.acceleration[:, 0] * c + m.acceleration[:, 1] * s
        a_n = u * r + self.lever * m.yaw_acceleration
        return MotionEstimate(
            m.t, m.position, m.yaw, np.column_stack([u * c - w * s, u * s + w * c]), r,
            np.column_stack([a_t * c - a_n * s, a_t * s + a_n * c]), m.yaw_acceleration,
            m.jerk, m.yaw_jerk)

    def _gated(self, m: MotionEstimate) -> MotionEstimate:
        """``m`` with the rows whose estimate is not ready replaced by the measured pose at
        rest."""
        if self.all_ready:
            return m
        keep = self.ready
        z2 = np.zeros_like(m.velocity)
        z1 = np.zeros_like(m.yaw_rate)
        return MotionEstimate(
            m.t, np.where(keep[:, None], m.position, self.measured[:, 0:2]),
            np.where(keep, m.yaw, self.measured[:, 2]),
            np.where(keep[:, None], m.velocity, z2), np.where(keep, m.yaw_rate, z1),
            np.where(keep[:, None], m.acceleration, z2), np.where(keep, m.yaw_acceleration, z1),
            np.where(keep[:, None], m.jerk, z2), np.where(keep, m.yaw_jerk, z1))

    def own_heading(self, t: float, psi_f: np.ndarray, psi: np.ndarray, r: np.ndarray,
                    dt: float) -> np.ndarray:
        """psi_F ``(B,)`` for the step at t: advanced (it was integrated over ``dt`` after the
        previous step) over the rest of the actual interval with the yaw rate ``r`` held since
        (a lost own pose means the world held it longer), then pulled to the measured heading
        ``psi`` with the time constant T_o (``filter.heading_correction``; an unmodelled
        yaw-rate lag or a lost command otherwise stays as a heading offset)."""
        if self.t_prev is not None and t > self.t_prev:
            h = t - self.t_prev
            scalar = len(psi_f) == 1
            m = _ScalarMath if scalar else _ArrayMath
            pf, ps, rr = (psi_f.item(0), psi.item(0), r.item(0)) if scalar else (psi_f, psi, r)
            pf = pf + (h - dt) * rr
            if self.t_o > 0.0:
                pf = pf + min(1.0, h / self.t_o) * m.wrap(ps - pf)
            pf = m.wrap(pf)
            psi_f = np.array([pf]) if scalar else pf
        self.t_prev = t
        return psi_f

    def motion_rows(self) -> np.ndarray:
        """``(B, 6)`` the leader's estimated [vx, vy, r, ax, ay, r_dot] (map; m/s, rad/s,
        m/s^2, rad/s^2) at the last step (the status field ``reference_motion_estimate``)."""
        m = self.motion
        if m is None:
            return np.full((self.estimator.batch, 6), np.nan)
        return np.column_stack([m.velocity, m.yaw_rate, m.acceleration, m.yaw_acceleration])

    def motion_row(self, i: int) -> list[float]:
        """Row ``i`` of :meth:`motion_rows` as a list."""
        return [float(v) for v in self.motion_rows()[i]]

    def command(self, own: np.ndarray, psi_f: np.ndarray, geometry: tuple, f_d: np.ndarray,
                fd_dot: np.ndarray, k_n: np.ndarray, delta_nn: np.ndarray,
                psi_held: np.ndarray) -> tuple[np.ndarray, ...]:
        """The law with the feed-forward (:func:`predictive_command`) for the batch: own
        ``(B, 3)``, the yaw filter's psi_F, geometry (d, gamma, e ``(B, 2)``) at t, f_d,
        fd_dot, delta_nn ``(B, 2)``, k_n and the held heading ``(B,)``. Returns ``(u_raw, r_raw,
        cbar, psi_bar, hold, delta_hat)`` arrays; one row is computed on floats."""
        now = self.motion
        half = (self._bounded(self._gated(self.estimator.estimate(0.5 * self._consts["dt"])))
                if self.mid_step or self.heading_rate else now)
        d, gamma, e = geometry
        scalar = len(psi_f) == 1
        if scalar:          # floats: own, psi_F, geometry, leader now / half, f_d, NN, held
            ox, oy, _ = own[0].tolist()
            (e1, e2), (fd1, fd2), (fdd1, fdd2), (n1, n2) = (
                e[0].tolist(), f_d[0].tolist(), fd_dot[0].tolist(), delta_nn[0].tolist())
            (vx, vy), (hx, hy), (hvx, hvy) = (now.velocity[0].tolist(),
                                              half.position[0].tolist(),
                                              half.velocity[0].tolist())
            cols = [ox, oy, psi_f.item(0), d.item(0), gamma.item(0), e1, e2, vx, vy,
                    now.yaw_rate.item(0), hx, hy, half.yaw.item(0), hvx, hvy,
                    half.yaw_rate.item(0), fd1, fd2, fdd1, fdd2, k_n.item(0), n1, n2,
                    psi_held.item(0), self.rate_ff.item(0)]
        else:
            cols = [own[:, 0], own[:, 1], psi_f, d, gamma, e[:, 0], e[:, 1],
                    now.velocity[:, 0], now.velocity[:, 1], now.yaw_rate, half.position[:, 0],
                    half.position[:, 1], half.yaw, half.velocity[:, 0], half.velocity[:, 1],
                    half.yaw_rate, f_d[:, 0], f_d[:, 1], fd_dot[:, 0], fd_dot[:, 1], k_n,
                    delta_nn[:, 0], delta_nn[:, 1], psi_held, self.rate_ff]
        m = _ScalarMath if scalar else _ArrayMath
        u, r, cbar, psi_bar, hold, dhat, rate_ff = predictive_command(
            m, self._consts, cols[0:2], cols[2], (cols[3], cols[4], cols[5:7]), cols[7:10],
            cols[10:16], cols[16:18], cols[18:20], cols[20], cols[21:23], cols[23], cols[24])
        if scalar:
            self.rate_ff = np.array([rate_ff])
            return (np.array([u]), np.array([r]), np.array([cbar]), np.array([psi_bar]),
                    np.array([hold]), np.array([dhat]))
        self.rate_ff = rate_ff
        return u, r, np.stack(cbar, axis=1), psi_bar, hold, np.stack(dhat, axis=1)


def lateral_loop_matrix(k: float, td: float, ts: float, k_i: float, speed: float,
                        delay: int = 0, lead: bool = True, lag: float = 0.0) -> np.ndarray:
    """State matrix of the sampled lateral loop (point 5 of the module docstring).

    Linearised about straight driving at ``speed`` U (m/s), small angles; the slot on the
    x axis. State ``[y, psi, psi_F, I, r_act, y(k-1) ... y(k-delay)]``: lateral position (m),
    heading (rad), the yaw filter's heading, the NN's integral action (m/s, ``I += Ts K_I
    y_e``, y_e = -y), the realised yaw rate behind a first-order ``lag`` (s), and the
    measurement delay line. Per step: ``psi_bar = (-k y_m + I)/U`` from the measured (delayed)
    ``y_m``; ``r = psi_bar/T_d - psi_F/T_d`` plus, with ``lead``, the predicted rate
    ``-k psi_F`` (the k-part of psi_bar_dot); the plant is the world's lag unicycle.
    The mode psi - psi_F (an offset the filter never sees) has the eigenvalue 1 exactly.
    """
    n = 5 + delay
    e = np.eye(n)
    y_m = e[4 + delay] if delay else e[0]
    psi_bar = (-k * y_m + e[3]) / speed
    r = (psi_bar - e[2]) / td + (-k * e[2] if lead else 0.0)
    decay = np.exp(-ts / lag) if lag > 0 else 0.0
    gain = lag * (1.0 - decay) / ts if lag > 0 else 0.0
    r_mean = r + (e[4] - r) * gain
    a = np.zeros((n, n))
    a[0] = e[0] + ts * speed * (e[1] + 0.5 * ts * r_mean)
    a[1] = e[1] + ts * r_mean
    a[2] = e[2] + ts * r
    a[3] = e[3] - ts * k_i * y_m
    a[4] = r + (e[4] - r) * decay
    for j in range(delay):
        a[5 + j] = e[0] if j == 0 else e[4 + j]
    return a


def spectral_radius(a: np.ndarray) -> float:
    """Largest |eigenvalue| of ``a`` apart from the exact 1 of the psi - psi_F mode."""
    ev = np.linalg.eigvals(a)
    ev = ev[np.abs(ev - 1.0) > 1e-9]
    return float(np.max(np.abs(ev)))


def integrator_limit(k: float, td: float, ts: float, speed: float, delay: int = 0,
                     lead: bool = True, lag: float = 0.0, k_i_max: float = 1e5) -> float:
    """Largest NN integral gain K_I (1/s^2) for which :func:`lateral_loop_matrix` is stable
    (bisection; ``inf`` when stable up to ``k_i_max``)."""
    def stable(k_i: float) -> bool:
        return spectral_radius(lateral_loop_matrix(k, td, ts, k_i, speed, delay, lead,
                                                   lag)) < 1.0
    if stable(k_i_max):
        return float("inf")
    lo, hi = 0.0, k_i_max
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo

"""The batched core of the NN adaptive leader-follower controller: B independent followers
stepped together (the law, the adaptation, the filters, the resync after a gap; see
:mod:`.controller` for the law and the decisions where the spec is silent). ROS-free.

Arrays carry a leading batch axis B (followers and/or Monte-Carlo runs).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.geometry import wrap
from formation_ctrl.leader_path import LeaderPath
from formation_ctrl.params import check_update
from formation_ctrl.schemes.nn_leader_follower.params import PARAMETERS, resolve_params
from formation_ctrl.schemes.nn_leader_follower.precise import PrecisionLayer
from formation_ctrl.slots import distance_bearing_slot

PI = math.pi
BLIND_GAP = 0.1      # s: a longer gap was a blind drive (the vehicle stopped turning, >= 0.1 s)
REJOIN_SPEED = 5.0   # m/s: closing speed of the command filter towards the slot after one
N_IN = 8  # [1, d, phi, d(t-Ts), phi(t-Ts), wrap(psi - psi_L), c1(t-Ts), c2(t-Ts)]

def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def _sum1(a: np.ndarray) -> np.ndarray:
    return np.add.reduce(a, axis=1)


def _sum2(a: np.ndarray) -> np.ndarray:
    return np.add.reduce(a, axis=2)


def _project(weights: np.ndarray, bound: float) -> np.ndarray:
    """Rows of ``weights (B, m, n)`` whose Frobenius norm exceeds ``bound`` scaled back onto
    the ball of that radius (projection of robust adaptive control: the estimate cannot run
    away, whatever the gains); rows inside the ball are returned untouched (bit for bit)."""
    if bound <= 0.0:
        return weights
    norm = np.sqrt(_sum1(_sum2(weights * weights)))
    outside = norm > bound
    if not outside.any():
        return weights
    scale = np.where(outside, bound / np.where(outside, norm, 1.0), 1.0)
    return weights * scale[:, None, None]


class NNAdaptiveBatch:
    """B independent NN adaptive followers sharing one parameter set (vectorised).

    Args:
        params: parameter dict (resolved with :func:`resolve_params`); ``spec.*`` gives the
            default command of every row.
        specs: optional ``(B, 2)`` commands f_c = [d_c (m), phi_c (rad)] per row.
        batch: B when ``specs`` is None.
        seeds: optional per-row V_hat seeds (default ``nn.seed`` for every row).

    State after each :meth:`step` (arrays with leading B): ``V`` (B, 8, N2), ``W`` (B, N2+1, 2),
    ``f_d`` (B, 2), ``psi_f`` (B,), and the last-step signals ``f``, ``e``, ``delta_hat``,
    ``k_n``, ``cbar``, ``u``, ``r``, ``psi_bar``, ``u_sat``, ``r_sat``, ``d_clamped``, ``flip``,
    ``position_error``.
    """

    def __init__(self, params: Mapping[str, Any], specs: np.ndarray | None = None,
                 batch: int = 1, seeds: Sequence[int] | None = None) -> None:
        p = resolve_params(params)
        self.params = p
        if specs is None:
            specs = np.tile([p["spec.distance"], p["spec.bearing"]], (batch, 1))
        specs = np.array(specs, dtype=float).reshape(-1, 2)
        b = len(specs)
        self.batch = b
        self.precision = PrecisionLayer(b, p) if p["feedforward.leader"] else None
        self.paths = ([LeaderPath(p["slot.path_step"]) for _ in range(b)]
                      if p["slot.kind"] == "path" else None)
        self.slot_xy = np.full((b, 2), np.nan)      # path slots: slot (m, map), last step
        self.slot_tangent = np.full((b, 2), np.nan)  # and the path's direction there
        self._set_specs(specs)
        self._load(p)
        n2 = p["nn.hidden"]
        self.V = np.zeros((b, N_IN, n2))
        if p["nn.init"] == "uniform":
            seeds = [p["nn.seed"]] * b if seeds is None else list(seeds)
            for i, s in enumerate(seeds):
                rng = np.random.default_rng(s)
                self.V[i] = rng.uniform(-p["nn.init_range"], p["nn.init_range"], (N_IN, n2))
        self.W = np.zeros((b, n2 + 1, 2))
        self.started = False
        self.t_last = math.nan          # scenario time of the previous step (s)
        self.blind = np.zeros(b, dtype=bool)        # rows whose next step replans (a blind drive)
        self.adapt_from = np.full(b, -np.inf)       # after one: no weight update before (s)
        self.recovering = np.zeros(b, dtype=bool)   # rows recovering from one (no update)
        self.rejoining = np.zeros(b, dtype=bool)    # rows closing in on the slot after one
        self.filter_on = False
        self.f_d = np.zeros((b, 2))
        self.f_prev = np.zeros((b, 2))
        self.cbar_prev = np.zeros((b, 2))
        self.psi_f = np.zeros(b)
        self.psi_bar = np.zeros(b)
        self.xbar = np.zeros((b, N_IN))
        self.xbar[:, 0] = 1.0
        self.steps_flip = np.zeros(b, dtype=int)
        nan2 = np.full((b, 2), np.nan)
        self.f, self.e, self.delta_hat, self.cbar, self.fd_dot = (nan2.copy() for _ in range(5))
        self.k_n = np.full(b, np.nan)
        self.u = np.zeros(b)
        self.r = np.zeros(b)
        self._poses: tuple[np.ndarray, np.ndarray] | None = None
        self.u_sat = self.r_sat = self.d_clamped = self.flip = np.zeros(b, dtype=bool)

    def _load(self, p: Mapping[str, Any]) -> None:
        """Cache the runtime-changeable scalars as attributes (lean step)."""
        self.dt = p["dt"]
        self.law = p["law"]
        self.k1, self.k2, self.k3 = p["gain.k1"], p["gain.k2"], p["gain.k3"]
        self.G, self.F, self.kV, self.kW = p["nn.G"], p["nn.F"], p["nn.kV"], p["nn.kW"]
        self.emod = p["nn.modification"] == "e"
        self.freeze = p["nn.freeze_on_saturation"]
        self.v_bound, self.w_bound = p["nn.weight_bound_V"], p["nn.weight_bound_W"]
        self.sd = 1.0 / p["nn.input_scale_distance"]
        self.sc = 1.0 / p["nn.input_scale_cbar"]
        self.tc, self.td = p["filter.command_time_constant"], p["filter.yaw_time_constant"]
        self.inv_tc = 1.0 / self.tc
        self.dt_g, self.dt_f = self.dt * self.G, self.dt * self.F
        self.u_min, self.u_max = p["limits.speed_min"], p["limits.speed_max"]
        self.r_max, self.d_min = p["limits.yaw_rate_max"], p["limits.distance_min"]
        self.u_hold = p["limits.speed_hold"]
        self.u_back = p["limits.reverse_speed"]
        if self.precision is not None:
            self.precision.load(p)

    def update_params(self, changed: Mapping[str, Any]) -> None:
        """Runtime change of a subset of the parameters (spec, gains, filters, limits).

        ``spec.distance`` / ``spec.bearing`` set the command of every row; the command filter
        then moves f_d smoothly. The network's structure and its learned state are fixed after
        the start (``runtime`` false). Everything is validated first; on error nothing changes.

        Raises:
            ParameterError: unknown/invalid value, or a parameter that is not ``runtime``.
        """
        check_update(PARAMETERS, self.params, changed)
        new = resolve_params({**self.params, **dict(changed)})
        if "spec.distance" in changed or "spec.bearing" in changed:
            f_c = self.spec.copy()
            if "spec.distance" in changed:
                f_c[:, 0] = new["spec.distance"]
            if "spec.bearing" in changed:
                f_c[:, 1] = new["spec.bearing"]
            self._set_specs(f_c)
        self.params = new
        self._load(new)

    def step(self, t: float, leader: np.ndarray, own: np.ndarray,
             leader_velocity: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One control step at scenario time t (s).

        Args:
            leader: ``(B, 3)`` leader planar states [x, y, psi] (m, m, rad), inertial.
            own: ``(B, 3)`` follower planar states.
            leader_velocity: ``(B, 3)`` true leader body velocity [u, v, r]; required by the
                ``true_delta`` law only (comparison baseline), ignored otherwise.

        Returns:
            ``(u, r)``, each ``(B,)``: surge (m/s) and yaw rate (rad/s) to hold over [t, t+dt].
        """
        if self.paths is not None:
            leader = self._path_leaders(leader)
        measured_leader = leader
        if self.precision is not None:
            leader = self.precision.observe(t, leader)
            if self.started:
                self.psi_f = self.precision.own_heading(t, self.psi_f, own[:, 2], self.r,
                                                        self.dt)
        lx, ly, lpsi = leader[:, 0], leader[:, 1], leader[:, 2]
        psi = own[:, 2]
        dx = lx - own[:, 0]
        dy = ly - own[:, 1]
        d = np.hypot(dx, dy)
        gamma = np.arctan2(dy, dx)
        phi = wrap(gamma - lpsi)
        b = self.batch
        f = np.empty((b, 2))
        f[:, 0] = d
        f[:, 1] = phi
        if not self.started:
            self.started = True
            self.f_d = f.copy()
            self.f_prev = f.copy()
            self.psi_f = psi.copy()
            self.psi_bar = psi.copy()
            # a controller (re)started mid-run (t >= 0) warms up for preinit.time from now
            self.filter_start = 0.0 if t < 0 else t + self.params["preinit.time"]
        gap = round((t - self.t_last) / self.dt) if math.isfinite(self.t_last) else 1
        self.t_last = t
        if gap > 1:
            self._resync(gap, f, psi)
        if self.blind.any():
            self._replan(t, f, psi)
        if not self.filter_on and t >= self.filter_start - 1e-9:
            self.filter_on = True
            self.f_d = f.copy()
            self.rejoining[:] = self.filter_start > 0.0   # (re)started mid-run: closes in gently
        fd0, fd1 = self.f_d[:, 0], self.f_d[:, 1]
        # angle differences wrapped together: e_phi, f_c - f_d bearing, psi - psi_L
        ang = np.empty((3, b))
        ang[0] = fd1 - phi
        ang[1] = self.f_c[:, 1] - fd1
        ang[2] = psi - lpsi
        ang = wrap(ang)
        e = np.empty((b, 2))
        e[:, 0] = fd0 - d
        e[:, 1] = ang[0]
        if self.filter_on:
            fdd = self.f_c - self.f_d
            fdd[:, 1] = ang[1]
            fdd *= self.inv_tc
            if self.rejoining.any():
                fdd = self._rejoin_rate(fdd, d)
        else:
            fdd = np.zeros((b, 2))
        # NN input x̄ (8) and forward pass
        x = self.xbar
        x[:, 1] = d * self.sd
        x[:, 2] = phi
        x[:, 3] = self.f_prev[:, 0] * self.sd
        x[:, 4] = self.f_prev[:, 1]
        x[:, 5] = ang[2]
        x[:, 6:8] = self.cbar_prev * self.sc
        law = self.law
        if law == "nn":
            V, W = self.V, self.W
            z = np.matmul(x[:, None, :], V)[:, 0, :]
            s = _sigmoid(z)
            ds = s * (1.0 - s)
            wb = W[:, 1:, :]
            dhat = W[:, 0, :] + np.matmul(s[:, None, :], wb)[:, 0, :]
            dsz = ds * z
            ws2 = _sum1(_sum2(wb * wb) * (ds * ds))
            k_n = self.k1 + self.k2 * _sum1(x * x) * ws2 + self.k3 * _sum1(dsz * dsz)
        elif law == "true_delta":
            if leader_velocity is None:
                raise ValueError("law 'true_delta' needs the leader's true velocity "
                                 "(comparison baseline only)")
            nu = np.asarray(leader_velocity, dtype=float).reshape(-1, 3)
            c, sn = np.cos(phi), np.sin(phi)
            dhat = np.empty((b, 2))
            dhat[:, 0] = nu[:, 0] * c + nu[:, 1] * sn
            dhat[:, 1] = (-nu[:, 0] * sn + nu[:, 1] * c) / d - nu[:, 2]
            k_n = np.full(b, self.k1)
        else:
            dhat = np.zeros((b, 2))
            k_n = np.full(b, self.k1)
        # control law [5.18] and inversion [5.6]
        if self.precision is None:
            g = fdd + k_n[:, None] * e - dhat
            cbar = -g
            cbar[:, 1] *= np.maximum(d, self.d_min)
            c1, c2 = cbar[:, 0], cbar[:, 1]
            u_raw = np.hypot(c1, c2)
            psi_bar = wrap(np.arctan2(c2, c1) + gamma)
            hold = u_raw < self.u_hold
            psi_bar = np.where(hold, self.psi_bar, psi_bar)
            r_raw = wrap(psi_bar - self.psi_f) / self.td
        else:
            u_raw, r_raw, cbar, psi_bar, hold, dhat = self._precise_command(
                leader, own, d, gamma, e, fdd, k_n, dhat)
            c1 = cbar[:, 0]
        r = np.minimum(np.maximum(r_raw, -self.r_max), self.r_max)
        u_min = self.u_min if self.u_back == 0.0 else np.where(hold, -self.u_back, self.u_min)
        u = np.minimum(np.maximum(u_raw, u_min), self.u_max)
        u_sat = u != u_raw
        r_sat = r != r_raw
        # tuning laws [5.19] / [5.33]-[5.34], one explicit Euler step (held after a gap)
        if self.recovering.any():
            self.recovering &= (u_sat | r_sat) | (t < self.adapt_from)
        adapt = ~(self.recovering | u_sat | r_sat) if self.freeze else ~self.recovering
        if law == "nn" and adapt.any():
            if self.emod:
                m = np.hypot(e[:, 0], e[:, 1])[:, None, None]
            else:
                m = 1.0
            ews = ds * np.matmul(wb, e[:, :, None])[:, :, 0]
            dv = x[:, :, None] * ews[:, None, :] + (self.kV * m) * V
            a = np.empty((b, W.shape[1]))
            a[:, 0] = 1.0
            a[:, 1:] = s - dsz
            dw = a[:, :, None] * e[:, None, :] + (self.kW * m) * W
            if not adapt.all():
                dv = dv * adapt[:, None, None]
                dw = dw * adapt[:, None, None]
            self.V = _project(V - self.dt_g * dv, self.v_bound)
            self.W = _project(W - self.dt_f * dw, self.w_bound)
        # command filter [5.36] (Euler), delayed inputs, yaw filter [5.35]
        if self.filter_on:
            f_d = self.f_d + self.dt * fdd
            ang2 = np.empty((2, b))
            ang2[0] = f_d[:, 1]
            ang2[1] = self.psi_f + self.dt * r
            ang2 = wrap(ang2)
            f_d[:, 1] = ang2[0]
            self.f_d = f_d
            self.psi_f = ang2[1]
        else:
            self.psi_f = wrap(self.psi_f + self.dt * r)
        self.f_prev = f
        self.cbar_prev = cbar
        self.psi_bar = psi_bar
        # last-step signals (status)
        self.f, self.e, self.delta_hat, self.k_n = f, e, dhat, k_n
        self.cbar, self.fd_dot = cbar, fdd
        self.u, self.r, self.u_sat, self.r_sat = u, r, u_sat, r_sat
        self.d_clamped = d < self.d_min
        self.flip = (c1 <= 0.0) & ~hold
        self.steps_flip = self.steps_flip + self.flip
        self._poses = (measured_leader, own)
        return u, r

    def _set_specs(self, specs: np.ndarray) -> None:
        """The commanded specifications ``(B, 2)`` [d (m), phi (rad)] (:attr:`spec`). Rigid
        slots: f_c = spec. Path slots (``slot.kind`` path): the body offset of the spec,
        ``[x, y] = -d [cos phi, sin phi]``, is placed on the leader's travelled path
        (:mod:`formation_ctrl.leader_path`), and the law tracks ``f_c = [l, 0]`` behind a
        virtual leader l (``slot.path_lead``, default d) ahead of that slot along the path's
        direction there (:meth:`_path_leaders`): its slot is the path slot. The virtual
        leader swings across the path at l times the path's turn rate where the slot passes a
        corner: a short lead (half the spacing) swings it less (a robot that turned in place
        leaves a corner rounded over only 2 ``slot.path_smoothing``)."""
        self.spec = specs
        if self.paths is None:
            self.f_c = specs
            return
        d, phi = specs[:, 0], specs[:, 1]
        self.path_offsets = np.column_stack([-d * np.cos(phi), -d * np.sin(phi)])
        lead = np.full_like(d, self.params["slot.path_lead"]) if self.params["slot.path_lead"] \
            else d
        self.f_c = np.column_stack([lead, np.zeros_like(d)])
        if self.precision is not None:
            self.precision.lever = lead.copy()
        keep = float(np.max(-self.path_offsets[:, 0])) + 2.0 * self.params["slot.path_smoothing"]
        for path in self.paths:
            path.keep = keep + 1.0

    def _path_leaders(self, leader: np.ndarray) -> np.ndarray:
        """Virtual leaders ``(B, 3)`` [x, y, psi] (map) of path slots from the measured leader
        ``(B, 3)``: each row's path is extended by the pose, its slot s = P(S_tip + x) + y n
        and the path's direction t there give ``V = s + l t``, heading atan2(t). A leader
        turning in place leaves V standing; a non-finite pose gives a non-finite V (as a
        rigid slot's leader)."""
        out = np.full_like(leader, np.nan)
        w = self.params["slot.path_smoothing"]
        for i, path in enumerate(self.paths):
            path.update(leader[i])
            if path.empty or not np.all(np.isfinite(leader[i])):
                continue
            slot, tangent = path.slots(self.path_offsets[i:i + 1], w)
            self.slot_xy[i], self.slot_tangent[i] = slot[0], tangent[0]
            out[i, 0:2] = slot[0] + self.f_c[i, 0] * tangent[0]
            out[i, 2] = math.atan2(tangent[0, 1], tangent[0, 0])
        return out

    def path_spec_offsets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Path slots: the commanded, desired (the command filter's f_d) and measured offsets
        ``(B, 2)`` [along, left] (m) in the path's axes at the slot after the last step (the
        measured one is the own position's: the status fields of PATH_OFFSET)."""
        o = self.path_offsets
        if self._poses is None:
            nan = np.full_like(o, np.nan)
            return o, nan.copy(), nan
        leader, own = self._poses
        t = self.slot_tangent

        def in_path_axes(p: np.ndarray) -> np.ndarray:
            rel = p - self.slot_xy
            return o + np.column_stack([np.sum(rel * t, axis=1),
                                        t[:, 0] * rel[:, 1] - t[:, 1] * rel[:, 0]])
        return (o, in_path_axes(distance_bearing_slot(leader, self.f_d[:, 0], self.f_d[:, 1])),
                in_path_axes(own[:, :2]))

    def _resync(self, steps: int, f: np.ndarray, psi: np.ndarray) -> None:
        """Re-synchronise after a gap of ``steps`` (> 1) control steps since the previous step
        (module docstring): psi_F to the measured heading ``psi`` (B,) rad, the delayed input
        f(t-Ts) to 1/steps of the way back from ``f`` (B, 2) now to the last step's f, the
        command filter advanced over the missed steps (a longer gap is a blind drive:
        :meth:`_replan`)."""
        back = 1.0 / steps
        prev = np.empty_like(self.f_prev)
        prev[:, 0] = f[:, 0] - (f[:, 0] - self.f_prev[:, 0]) * back
        prev[:, 1] = wrap(f[:, 1] - wrap(f[:, 1] - self.f_prev[:, 1]) * back)
        self.f_prev = prev
        self.psi_f = psi.copy()
        if self.filter_on and steps * self.dt <= BLIND_GAP + 1e-9:
            keep = (1.0 - self.dt * self.inv_tc) ** (steps - 1)   # Euler, steps - 1 times
            f_d = np.empty_like(self.f_d)
            f_d[:, 0] = self.f_c[:, 0] - (self.f_c[:, 0] - self.f_d[:, 0]) * keep
            f_d[:, 1] = wrap(self.f_c[:, 1] - wrap(self.f_c[:, 1] - self.f_d[:, 1]) * keep)
            self.f_d = f_d
        else:
            self.blind[:] = True

    def _replan(self, t: float, f: np.ndarray, psi: np.ndarray) -> None:
        """The rows of :attr:`blind` (their vehicles did not do what the last steps commanded)
        plan their recovery from where they are (module docstring): psi_F := ``psi``, the
        command filter restarted at ``f`` and rate limited, the weights held."""
        rows = self.blind
        self.psi_f = np.where(rows, psi, self.psi_f)
        if self.filter_on:
            self.f_d = np.where(rows[:, None], f, self.f_d)
            self.rejoining |= rows
        self.recovering |= rows
        self.adapt_from = np.where(rows, t + self.tc, self.adapt_from)
        self.blind = np.zeros_like(rows)

    def resync(self, rows: Any = slice(None)) -> None:
        """The vehicles of ``rows`` (default all) did not execute the last command as returned
        (the follower's runtime braked or rate-limited it): their next step replans from the
        measured state, as after a blind drive."""
        self.blind[rows] = True

    def _rejoin_rate(self, fdd: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The command filter's rate ``fdd`` (B, 2) [m/s, rad/s] of the rejoining rows limited
        to a closing speed of REJOIN_SPEED m/s (distance, and bearing times the distance ``d``);
        a row whose filter is within that rate stops rejoining."""
        scale = np.array([1.0, 0.0])[None, :] + np.outer(np.maximum(d, self.d_min), [0.0, 1.0])
        speed = np.max(np.abs(fdd) * scale, axis=1)
        self.rejoining &= speed > REJOIN_SPEED
        limit = np.where(self.rejoining, REJOIN_SPEED / np.maximum(speed, 1e-12), 1.0)
        return fdd * np.minimum(limit, 1.0)[:, None]
    def _slot_hold(self, hold: np.ndarray, cbar: np.ndarray, gamma: np.ndarray,
                   psi: np.ndarray, leader_psi: np.ndarray, u_raw: np.ndarray,
                   psi_bar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surge (m/s) and heading command (rad) ``(B,)`` with the rows of ``hold`` (the law's
        velocity ``cbar`` (B, 2), LOS frame at LOS angle ``gamma``, below
        ``limits.speed_hold``: too slow to have a meaningful direction) holding their slot:
        the heading command is the leader's heading ``leader_psi`` (a rigid slot's, and the
        one to start from), the surge the law's velocity along the own heading ``psi`` when
        that exceeds half the hold speed (backwards too, down to ``limits.reverse_speed``: a
        follower ahead of its slot backs up with a reversing leader), else zero (no turning on
        pose noise behind a standing or creeping leader, no creep on rectified noise). Other rows: ``u_raw``,
        ``psi_bar``."""
        if not hold.any():
            return u_raw, psi_bar
        ang = gamma - psi
        along = cbar[:, 0] * np.cos(ang) - cbar[:, 1] * np.sin(ang)
        u = np.where(np.abs(along) > 0.5 * self.u_hold, along, 0.0)
        if self.u_back == 0.0:
            u = np.maximum(u, 0.0)
        return np.where(hold, u, u_raw), np.where(hold, leader_psi, psi_bar)

    def _precise_command(self, leader: np.ndarray, own: np.ndarray, d: np.ndarray,
                         gamma: np.ndarray, e: np.ndarray, fdd: np.ndarray, k_n: np.ndarray,
                         delta_nn: np.ndarray) -> tuple[np.ndarray, ...]:
        """Law with the leader-motion feed-forward (:mod:`.precise`) on the step's geometry
        (d, gamma, e from the filtered ``leader`` (B, 3)): ``(u_raw, r_raw, cbar, psi_bar, hold,
        delta_hat)``, delta_hat = feed-forward + NN.

        The slot is also held (:meth:`_slot_hold`) behind a leader estimated slower than the
        hold speed (standing, stopping, creeping, turning in place: c_bar's direction comes
        from errors of a few cm and would turn a follower ahead of its slot around), where the
        estimate is ready (an unready one reads as a leader at rest); held rows get no
        heading-rate feed-forward (the half-step heading of a near-zero velocity is noise, and
        fed forward it spins a follower at rest)."""
        pl = self.precision
        u_raw, r_raw, cbar, psi_bar, hold, dhat = pl.command(
            own, self.psi_f, (d, gamma, e), self.f_d, fdd, k_n, delta_nn, self.psi_bar)
        vel = pl.motion.velocity
        held = hold | (pl.ready & (np.hypot(vel[:, 0], vel[:, 1]) < self.u_hold))
        if held.any():
            u_raw, psi_bar = self._slot_hold(held, cbar, gamma, own[:, 2], leader[:, 2],
                                             u_raw, psi_bar)
            pl.rate_ff = np.where(held, 0.0, pl.rate_ff)
            r_raw = np.where(held, wrap(psi_bar - self.psi_f) / self.td, r_raw)
        return u_raw, r_raw, cbar, psi_bar, held, dhat

    @property
    def position_error(self) -> np.ndarray:
        """``(B,)`` distance (m) between the commanded slot p_des(f_c) and the follower at the
        last step (NaN before the first step)."""
        if self._poses is None:
            return np.full(self.batch, np.nan)
        leader, own = self._poses
        err = distance_bearing_slot(leader, self.f_c[:, 0], self.f_c[:, 1]) - own[:, :2]
        return np.hypot(err[:, 0], err[:, 1])

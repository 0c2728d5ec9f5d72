"""NN-based adaptive leader–follower formation controller (seed 000 §5.2; spec
NN_ADAPTIVE_LEADER_FOLLOWER §3–§9, §16). ROS-free.

Each follower i tracks ``f = [d, phi_L]`` (distance m, bearing rad: the distance-bearing kind
of :mod:`formation_ctrl.slots`) towards a commanded ``f_c``. The unknown leader term Delta of
``f_dot = B c + Delta`` is estimated by a single-hidden-layer network (N2 hidden sigmoid units,
8 inputs including the constant 1) tuned online with σ- or e-modification; the LOS-frame
velocity command ``c_bar = B^-1 (f_d_dot + k_N e - Delta_hat)`` is inverted to surge speed and
heading [5.6], and the yaw rate comes from filtered differentiation [5.35].

Per step (spec §9, explicit Euler at Ts = ``dt``): measure, build f, e and x̄; Delta_hat, k_N,
c_bar, ū, psi_bar, r̄; limits; update V̂, Ŵ; update f_d; store f, c_bar (unsaturated) as the
delayed inputs; the world holds [ū, 0, r̄] over the step.

Decisions where the spec is silent (control-engineering choices):
  * ``psi_F`` integrates the *clamped* r̄ (it is the commanded vehicle heading); initialised
    with the follower's measured yaw at the first step, so for the kinematic follower psi = psi_F.
  * Pre-initialisation ('continue', §9): while t < 0 f_d is frozen at f of the first step and
    ḟ_d = 0; at the first step with t >= 0 f_d := f(t) and the command filter starts. Weights and
    all other states carry on. A controller whose first step is at t >= 0 (a follower restarted
    mid-run) warms up the same way for ``preinit.time`` from its first step (decision: without
    it a fresh, untrained NN falls behind a 25 m/s leader, spec §14 variant G), and then closes
    in on f_c at no more than REJOIN_SPEED (below).
  * ``heading_flip`` (divergence alarm, §14) is c̄_1 <= 0 on a step whose heading is not held
    (|c̄| >= ``limits.speed_hold``); the zero command of the very first step is not a flip.
  * ``k_N = k1`` for the baselines (true_delta uses law [5.9] with k = k1; no_nn uses Δ̂ = 0).
  * ``true_delta`` needs the leader's true body velocity [u_L, v_L, r_L]: it is passed as the
    extra ``leader_velocity`` / ``leader_twist`` argument. That breaks the measurement
    assumption of §2 and exists *for comparison only*.
  * Every follower controller initialises V̂ from ``nn.seed`` (same seed -> same V̂ for every
    follower, so a batch and single controllers agree); the batch accepts per-row seeds.
  * The adaptation is bounded by projection onto Frobenius balls (``nn.weight_bound_V``,
    ``nn.weight_bound_W``, 100 by default: the shipped presets stay below 13 and 11, so the
    projection never acts in them and their results are unchanged). Without it, absurd but
    allowed gains (G = F = 1e6) drive V_hat to 1e94 and the command to NaN in 5 s.
  * G, F are scalar gains (the spec also allows SPD matrices; scalars keep the ROS
    parameters flat).
  * A step more than one Ts after the previous one (real time: the follower missed steps, was
    paused, or braked for a stale reference; its vehicle drove on meanwhile) first
    re-synchronises the states that assume one Ts per step: psi_F := the measured heading (the
    vehicle turned for the whole gap, psi_F only for one step) and f(t-Ts) is interpolated
    between the last step and now (a hole of n steps would otherwise look to the NN like n
    steps of leader motion in one); the command filter advances over the missed steps. After a
    gap longer than BLIND_GAP (0.1 s: the vehicle drove blind, and stopped turning after its
    0.1 s command hold) the recovery is planned from where the vehicle is: the command filter
    restarts at f (f_d := f, as at a start) and closes in on f_c at no more than REJOIN_SPEED
    (5 m/s, distance and bearing times distance) until it is within that rate, and the weights
    are held for one T_c and until the command is no longer saturated (the formation errors of
    the recovery come from the blind drive, not from the leader; adapting on them wound
    Delta_hat up: offline, five 0.5 s pauses of every follower tripped f2 and f3 on heading
    flips; with the resync and the hold, none). Contiguous steps (lockstep, offline) are
    unchanged.

Preset ``precise`` (``feedforward.leader``): the leader's motion estimated from its stamped
poses is fed forward and the NN learns the residual, the yaw-lag of [5.35] is inverted and the
speed is aimed at the middle of the held step; :mod:`.precise` has the math and the margins.
With ``feedforward.leader`` off every other preset runs exactly the code above.

Arrays carry a leading batch axis B (followers and/or Monte-Carlo runs).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.geometry import wrap
from formation_ctrl.params import MAX_VEHICLE_SPEED, ParameterError, ParamSpec, check_update, validate_params
from formation_ctrl.pose import planar
from formation_ctrl.schemes.contract import BatchControllerBase, ControllerBase
from formation_ctrl.schemes.nn_leader_follower.precise import PrecisionLayer, evaluate_law
from formation_ctrl.slots import DISTANCE_BEARING, distance_bearing_slot

PI = math.pi
BLIND_GAP = 0.1      # s: a longer gap was a blind drive (the vehicle stopped turning, >= 0.1 s)
REJOIN_SPEED = 5.0   # m/s: closing speed of the command filter towards the slot after one
N_IN = 8  # [1, d, phi, d(t-Ts), phi(t-Ts), wrap(psi - psi_L), c1(t-Ts), c2(t-Ts)]

PARAMETERS: list[ParamSpec] = [
    ParamSpec("vehicle", "", "name of the controlled vehicle (status only)"),
    ParamSpec("preset", "literal", "parameter preset the other values default to "
              "(literal: seed values; engineered: spec §16 / R1; precise: engineered with the "
              "leader-motion feed-forward and the yaw-lag inverse; true_delta, no_nn: baselines)",
              choices=("literal", "engineered", "precise", "true_delta", "no_nn")),
    ParamSpec("law", "nn", "leader-term estimate: nn (adaptive NN), true_delta (law [5.9] with "
              "the leader's true velocity, comparison only), no_nn (Delta_hat = 0)",
              choices=("nn", "true_delta", "no_nn")),
    ParamSpec("dt", 0.01, "control step Ts (s), equals the scenario time step", 1e-4, 1.0),
    ParamSpec("spec.reference", "leader", "name of the reference (leader) vehicle"),
    ParamSpec("spec.distance", 10.0, "commanded follower->leader distance d_c (m)", 0.5, 1e4, runtime=True),
    ParamSpec("spec.bearing", 0.0, "commanded bearing phi_c of the LOS from the leader heading "
              "(rad; 0 behind, >0 behind-right, <0 behind-left)", -PI, PI, runtime=True),
    ParamSpec("gain.k1", 3.0, "constant part k1 of the gain k_N (1/s)", 1e-6, 1e3, runtime=True),
    ParamSpec("gain.k2", 1e-3, "k2 of k_N (weights ||x||^2 ||W^T s'||_F^2)", 0.0, 1e6, runtime=True),
    ParamSpec("gain.k3", 1e-3, "k3 of k_N (weights ||s' V^T x||^2)", 0.0, 1e6, runtime=True),
    ParamSpec("nn.hidden", 10, "number N2 of hidden units", 1, 1000),
    ParamSpec("nn.G", 100.0, "adaptation gain G of the input weights V_hat", 0.0, 1e6, runtime=True),
    ParamSpec("nn.F", 2.0, "adaptation gain F of the output weights W_hat", 0.0, 1e6, runtime=True),
    ParamSpec("nn.kV", 0.3, "leakage k_V of the V_hat law", 0.0, 1e3, runtime=True),
    ParamSpec("nn.kW", 0.3, "leakage k_W of the W_hat law", 0.0, 1e3, runtime=True),
    ParamSpec("nn.modification", "sigma", "leakage type: sigma (k V) or e (k ||e|| V)",
              choices=("sigma", "e"), runtime=True),
    ParamSpec("nn.init", "zero", "initial V_hat: zero, or uniform in +-nn.init_range "
              "(W_hat starts at 0 in both)", choices=("zero", "uniform")),
    ParamSpec("nn.init_range", 0.1, "half width of the uniform V_hat initialisation", 0.0, 10.0),
    ParamSpec("nn.seed", 0, "seed of the V_hat initialisation (numpy default_rng)", 0, 2**31 - 1),
    ParamSpec("nn.input_scale_distance", 1.0, "NN inputs d(t), d(t-Ts) are divided by this (m)",
              1e-6, 1e6),
    ParamSpec("nn.input_scale_cbar", 1.0, "NN inputs c_bar(t-Ts) are divided by this (m/s)",
              1e-6, 1e6),
    ParamSpec("nn.weight_bound_V", 100.0, "projection: V_hat is kept inside the Frobenius ball of "
              "this radius (robust adaptation; 0 = no bound)", 0.0, 1e6, runtime=True),
    ParamSpec("nn.weight_bound_W", 100.0, "projection: W_hat is kept inside the Frobenius ball of "
              "this radius (robust adaptation; 0 = no bound)", 0.0, 1e6, runtime=True),
    ParamSpec("nn.freeze_on_saturation", False, "hold V_hat, W_hat while u or r is clamped "
              "(anti-windup)", runtime=True),
    ParamSpec("filter.command_time_constant", 0.5, "command filter time constant T_c (s)",
              1e-4, 1e4, runtime=True),
    ParamSpec("filter.yaw_time_constant", 0.1, "yaw-rate filtered differentiation T_d (s)",
              1e-4, 1e2, runtime=True),
    ParamSpec("limits.speed_min", 0.0, "lower surge limit (m/s)", 0.0, MAX_VEHICLE_SPEED, runtime=True),
    ParamSpec("limits.speed_max", 60.0, "upper surge limit (m/s)", 0.0, MAX_VEHICLE_SPEED, runtime=True),
    ParamSpec("limits.yaw_rate_max", 1.0, "yaw-rate clamp |r| (rad/s)", 1e-6, 1e3, runtime=True),
    ParamSpec("limits.distance_min", 0.5, "d is clamped to >= this inside B^-1 (m)", 1e-6, 1e3, runtime=True),
    ParamSpec("limits.speed_hold", 1e-6, "below this |c_bar| (m/s) the heading command is held",
              0.0, 1e3, runtime=True),
    ParamSpec("feedforward.leader", False, "estimate the leader's motion from its poses "
              "(Kalman filter, leader_motion) and feed its leader term forward; the NN learns "
              "the residual and the law sees the filtered leader pose"),
    ParamSpec("feedforward.mid_step", False, "aim the speed command at the middle of the held "
              "step (law evaluated on the poses predicted to t + dt/2; needs feedforward.leader)",
              runtime=True),
    ParamSpec("feedforward.heading_rate", False, "yaw-lag inverse: add the rate of the heading "
              "command (predicted over the step) to the yaw rate (needs feedforward.leader)", runtime=True),
    ParamSpec("filter.heading_correction", 0.0, "with feedforward.leader: psi_F of the yaw "
              "filter [5.35] is advanced over the actual time since the previous step and pulled "
              "to the measured own heading with this time constant (s; an observer of the own "
              "heading); 0 = psi_F is the integral of the command over dt per step", 0.0, 1e3, runtime=True),
    ParamSpec("estimator.position_order", 4, "leader-motion filter: model order of x, y "
              "(2 constant velocity, 3 constant acceleration, 4 constant jerk)", 2, 4),
    ParamSpec("estimator.yaw_order", 3, "leader-motion filter: model order of psi", 2, 4),
    ParamSpec("estimator.position_noise", 0.01, "leader-motion filter: position noise std (m; "
              "the start value with estimator.adaptive_noise)", 1e-9, 10.0, runtime=True),
    ParamSpec("estimator.yaw_noise", 0.002, "leader-motion filter: yaw noise std (rad)",
              1e-12, 1.0, runtime=True),
    ParamSpec("estimator.position_density", 10.0, "leader-motion filter: density of the white "
              "top derivative of x, y (m/s^order/sqrt(Hz))", 1e-9, 1e9, runtime=True),
    ParamSpec("estimator.yaw_density", 0.1, "leader-motion filter: density of the white top "
              "derivative of psi (rad/s^order/sqrt(Hz))", 1e-9, 1e9, runtime=True),
    ParamSpec("estimator.adaptive_noise", True, "leader-motion filter: estimate the pose noise "
              "from the stream (the noise parameters are then its start value)"),
    ParamSpec("preinit.time", 0.5, "NN warm-up before t = 0 (s); the scheme starts the run at "
              "t = -preinit.time, the controller freezes f_d while t < 0", 0.0, 100.0),
]
PARAM_NAMES = frozenset(p.name for p in PARAMETERS)

PRESETS: dict[str, dict[str, Any]] = {
    "literal": {"law": "nn"},
    "engineered": {"law": "nn", "nn.input_scale_distance": 20.0, "nn.input_scale_cbar": 30.0,
                   "nn.init": "uniform", "nn.init_range": 0.1, "nn.seed": 0,
                   "nn.kV": 1e-4, "nn.kW": 1e-4, "nn.modification": "sigma"},
    "precise": {"law": "nn", "nn.input_scale_distance": 20.0, "nn.input_scale_cbar": 30.0,
                "nn.init": "uniform", "nn.init_range": 0.1, "nn.seed": 0,
                "nn.F": 0.5, "nn.G": 10.0, "nn.kV": 0.1, "nn.kW": 0.1,
                "nn.modification": "sigma", "filter.heading_correction": 0.3,
                "feedforward.leader": True, "feedforward.mid_step": True,
                "feedforward.heading_rate": True},
    "true_delta": {"law": "true_delta"},
    "no_nn": {"law": "no_nn"},
}

def resolve_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """Full validated parameter dict: defaults < ``PRESETS[params['preset']]`` < ``params``.

    Raises:
        ParameterError: unknown name, wrong type or value out of range.
    """
    preset = params.get("preset", "literal")
    if preset not in PRESETS:
        raise ParameterError(f"parameter 'preset': {preset!r} is not one of {', '.join(PRESETS)}")
    values = validate_params(PARAMETERS, {**PRESETS[preset], **dict(params)})
    if values["limits.speed_min"] > values["limits.speed_max"]:
        raise ParameterError("parameter 'limits.speed_min' must be <= 'limits.speed_max'")
    return values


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
        self.f_c = np.array(specs, dtype=float).reshape(-1, 2)
        b = len(self.f_c)
        self.batch = b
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
        self.precision = PrecisionLayer(b, p) if p["feedforward.leader"] else None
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
        if getattr(self, "precision", None) is not None:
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
            f_c = self.f_c.copy()
            if "spec.distance" in changed:
                f_c[:, 0] = new["spec.distance"]
            if "spec.bearing" in changed:
                f_c[:, 1] = new["spec.bearing"]
            self.f_c = f_c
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
                leader, own, fdd, k_n, dhat)
            c1 = cbar[:, 0]
        r = np.minimum(np.maximum(r_raw, -self.r_max), self.r_max)
        u = np.minimum(np.maximum(u_raw, self.u_min), self.u_max)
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
    def _precise_command(self, leader: np.ndarray, own: np.ndarray, fdd: np.ndarray,
                         k_n: np.ndarray, delta_nn: np.ndarray) -> tuple[np.ndarray, ...]:
        """Law with the leader-motion feed-forward (:mod:`.precise`): ``(u_raw, r_raw, cbar,
        psi_bar, hold, delta_hat)``, delta_hat = feed-forward + NN."""
        pl = self.precision
        m = pl.motion
        now = evaluate_law(leader[:, 0:2], leader[:, 2], m.velocity, m.yaw_rate, own[:, 0:2],
                           self.f_d, fdd, k_n, delta_nn, self.d_min)
        hold = now.speed < self.u_hold
        psi_bar = np.where(hold, self.psi_bar, now.heading)
        now.heading = psi_bar
        u_raw, r_raw = pl.command(now, own, self.psi_f, self.f_d, fdd, k_n, delta_nn, self.d_min,
                                  self.dt, self.td, self.r_max)
        return u_raw, r_raw, now.cbar, psi_bar, hold, now.delta_ff + delta_nn

    @property
    def position_error(self) -> np.ndarray:
        """``(B,)`` distance (m) between the commanded slot p_des(f_c) and the follower at the
        last step (NaN before the first step)."""
        if self._poses is None:
            return np.full(self.batch, np.nan)
        leader, own = self._poses
        err = distance_bearing_slot(leader, self.f_c[:, 0], self.f_c[:, 1]) - own[:, :2]
        return np.hypot(err[:, 0], err[:, 1])


def _spec_dict(reference: str, distance: float, bearing: float) -> dict[str, Any]:
    return {"kind": DISTANCE_BEARING, "reference": reference, "distance": float(distance),
            "bearing": float(bearing), "elevation": 0.0, "offset": [0.0, 0.0, 0.0]}


class NNAdaptiveController(ControllerBase):
    """One follower's controller (the :class:`~formation_ctrl.schemes.contract.Controller`
    protocol): a thin wrapper of :class:`NNAdaptiveBatch` with B = 1, so both give identical
    numbers."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.core = NNAdaptiveBatch(params)
        self._cmd = np.zeros(6)

    @property
    def params(self) -> dict[str, Any]:
        return self.core.params

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             leader_twist: np.ndarray | None = None) -> np.ndarray:
        """Body twist ``(6,)`` [u, 0, 0, 0, 0, r] for scenario time t (s).

        Args:
            reference_poses: ``(n_ref, 7)``; row 0 is the leader (map).
            own_pose: ``(7,)`` own pose (map).
            leader_twist: ``(6,)`` true leader body twist, for the ``true_delta`` comparison
                baseline only (a real follower does not measure it).
        """
        xy = planar(np.stack([np.asarray(reference_poses, dtype=float).reshape(-1, 7)[0],
                              np.asarray(own_pose, dtype=float)]))
        nu = None
        if leader_twist is not None:
            tw = np.asarray(leader_twist, dtype=float)
            nu = np.array([[tw[0], tw[1], tw[5]]])
        u, r = self.core.step(t, xy[0:1], xy[1:2], nu)
        cmd = np.zeros(6)
        cmd[0] = u[0]
        cmd[5] = r[0]
        self._cmd = cmd
        return cmd

    def update_params(self, changed: Mapping[str, Any]) -> None:
        """See :meth:`NNAdaptiveBatch.update_params`."""
        self.core.update_params(changed)

    def resync(self) -> None:
        """See :meth:`NNAdaptiveBatch.resync`."""
        self.core.resync()

    def learned_state(self) -> dict[str, np.ndarray]:
        """What the controller has learned (the NN weights), for a checkpoint."""
        return {"V": self.core.V.copy(), "W": self.core.W.copy()}

    def restore_learned_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Warm start from :meth:`learned_state` of an earlier run of the same follower.

        Raises:
            ValueError: the shapes do not match this controller (other parameters).
        """
        V, W = np.asarray(state["V"], float), np.asarray(state["W"], float)
        if V.shape != self.core.V.shape or W.shape != self.core.W.shape:
            raise ValueError(f"checkpoint weights {V.shape}/{W.shape} do not fit this "
                             f"controller {self.core.V.shape}/{self.core.W.shape}")
        if not (np.all(np.isfinite(V)) and np.all(np.isfinite(W))):
            raise ValueError("checkpoint weights are not finite")
        self.core.V[...], self.core.W[...] = V, W

    def status(self) -> dict[str, Any]:
        """FollowerStatus fields of the last step (see msg_defs/msg/FollowerStatus.msg)."""
        return status_row(self.core, 0, self.core.params["vehicle"])


def status_row(c: NNAdaptiveBatch, i: int, vehicle: str) -> dict[str, Any]:
    """FollowerStatus fields of row ``i`` of a batch after its last step."""
    p = c.params
    ref = p["spec.reference"]
    f, fd, fc = c.f[i], c.f_d[i], c.f_c[i]
    return {
        "vehicle": vehicle,
        "controller": "nn_adaptive/" + p["preset"],
        "commanded": _spec_dict(ref, fc[0], fc[1]),
        "desired": _spec_dict(ref, fd[0], fd[1]),
        "measured": _spec_dict(ref, f[0], f[1]),
        "formation_error": c.e[i].tolist(),
        "position_error": float(c.position_error[i]),
        "leader_term_estimate": c.delta_hat[i].tolist(),
        "leader_term_true": (c.delta_hat[i].tolist() if c.law == "true_delta"
                             else [math.nan, math.nan]),
        "adaptive_gain": float(c.k_n[i]),
        "reference_motion_estimate": (c.precision.motion_row(i) if c.precision is not None
                                      else []),
        "commanded_speed": float(c.u[i]),
        "commanded_heading": float(c.psi_bar[i]),
        "commanded_yaw_rate": float(c.r[i]),
        "speed_saturated": bool(c.u_sat[i]),
        "yaw_rate_saturated": bool(c.r_sat[i]),
        "distance_clamped": bool(c.d_clamped[i]),
        "heading_flip": bool(c.flip[i]),
    }


def controller_from_params(params: Mapping[str, Any]) -> NNAdaptiveController:
    """Controller from a flat parameter dict (the follower node's ROS parameters)."""
    return NNAdaptiveController(params)


class NNAdaptivePoseBatch(BatchControllerBase):
    """All followers of one leader in one :class:`NNAdaptiveBatch` (a
    :class:`~formation_ctrl.schemes.contract.BatchController`).

    ``step`` takes poses like the per-follower controllers and returns ``(n, 6)`` twists;
    :meth:`status_arrays` gives the numeric status fields as ``(n, ...)`` arrays under the
    flattened names ``status.<field>[.<sub>]`` (the offline simulator's batched path).
    """

    def __init__(self, params_list: Sequence[Mapping[str, Any]]) -> None:
        base = [{k: v for k, v in p.items() if k not in ("vehicle", "spec.distance",
                                                         "spec.bearing")}
                for p in (resolve_params(q) for q in params_list)]
        if any(b != base[0] for b in base[1:]):
            raise ParameterError("batched followers must share all parameters but the spec")
        specs = [[p["spec.distance"], p["spec.bearing"]] for p in params_list]
        self.core = NNAdaptiveBatch(params_list[0], specs=np.array(specs, dtype=float))
        self.vehicles = [str(p.get("vehicle", "")) for p in params_list]

    def statuses(self) -> list[dict[str, Any]]:
        """FollowerStatus fields of every row after the last step."""
        return [status_row(self.core, i, v) for i, v in enumerate(self.vehicles)]

    def resync(self, index: int) -> None:
        """Row ``index`` did not execute its last command (:meth:`NNAdaptiveBatch.resync`)."""
        self.core.resync(index)

    def learned_state(self, index: int) -> dict[str, np.ndarray]:
        """Row ``index``'s NN weights (as :meth:`NNAdaptiveController.learned_state`)."""
        return {"V": self.core.V[index:index + 1].copy(), "W": self.core.W[index:index + 1].copy()}

    def restore_learned_state(self, state: Mapping[str, np.ndarray], index: int) -> None:
        """Row ``index``'s weights from :meth:`learned_state` (ValueError: shapes differ)."""
        V, W = np.asarray(state["V"], float), np.asarray(state["W"], float)
        if V.shape != (1,) + self.core.V.shape[1:] or W.shape != (1,) + self.core.W.shape[1:]:
            raise ValueError(f"weights {V.shape}/{W.shape} do not fit row {index}")
        self.core.V[index], self.core.W[index] = V[0], W[0]

    def step(self, t: float, reference_poses: np.ndarray, own_poses: np.ndarray,
             leader_twist: np.ndarray | None = None) -> np.ndarray:
        """``(n, 6)`` twists for own poses ``(n, 7)``; reference row 0 is the leader."""
        n = self.core.batch
        xy = planar(np.concatenate([np.asarray(reference_poses, float).reshape(-1, 7)[0:1],
                                    np.asarray(own_poses, float).reshape(n, 7)]))
        nu = None
        if leader_twist is not None:
            tw = np.asarray(leader_twist, dtype=float)
            nu = np.tile([tw[0], tw[1], tw[5]], (n, 1))
        u, r = self.core.step(t, np.repeat(xy[0:1], n, axis=0), xy[1:], nu)
        cmd = np.zeros((n, 6))
        cmd[:, 0], cmd[:, 5] = u, r
        return cmd

    def status_arrays(self) -> dict[str, np.ndarray]:
        c = self.core
        n = c.batch
        out: dict[str, np.ndarray] = {}
        for name, f in (("commanded", c.f_c), ("desired", c.f_d), ("measured", c.f)):
            out[f"status.{name}.kind"] = np.full(n, DISTANCE_BEARING)
            out[f"status.{name}.distance"] = f[:, 0].copy()
            out[f"status.{name}.bearing"] = f[:, 1].copy()
            out[f"status.{name}.elevation"] = np.zeros(n)
            out[f"status.{name}.offset"] = np.zeros((n, 3))
        true = c.delta_hat.copy() if c.law == "true_delta" else np.full((n, 2), np.nan)
        out.update({
            "status.formation_error": c.e.copy(), "status.position_error": c.position_error,
            "status.leader_term_estimate": c.delta_hat.copy(), "status.leader_term_true": true,
            "status.adaptive_gain": c.k_n.copy(), "status.commanded_speed": c.u.copy(),
            "status.reference_motion_estimate": (c.precision.motion_rows() if c.precision
                                                 is not None else np.zeros((n, 0))),
            "status.commanded_heading": c.psi_bar.copy(), "status.commanded_yaw_rate": c.r.copy(),
            "status.speed_saturated": c.u_sat.copy(), "status.yaw_rate_saturated": c.r_sat.copy(),
            "status.distance_clamped": c.d_clamped.copy(), "status.heading_flip": c.flip.copy(),
        })
        return out


def batch_from_params(params_list: Sequence[Mapping[str, Any]]) -> NNAdaptivePoseBatch:
    """One batched controller for followers that share every parameter but their spec
    (several followers in one process; same numbers as one controller each).

    Raises:
        ParameterError: the followers' parameters differ beyond the spec.
    """
    return NNAdaptivePoseBatch(list(params_list))

"""Two-virtual-leader scalable formation generation (seed 001; spec VIRTUAL_LEADER_FORMATION).

The follower controller (vehicle side, ROS-free): parameters, :class:`VirtualLeaderController`
and its factories. The slot geometry (spec §4) is the VIRTUAL_LEADER kind of
:mod:`formation_ctrl.slots`, the laws (§5) are in
:mod:`~formation_ctrl.schemes.virtual_leader.laws`, the pose-stream estimator in
:mod:`~formation_ctrl.schemes.virtual_leader.estimator`; the VL motions (§6, reference
generators, simulator side) in :mod:`sim_world.schemes.virtual_leader.reference_motion`.

Frames and units: inertial ``map`` frame, x east, y north, z **up** (m); angles CCW (rad); the
body frame of a vehicle is x forward, y left, z up. Vehicle i is told only its distance ``d_i``
from VL1, its angle ``theta_i`` from the VL1->VL2 direction and (3-D) its elevation ``alpha_i``;
its slot is ``r_i^d = r_1v + R_IB b_i`` with ``b_i = d_i [cos a cos t, cos a sin t, sin a]`` and
R_IB the *level* frame of the baseline (x along VL1->VL2, y horizontal, z as up as possible).

Design decisions (the spec is silent on the runtime; decided here):

(a) Inputs. A follower receives only the poses of vl1, vl2 and itself (no velocities), and the VL
    motion may be changed at runtime by the virtual-leader node, so it is *not* a follower
    parameter. The follower estimates the VL derivatives from the pose stream with a fixed-lag
    polynomial fit (:class:`PolyDerivativeEstimator`: cubic through the last 4 samples, using the
    true sample times, evaluated at the newest sample). For smooth VL motions at dt = 0.01 s the
    acceleration error is O(dt^2 * jerk') ~ 1e-6 m/s^2, i.e. invisible next to the spec's
    0.01 m criterion; a Kalman filter would add tuning and lag for nothing on noise-free poses.
    During the first three samples the fit degrades gracefully (order = samples - 1; one sample:
    zero VL velocity/acceleration), a 0.03 s feed-forward glitch.
    The own speed u is dead-reckoned: the command's ``linear.x`` is the speed the vehicle must
    reach at the end of the step (see (b)), and the world reaches it exactly, so
    ``u_{k+1} = u_cmd,k`` (exact in simulation, offline and DDS alike); ``u_0`` is the parameter
    ``initial_speed``. ``exact_reference`` (constructor keyword, offline/tests only) replaces the
    estimator with the analytic VL state of a motion object (the world's
    :class:`sim_world.schemes.virtual_leader.reference_motion.VirtualLeaderMotion`, passed in,
    never imported here).

(b) Command on the wire (body twist ``(6,)``). ``linear.x`` = commanded forward speed at the end
    of the held step, ``u_cmd = u + a dt``: the world applies the constant acceleration
    ``(u_cmd - u)/dt`` over the step (the speed-state unicycle's input a). 2-D: ``angular.z`` = yaw
    rate r. 3-D (pitch theta nose-up, yaw psi, no roll): the *physical* body rates of the Euler
    rates (theta', psi'): ``angular = [psi' sin(theta), -theta', psi' cos(theta)]`` (body y points
    left, so nose-up is a negative rotation about it); the world inverts it without singularity
    as ``theta' = -w_y``, ``psi' = w_x sin(theta) + w_z cos(theta)``.

(c) Sampling. The command is held over dt, so a law sampled at t_k lags by dt/2: steady error
    ~ dt/(2 k0) |d/dt slot acceleration| (2.5e-3 m for the literal VS at dt = 0.01 s, measured).
    With ``midpoint`` (default) the law is evaluated at t_k + dt/2 (VL fit extrapolated half a
    step, own state predicted with the previous command) and (a, r) are chosen so that the
    inertial acceleration at mid-step is the law's: second order, floor ~1e-6..7e-5 m, and the
    spec's continuous-time figures are reproduced (17.67 s / 22.74 s for the hexagon).

Singular cases (spec §5.5): the inverse of u is clamped, ``inv_u = sign+(u)/max(|u|, eps)``
(``inverse_eps`` >= 1e-3 m/s in the controller; the pure law functions accept eps = 0, the exact
law, which is undefined at u = 0); Law P degrades to Law C wherever ``rho < polar.rho_min`` (a
vehicle on or near VL1) and flags ``distance_clamped``; Law C is regular there. VL1 = VL2
(|p| < 1e-6 m) raises :class:`DegenerateBaselineError` in the geometry; the controller rejects such
an input (``input_rejected``: holds its speed with zero turn rate). 3-D: ``1/cos(theta)`` is
clamped at ``cos_min`` and the pitch rate is cut when ``|theta| >= pitch_limit`` pushes outward.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.geometry import MIN_BASELINE, wrap
from formation_ctrl.params import ParameterError, ParamSpec, check_update, validate_params
from formation_ctrl.pose import quat_to_euler
from formation_ctrl.safety import SAFETY_NAMES, SAFETY_PARAMETERS, SafeController, wrap_safety
from formation_ctrl.schemes.virtual_leader.estimator import PolyDerivativeEstimator
from formation_ctrl.schemes.virtual_leader.laws import law_cartesian_2d, law_polar_2d, law_uuv_3d, uuv_axes
from formation_ctrl.slots import (
    VIRTUAL_LEADER,
    angle_rates,
    virtual_leader_offsets,
    virtual_leader_slot,
    virtual_leader_slot_rates,
    virtual_leader_spec_of,
)

PARAMETERS: list[ParamSpec] = [
    ParamSpec("vehicle", "f1", "name of this follower"),
    ParamSpec("model", "unicycle", "vehicle model: unicycle (2-D USV with speed state) or uuv "
              "(3-D kinematic UUV)", choices=("unicycle", "uuv")),
    ParamSpec("law", "cartesian", "2-D law: cartesian (Law C, recommended) or polar (Law P, "
              "distance/bearing about VL1); uuv always uses cartesian",
              choices=("cartesian", "polar")),
    ParamSpec("dt", 0.01, "control step, equal to the world step (s)", min=1e-5, max=1.0),
    ParamSpec("initial_speed", 0.0, "forward speed at the first step (m/s), start of the "
              "dead-reckoned speed state", min=-100.0, max=100.0),
    ParamSpec("spec.distance", 10.0, "d_i: distance of the slot from VL1 (m)", min=0.0, max=1e4,
              runtime=True),
    ParamSpec("spec.bearing", 0.0, "theta_i: angle of the slot CCW from the VL1->VL2 direction "
              "(rad)", min=-math.pi, max=math.pi, runtime=True),
    ParamSpec("spec.elevation", 0.0, "alpha_i: elevation of the slot in the level frame (rad, 3-D)",
              min=-math.pi / 2, max=math.pi / 2, runtime=True),
    ParamSpec("gains.k0", [0.25, 0.25, 0.25], "K0 (J) diagonal: x, y, z (Law P: rho, phi, -) "
              "(1/s^2)", min=1e-6, max=1e4, length=3, runtime=True),
    ParamSpec("gains.k1", [1.0, 1.0, 1.0], "K1 (K) diagonal: x, y, z (Law P: rho, phi, -) (1/s)",
              min=1e-6, max=1e4, length=3, runtime=True),
    ParamSpec("inverse_eps", 0.2, "clamp of the inverse speed 1/max(|u|, eps) (m/s); exact "
              "wherever |u| >= eps", min=1e-3, max=10.0, runtime=True),
    ParamSpec("polar.rho_min", 0.5, "Law P: below this distance from VL1 (m) use Law C",
              min=1e-6, max=1e3, runtime=True),
    ParamSpec("limits.acceleration", 0.0, "|a| limit (m/s^2), 0 = none", min=0.0, max=1e6, runtime=True),
    ParamSpec("limits.yaw_rate", 0.0, "|psi'| limit (rad/s), 0 = none", min=0.0, max=1e6, runtime=True),
    ParamSpec("limits.pitch_rate", 0.0, "|theta'| limit (rad/s, uuv), 0 = none", min=0.0, max=1e6,
              runtime=True),
    ParamSpec("limits.pitch", 1.3, "uuv: |theta| (rad) beyond which outward pitch rate is cut",
              min=0.1, max=1.5, runtime=True),
    ParamSpec("limits.cos_min", 0.05, "uuv: clamp of cos(theta) in 1/cos(theta)", min=1e-3,
              max=1.0, runtime=True),
    ParamSpec("midpoint", True, "evaluate the law at the middle of the held step (second-order "
              "compensation of the zero-order hold)"),
    ParamSpec("estimator.order", 3, "degree of the VL pose-stream polynomial fit", min=1, max=5),
    ParamSpec("estimator.window", 4, "samples in the VL pose-stream fit (>= order + 1)",
              min=2, max=50),
]
# collision-avoidance safety filter (formation_ctrl.safety), declared by every VL follower
PARAMETERS += SAFETY_PARAMETERS
_SHARED = ("model", "law", "dt", "inverse_eps", "polar.rho_min", "limits.acceleration",
           "limits.yaw_rate", "limits.pitch_rate", "limits.pitch", "limits.cos_min",
           "estimator.order", "estimator.window", "midpoint")


def _check(params: Mapping[str, Any]) -> dict[str, Any]:
    p = validate_params(PARAMETERS, params)
    if p["estimator.window"] < p["estimator.order"] + 1:
        raise ParameterError("parameter 'estimator.window': must be >= estimator.order + 1")
    if p["law"] == "polar" and p["model"] == "unicycle" and p["spec.distance"] <= 0.0:
        raise ParameterError("parameter 'spec.distance': Law P needs d > 0 (the goal rho = 0 is "
                             "singular); use law cartesian for a slot on VL1")
    return p


class VirtualLeaderController:
    """Virtual-leader followers, one or a batch of N sharing the same VL pose stream.

    ``step(t, reference_poses (2, 7), own_pose (7,) | (N, 7)) -> (6,) | (N, 6)``: one batched
    evaluation for all vehicles (the offline simulator uses a batch of all followers; a ROS
    follower a batch of one). Per vehicle: d, theta, alpha, gains, initial speed. Shared (must be
    equal): model, law, dt, estimator, clamps and limits. See the module docstring for the
    estimator, speed dead reckoning and the wire format.

    Args:
        params: one flat parameter dict (:data:`PARAMETERS`) or a list of them.
        exact_reference: offline/tests only: object with ``state(t)`` giving the exact VL
            state (attributes r1, v1, a1, r2, v2, a2, ``(3,)`` each, inertial, m, m/s, m/s^2;
            e.g. :class:`sim_world.reference_motion.VirtualLeaderMotion`) instead of the
            pose-stream estimate.
    """

    def __init__(self, params: Mapping[str, Any] | Sequence[Mapping[str, Any]], *,
                 exact_reference: Any = None) -> None:
        plist = [params] if isinstance(params, Mapping) else list(params)
        if not plist:
            raise ParameterError("VirtualLeaderController: no vehicles")
        self._p = [_check(p) for p in plist]
        for key in _SHARED:
            if any(p[key] != self._p[0][key] for p in self._p):
                raise ParameterError(f"parameter '{key}': must be equal for a batch")
        self.single = isinstance(params, Mapping)
        self.n = len(self._p)
        self.names = [p["vehicle"] for p in self._p]
        self._exact = exact_reference
        c = self._p[0]
        self.dim = 3 if c["model"] == "uuv" else 2
        self.dt = c["dt"]
        self._est = PolyDerivativeEstimator(c["estimator.order"], c["estimator.window"])
        self.u = np.array([p["initial_speed"] for p in self._p])
        self._u0 = self.u.copy()                # speed at the start of the last step
        self._apply()
        self._missed = 0
        self._prev = np.zeros((self.n, 3))     # last (a, theta', psi') for the mid-step prediction
        self._last: dict[str, Any] = {}

    # -- parameters -------------------------------------------------------------------------
    def _apply(self) -> None:
        c = self._p[0]
        self.law = "cartesian" if self.dim == 3 else c["law"]
        self.d = np.array([p["spec.distance"] for p in self._p])
        self.theta = np.array([p["spec.bearing"] for p in self._p])
        self.alpha = np.array([p["spec.elevation"] if self.dim == 3 else 0.0 for p in self._p])
        self.k0 = np.array([p["gains.k0"][:self.dim] for p in self._p])
        self.k1 = np.array([p["gains.k1"][:self.dim] for p in self._p])
        self.offsets = virtual_leader_offsets(self.d, self.theta, self.alpha)

    @property
    def params(self) -> dict[str, Any] | list[dict[str, Any]]:
        """Current validated parameters (a dict for a single controller)."""
        return dict(self._p[0]) if self.single else [dict(p) for p in self._p]

    def update_params(self, changed: Mapping[str, Any], index: int = 0) -> None:
        """Runtime change (e.g. reshape: ``spec.distance``, ``spec.bearing``) of vehicle ``index``.

        Everything is validated first; on any error nothing changes. The ``safety.*``
        parameters belong to the safety filter (:class:`~formation_ctrl.safety.SafeController`
        handles them); without it they cannot change.

        Raises:
            ParameterError: unknown, non-runtime or invalid parameter.
        """
        filtered = sorted(k for k in changed if k in SAFETY_NAMES)
        if filtered:
            raise ParameterError(f"parameter(s) {', '.join(filtered)} cannot be changed at "
                                 "runtime: this follower runs without the safety filter "
                                 "(safety.enabled false at start; restart it)")
        check_update(PARAMETERS, self._p[index], changed)
        new = [dict(p) for p in self._p]
        shared = [k for k in changed if k in _SHARED]
        for i, p in enumerate(new):
            if i == index:
                p.update(changed)
            else:
                p.update({k: changed[k] for k in shared})
        checked = [_check(p) for p in new]
        self._p = checked
        self._apply()

    # -- control ----------------------------------------------------------------------------
    def _reference(self, t: float, ref: np.ndarray, ahead: float) -> tuple[np.ndarray, ...]:
        """VL1 position/vel/acc and baseline p with derivatives at t + ahead, ``(3,)`` each."""
        if self._exact is not None:
            s = self._exact.state(t + ahead)
            out = [s.r1, s.v1, s.a1, s.r2 - s.r1, s.v2 - s.v1, s.a2 - s.a1]
        else:
            r1, r2 = ref[0, 0:3], ref[1, 0:3]
            self._est.push(t, np.concatenate([r1, r2 - r1]))
            x, xd, xdd = self._est.estimate(ahead)
            out = [x[0:3], xd[0:3], xdd[0:3], x[3:6], xd[3:6], xdd[3:6]]
        if self.dim == 2:
            out = [np.array([v[0], v[1], 0.0]) for v in out]
        return tuple(out)

    def _own_state(self, own: np.ndarray) -> tuple[np.ndarray, ...]:
        """Measured position ``(N, 3)``, pitch, yaw (rad) and dead-reckoned speed ``(N,)``."""
        euler = quat_to_euler(own[:, 3:7])
        theta = -euler[:, 1] if self.dim == 3 else np.zeros(self.n)
        return own[:, 0:3].copy(), theta, euler[:, 2], self.u

    def _predicted(self, now: tuple[np.ndarray, ...], h: float) -> tuple[np.ndarray, ...]:
        """The state ``now`` (:meth:`_own_state`) predicted h s ahead with the previous held
        command (second-order Taylor; h = 0: ``now``)."""
        pos, theta, psi, u = now
        if h == 0.0:
            return pos.copy(), theta, psi, u
        a, q, r = self._prev.T
        c, et, ep = uuv_axes(theta, psi)
        acc = a[:, None] * c + (u * q)[:, None] * et + (u * np.cos(theta) * r)[:, None] * ep
        pos = pos + u[:, None] * c * h + 0.5 * acc * h * h
        if self.dim == 2:
            pos[:, 2] = 0.0
        return pos, theta + q * h, psi + r * h, u + a * h

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray) -> np.ndarray:
        """Body-twist command(s) held over [t, t + dt]; see the class docstring.

        With ``midpoint`` (default) the law is evaluated at t + dt/2: the VL state from the
        fit extrapolated half a step (or the exact state there), the own state predicted with
        the previous command, and (a, r) chosen so that the inertial acceleration *at mid-step*
        equals the law's. This removes the O(dt) lag of the zero-order hold (steady-state error
        ~ dt/(2 k0) |d/dt of the slot acceleration|, 2.5e-3 m for the literal VS at dt = 0.01 s).
        """
        ref = np.asarray(reference_poses, float)
        own = np.atleast_2d(np.asarray(own_pose, float))
        if ref.shape != (2, 7) or own.shape != (self.n, 7) or not (
                np.all(np.isfinite(ref)) and np.all(np.isfinite(own))):
            return self._reject("reference/own pose missing or not finite")
        p_now = ref[1, 0:3] - ref[0, 0:3]
        if math.hypot(p_now[0], p_now[1]) < MIN_BASELINE:
            return self._reject("VL1 = VL2 (or vertical baseline): frame B undefined")
        c = self._p[0]
        h = 0.5 * self.dt if c["midpoint"] else 0.0
        r1, v1, a1, p, pd, pdd = self._reference(float(t), ref, h)
        rd, vd, ad = virtual_leader_slot_rates(r1, v1, a1, p, pd, pdd, self.offsets)
        now = self._own_state(own)
        pos, theta, psi, u = self._predicted(now, h)
        eps = c["inverse_eps"]
        degraded = np.zeros(self.n, bool)
        guard = np.zeros(self.n, bool)
        q = np.zeros(self.n)
        if self.dim == 3:
            a, q, r, guard = law_uuv_3d(pos, theta, psi, u, rd, vd, ad, self.k0, self.k1, eps,
                                        c["limits.cos_min"], c["limits.pitch"])
        elif self.law == "polar":
            phi_b, om, omd = angle_rates(p[:2], pd[:2], pdd[:2])
            a, r, degraded = law_polar_2d(pos[:, :2], psi, u, r1[:2], v1[:2], a1[:2],
                                          float(phi_b), float(om), float(omd), self.d,
                                          self.theta, self.k0, self.k1, eps, c["polar.rho_min"])
        else:
            a, r = law_cartesian_2d(pos[:, :2], psi, u, rd[:, :2], vd[:, :2], ad[:, :2],
                                    self.k0, self.k1, eps)
        a, a_sat = _limit(a, c["limits.acceleration"])
        r, r_sat = _limit(r, c["limits.yaw_rate"])
        q, _ = _limit(q, c["limits.pitch_rate"])
        self._prev = np.stack([a, q, r], axis=-1)
        # twist: body rates of the Euler rates at the *current* pitch (what the world inverts)
        _, theta_now, psi_now, u_now = now
        u_cmd = u_now + a * self.dt
        cmd = np.zeros((self.n, 6))
        cmd[:, 0] = u_cmd
        cmd[:, 3] = r * np.sin(theta_now)
        cmd[:, 4] = -q
        cmd[:, 5] = r * np.cos(theta_now)
        self._u0 = u_now.copy()
        self.u = u_cmd
        # status at time t from the measured poses (the slot needs no derivative)
        r1_now, pos_now = ref[0, 0:3].copy(), own[:, 0:3].copy()
        if self.dim == 2:
            r1_now[2] = p_now[2] = 0.0
            pos_now[:, 2] = 0.0
        rd_now = virtual_leader_slot(r1_now, p_now, self.offsets)
        err = pos_now[:, :self.dim] - rd_now[:, :self.dim]
        meas = virtual_leader_spec_of(r1_now, p_now, pos_now)
        ferr = err if self.law == "cartesian" else np.stack(
            [meas[:, 0] - self.d, wrap(meas[:, 1] - self.theta)], axis=-1)
        _, om, omd = angle_rates(p[:2], pd[:2], pdd[:2])
        self._last = dict(t=t, ok=True, err=err, ferr=ferr, meas=meas, u_cmd=u_cmd, psi=psi_now,
                          r=r, a=a, r_sat=r_sat, a_sat=a_sat, degraded=degraded, guard=guard,
                          omega=np.array([float(om), float(omd)]), reason="")
        return cmd[0] if self.single else cmd

    def override_command(self, a: np.ndarray, r: np.ndarray,
                         mask: np.ndarray | None = None) -> None:
        """Replace the last step's (a, r) of the vehicles in ``mask`` (default all) by the
        command actually applied (e.g. after a safety filter, 2-D): the dead-reckoned speed,
        the mid-step prediction and the status ``commanded_*`` follow it."""
        a = np.broadcast_to(np.asarray(a, float), (self.n,))
        r = np.broadcast_to(np.asarray(r, float), (self.n,))
        m = np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)
        self.u = np.where(m, self._u0 + a * self.dt, self.u)
        self._prev[:, 0] = np.where(m, a, self._prev[:, 0])
        self._prev[:, 2] = np.where(m, r, self._prev[:, 2])
        if "u_cmd" in self._last and self._last.get("ok", True):
            self._last = dict(self._last, u_cmd=self.u.copy(),
                              a=np.where(m, a, self._last["a"]), r=np.where(m, r, self._last["r"]))

    def _reject(self, reason: str) -> np.ndarray:
        """Ignore this input: hold the speed, no turning; count it."""
        self._missed += 1
        self._u0 = np.array(self.u, float).copy()
        cmd = np.zeros((self.n, 6))
        cmd[:, 0] = self.u
        self._prev = np.zeros((self.n, 3))
        self._last = dict(self._last, ok=False, reason=reason)
        return cmd[0] if self.single else cmd

    # -- status -----------------------------------------------------------------------------
    def statuses(self) -> list[dict[str, Any]]:
        """FollowerStatus fields of every vehicle for the last step."""
        out = []
        last = self._last
        heading = self._commanded_heading()
        for i, p in enumerate(self._p):
            spec = {"kind": VIRTUAL_LEADER, "reference": "vl1,vl2", "distance": float(self.d[i]),
                    "bearing": float(self.theta[i]), "elevation": float(self.alpha[i]),
                    "offset": [0.0, 0.0, 0.0]}
            st: dict[str, Any] = {"vehicle": p["vehicle"],
                                  "controller": f"virtual_leader/{self.law}",
                                  "commanded": spec, "desired": dict(spec),
                                  "missed_inputs": self._missed,
                                  "input_rejected": not last.get("ok", True)}
            if "err" in last:
                meas = last["meas"][i]
                st.update({
                    "measured": dict(spec, distance=float(meas[0]), bearing=float(meas[1]),
                                     elevation=float(meas[2]) if self.dim == 3 else 0.0),
                    "formation_error": [float(v) for v in last["ferr"][i]],
                    "position_error": float(np.linalg.norm(last["err"][i])),
                    "leader_term_estimate": [float(v) for v in last["omega"]],
                    "leader_term_true": [math.nan, math.nan],
                    "adaptive_gain": 0.0,
                    "commanded_speed": float(last["u_cmd"][i]),
                    "commanded_heading": float(heading[i]),
                    "commanded_yaw_rate": float(last["r"][i]),
                    "commanded_acceleration": float(last["a"][i]),
                    "commanded_steering": 0.0,
                    "yaw_rate_saturated": bool(last["r_sat"][i]),
                    "speed_saturated": bool(last["a_sat"][i]),
                    "distance_clamped": bool(last["degraded"][i]),
                })
            out.append(st)
        return out

    def status_arrays(self) -> dict[str, np.ndarray]:
        """``status.<field>[.<sub>]`` arrays ``(N, ...)`` of the numeric status fields (the
        vectorized form of :meth:`statuses`, for ``sim_world.offline``'s batched path)."""
        n, last = self.n, self._last
        nan = np.full(n, np.nan)
        out: dict[str, np.ndarray] = {}
        meas = last.get("meas", np.full((n, 3), np.nan))
        for name in ("commanded", "desired", "measured"):
            src = meas if name == "measured" else np.stack([self.d, self.theta, self.alpha], -1)
            out[f"status.{name}.kind"] = np.full(n, VIRTUAL_LEADER)
            out[f"status.{name}.distance"] = src[:, 0].copy()
            out[f"status.{name}.bearing"] = src[:, 1].copy()
            out[f"status.{name}.elevation"] = src[:, 2].copy() if self.dim == 3 else np.zeros(n)
            out[f"status.{name}.offset"] = np.zeros((n, 3))
        width = self.dim if self.law == "cartesian" else 2
        err = last.get("err", np.full((n, self.dim), np.nan))
        om = last.get("omega", np.full(2, np.nan))
        false = np.zeros(n, bool)
        out.update({
            "status.formation_error": np.array(last.get("ferr", np.full((n, width), np.nan))),
            "status.position_error": np.linalg.norm(err, axis=-1),
            "status.leader_term_estimate": np.tile(om, (n, 1)),
            "status.leader_term_true": np.full((n, 2), np.nan),
            "status.adaptive_gain": np.zeros(n),
            "status.commanded_speed": np.array(last.get("u_cmd", nan)),
            "status.commanded_heading": self._commanded_heading(),
            "status.commanded_yaw_rate": np.array(last.get("r", nan)),
            "status.commanded_acceleration": np.array(last.get("a", nan)),
            "status.commanded_steering": np.zeros(n),
            "status.speed_saturated": np.array(last.get("a_sat", false)),
            "status.yaw_rate_saturated": np.array(last.get("r_sat", false)),
            "status.distance_clamped": np.array(last.get("degraded", false)),
            "status.input_rejected": np.full(n, not last.get("ok", True)),
            "status.missed_inputs": np.full(n, self._missed),
        })
        return out

    def _commanded_heading(self) -> np.ndarray:
        """``(N,)`` heading at the end of the held step, wrap(psi + r dt) (rad; NaN before
        the first step)."""
        nan = np.full(self.n, np.nan)
        psi, r = np.array(self._last.get("psi", nan)), np.array(self._last.get("r", nan))
        return wrap(psi + r * self.dt)

    def status(self) -> dict[str, Any]:
        """FollowerStatus fields of the (first) vehicle for the last step."""
        return self.statuses()[0]

    def slots(self) -> np.ndarray:
        """``(N, 3)`` slot coordinates b_i in frame B (m)."""
        return self.offsets.copy()

    def learned_state(self, index: int = 0) -> dict[str, np.ndarray]:
        """Nothing is learned (the estimator refills from the pose stream in a few samples)."""
        return {}

    def restore_learned_state(self, state: Mapping[str, np.ndarray], index: int = 0) -> None:
        """Nothing to restore (see :meth:`learned_state`)."""

    def resync(self, index: int = 0) -> None:
        """Nothing to replan: the speed state follows the command the vehicle executed through
        :meth:`override_command` (the safety filter) and the estimator refills from poses."""


def _limit(x: np.ndarray, lim: float) -> tuple[np.ndarray, np.ndarray]:
    if lim <= 0.0:
        return x, np.zeros(x.shape, bool)
    return np.clip(x, -lim, lim), np.abs(x) > lim


def controller_from_params(params: Mapping[str, Any]
                           ) -> VirtualLeaderController | SafeController:
    """The single-vehicle controller of a ROS follower from its flat parameters; wrapped in the
    collision-avoidance :class:`~formation_ctrl.safety.SafeController` when ``safety.enabled``
    is true (the scheme then needs the neighbours)."""
    return wrap_safety(VirtualLeaderController(dict(params)), params)


def batch_from_params(params_list: Sequence[Mapping[str, Any]], *,
                      exact_reference: Any = None) -> VirtualLeaderController | SafeController:
    """One batched controller for many followers (offline; identical math to N singles),
    safety-wrapped like :func:`controller_from_params`."""
    return wrap_safety(VirtualLeaderController(list(params_list),
                                               exact_reference=exact_reference), list(params_list))

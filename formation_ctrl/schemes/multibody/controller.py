"""Constraint-force (Lagrange multiplier) leader–follower formation control (seed 000 §5.3).

Spec: MULTIBODY_CONSTRAINT_FORMATION.md (§5 constraints, multipliers and Baumgarte terms; §6 the
underactuated single-track car). ROS-free, plain numpy.

Each follower i keeps the point ``P_i`` (a distance ``ell`` ahead of its CG) at the offset
``l_i(t)`` in the leader's body frame. Here ``l_i(t)`` is the second-order command-filtered offset
(§5.4). The constraint is

    C_i = p_i + ell R2(psi_i) e1 - h_i(t),   h_i = p_L + R2(psi_L) l_i(t)       (2 rows, inertial)
    fully actuated only:  C_i,3 = psi_i - psi_L                                 (3rd row)

The constraint force is chosen so that ``C'' + K_d C' + K_p C = 0`` (Baumgarte-type
stabilisation). This gives a critically damped error at omega_B = 1 rad/s for K_p = 1, K_d = 2.

* ``variant = "fully_actuated"`` (§5.3, §5.5): multiplier solve
  ``(W M_eta^-1 W^T) lambda = W M_eta^-1 (tau0 - n_eta) + W' eta' + gamma + K_d C' + K_p C``,
  ``tau_eta = -W^T lambda``, body force ``tau = R^T tau_eta``.
* ``variant = "underactuated"`` (§6): the car has only ``mu = [F_x, delta]``. The force is sought
  in ``range(R B)`` (the closed form of §6.2, which equals the generic solve of §6.1; the tests
  check it). Heading is left free (zero dynamics, stable for ell > -l_r while driving forward).
  The lateral force is realised by inverting the front-tyre LPV model:
  ``delta = (v + l_f r)/u + F_yf*/C_f``. Option ``lateral_law = "steady_state"`` uses §6.4's
  map ``delta = a_y (L + K u^2)/u^2`` instead (comparison only).

Command packing (``step`` returns a ``(6,)`` array shaped like a body twist; **not** a twist):

* underactuated car: ``[a_x, delta, 0, 0, 0, 0]``. Here ``a_x = F_x/m`` (m/s^2) is the
  commanded longitudinal drive acceleration (drive force per mass, *including* the compensation
  of driving resistance), and ``delta`` (rad) is the road-wheel steering angle, > 0 left. This is
  an Ackermann-style drive command. ``status()["commanded_speed"]`` holds ``u + a_x dt``, the
  speed setpoint if the message carries a speed.
* fully actuated body: ``[X, Y, 0, 0, 0, N]``, the generalised body-frame forces (N, N) and yaw
  moment (N m) of §3.3.

Information used (decentralised). The follower sees only pose streams: the leader's and its own.

* Leader velocity and acceleration (``leader_feedforward = "estimate"``, the default): a
  Kalman filter on the leader's pose, one per coordinate x, y and unwrapped psi. Its model is a
  constant jerk (states: position, velocity, acceleration, jerk) driven by white snap, and it is
  time-varying from a diffuse start. Chosen over a dirty derivative (spec §9.3: 0.13 m steady)
  because it is lag-free for polynomial motion up to cubic, and it yields psi_L'' as well.
* Baseline for comparison only, ``"truth"`` / ``"truth_no_accel"``: the leader's true eta_L',
  eta_L'' (or eta_L' with eta_L'' = 0, i.e. "acceleration not sent"). They come from the leader's
  prescribed programme carried in this controller's parameters (``leader.*``). The controller
  integrates the nominal leader model in lockstep, as if the leader broadcast its state.
  Decision (layering): the leader's programme and the single-track car model it drives are
  vehicle-side knowledge here (a leader that broadcasts its plan; the same car model the law is
  designed on), so the car model lives in this folder
  (:mod:`formation_ctrl.schemes.multibody.vehicle_model`), which the simulated world uses too.
  Feeding the truth in from the world instead (like the NN scheme's ``leader_twist``) would need
  a leader-acceleration input that no other scheme uses and would change the baseline's numbers
  (the lockstep copy starts from the first received pose).
* Own velocity: a three-point backward difference of its own poses. It is exact for quadratic
  motion, and its error is about dt^2/3 times the jerk. The first sample uses ``initial_speed``
  (an odometer reading at start). Poses are noise-free in simulation. With noisy poses a
  model-based observer or an odometry input would be needed (not implemented).

Sampled implementation (spec silent; the prototype was continuous-time). The command is held
over [t, t + dt]. Evaluated at t, that hold leaves an O(dt) bias: 1.4 mm at 25 s for dt = 0.01 s,
and a steady max of 3.4 mm instead of 1.8 mm. So with ``zoh_compensation`` (default on) the law
is evaluated twice. The first pass at t gives the model acceleration. The second pass uses the own
state, the leader and the filtered offset predicted to t + dt/2, and its command is sent. The
remaining bias is O(dt^2), about 3e-5 m.

Before ``control_start`` (the pre-init phase), the controller only feeds its estimators and
commands "hold": resistance compensation and delta = 0, no lateral/yaw force. The command filter
starts at the first control step from the *actual* offset of P_i (``l(0)`` = measured,
``l'(0) = 0``).

Limits (car): ``|delta| <= limits.delta_max`` (0.5 rad),
``|delta'| <= limits.delta_rate_max`` (applied per step), and
``a_x in [limits.accel_min, limits.accel_max]`` ([-8, 5] m/s^2). For the fully actuated body only
X/m is limited to the same range; Y and N are not limited (the spec gives no limits).
The steering-rate limit (default 1 rad/s) is active only when the law engages at t = 0 with an
initial lateral error. In the nominal V-shape it ramps delta for the first 0.05 s, and afterwards
max |delta'| = 0.31 rad/s. Low speed: the LPV inversion is scheduled with
``max(u, limits.u_min)`` (5 m/s). The law is not meant for u < u_min or reverse (spec §10). No
low-speed controller is implemented.

status() (FollowerStatus fields): ``formation_error`` = C (m, m[, rad]) against the filtered
offset. ``position_error`` = |P_i - (p_L + R2(psi_L) l_c)| (m, final geometry, the spec §9
metric). ``commanded``/``desired``/``measured`` are BODY_OFFSET specs (l_c, filtered l, actual
offset of P). ``leader_term_estimate``/``leader_term_true`` = the Kalman estimate and the truth
(truth modes only, else NaN) of eta_L'' = [x'', y'' (m/s^2), psi'' (rad/s^2)], inertial.
``commanded_acceleration`` = a_x (car) or X/m, and ``commanded_steering`` = delta.
``speed_saturated`` means the a_x limit was active, and ``steering_saturated`` means the
angle/rate limit was active. ``commanded_heading`` is psi_L (fully actuated, heading locked) or
the own heading (car).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from formation_ctrl.params import check_update, validate_params
from formation_ctrl.pose import planar
from formation_ctrl.schemes.contract import ControllerBase
from formation_ctrl.schemes.multibody.car import car_command, n_inertial, rot2, rot3
from formation_ctrl.schemes.multibody.estimator import BackwardDifferentiator, unwrap
from formation_ctrl.schemes.multibody.leader_estimate import LeaderEstimate
from formation_ctrl.schemes.multibody.params import PARAMETERS, check_consistency, model_from
from formation_ctrl.schemes.multibody.solver import (
    constraint,
    jacobian,
    jacobian_dot_eta_dot,
    multiplier_solve,
)
from formation_ctrl.schemes.multibody.truth import LeaderTruth
from formation_ctrl.slots import BODY_OFFSET, body_offset_slot, body_offset_slot_rates


def filter_step(l: np.ndarray, l_dot: np.ndarray, l_cmd: np.ndarray, omega: float, h: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Exact step of ``l'' = w^2 (l_c - l) - 2 w l'`` over h (s) (critically damped)."""
    e0, ed0 = l - l_cmd, l_dot
    b = ed0 + omega * e0
    decay = math.exp(-omega * h)
    e = (e0 + b * h) * decay
    ed = (b - omega * (e0 + b * h)) * decay
    return l_cmd + e, ed


def controller_from_params(params: dict[str, Any]) -> "MultibodyController":
    """A controller from a flat parameter dict (defaults for missing names).

    Raises:
        ParameterError: unknown name, wrong type, out of range, or inconsistent values.
    """
    p = validate_params(PARAMETERS, params)
    check_consistency(p)
    return MultibodyController(p)


class MultibodyController(ControllerBase):
    """One follower of the multibody formation (see module docstring). Build with
    :func:`controller_from_params`."""

    def __init__(self, p: dict[str, Any]) -> None:
        self._apply(p)
        self._kf = LeaderEstimate((p["estimator.position_noise"],) * 2 + (p["estimator.yaw_noise"],),
                                  (p["estimator.snap_density"],) * 2 + (p["estimator.yaw_snap_density"],),
                                  p["estimator.adaptive_noise"])
        self._truth = LeaderTruth(p, self.model) if p["leader_feedforward"] != "estimate" else None
        self._diff = BackwardDifferentiator()
        self._psi_l: float | None = None
        self._psi: float | None = None
        self._l: np.ndarray | None = None
        self._l_dot = np.zeros(2)
        self._t_last: float | None = None
        self._delta_prev = 0.0
        self._missed = 0
        self._truth_prev: tuple[float, np.ndarray] | None = None
        self._last_cmd = np.zeros(6)
        self._status: dict[str, Any] = {}

    # ----------------------------------------------------------------- parameters
    def _apply(self, p: dict[str, Any]) -> None:
        self.params = dict(p)
        self.model = model_from(p)
        self.fully = p["variant"] == "fully_actuated"
        self.ell = p["lookahead"]
        self.l_cmd = np.asarray(p["spec.offset"][:2], float)

    def update_params(self, changed: dict[str, Any]) -> None:
        """Change ``runtime`` parameters; all-or-nothing.

        Raises:
            ParameterError: unknown or non-runtime name, invalid value; the controller is unchanged.
        """
        check_update(PARAMETERS, self.params, changed)
        merged = validate_params(PARAMETERS, {**self.params, **changed})
        check_consistency(merged)
        self._apply(merged)

    # ----------------------------------------------------------------- step
    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray) -> np.ndarray:
        """Command for [t, t + dt] from the leader pose ``reference_poses[0]`` and ``own_pose``.

        Returns ``(6,)``: car ``[a_x, delta, 0, 0, 0, 0]``, fully actuated ``[X, Y, 0, 0, 0, N]``.
        """
        ref = np.asarray(reference_poses, float).reshape(-1, 7)
        own = np.asarray(own_pose, float).reshape(7)
        if (not (np.all(np.isfinite(ref[0])) and np.all(np.isfinite(own)) and math.isfinite(t)))\
                or (self._t_last is not None and t <= self._t_last):
            self._missed += 1
            self._status.update(input_rejected=True, missed_inputs=self._missed)
            return self._last_cmd.copy()
        self._t_last = t
        eta_l = planar(ref[0])
        eta = planar(own)
        self._psi_l = unwrap(float(eta_l[2]), self._psi_l)
        self._psi = unwrap(float(eta[2]), self._psi)
        eta_l[2], eta[2] = self._psi_l, self._psi
        self._kf.update(t, eta_l)
        eta_dot = self._own_velocity(t, eta)
        est = self._kf.estimate()
        truth = self._truth.derivatives(t, eta_l) if self._truth is not None else None
        if t < self.params["control_start"] - 1e-9 or eta_dot is None:
            cmd = self._hold(eta, eta_dot)
        else:
            cmd = self._control(t, eta, eta_dot, eta_l, est, truth)
        self._last_cmd = cmd
        return cmd.copy()

    def _own_velocity(self, t: float, eta: np.ndarray) -> np.ndarray | None:
        d = self._diff.update(t, eta)
        if d is None and self.params["initial_speed"] >= 0.0:
            u0 = self.params["initial_speed"]
            d = np.array([u0 * math.cos(eta[2]), u0 * math.sin(eta[2]), 0.0])
        return d

    def _hold(self, eta: np.ndarray, eta_dot: np.ndarray | None) -> np.ndarray:
        u = 0.0 if eta_dot is None else float(rot2(eta[2])[:, 0] @ eta_dot[:2])
        fx = self.model.resistance(u)
        cmd = np.zeros(6)
        cmd[0] = fx if self.fully else fx / self.model.m
        self._delta_prev = 0.0
        self._status = self._base_status(u, fx / self.model.m, 0.0)
        return cmd

    def _leader_terms(self, est: tuple, truth: tuple | None, t: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eta_L', eta_L'', eta_L''') used by the law, per ``leader_feedforward``."""
        mode = self.params["leader_feedforward"]
        if mode == "estimate":
            return est[1], est[2], est[3]
        if mode == "truth_no_accel":
            return truth[0], np.zeros(3), np.zeros(3)
        prev = self._truth_prev
        jerk = (truth[1] - prev[1]) / (t - prev[0]) if prev is not None else np.zeros(3)
        self._truth_prev = (t, truth[1])
        return truth[0], truth[1], jerk

    def _law(self, eta, eta_dot, eta_l, eta_l_dot, eta_l_ddot, l, l_dot, l_ddot) -> dict:
        """Unsaturated law at one instant: constraint terms, raw command, model acceleration."""
        p = self.params
        h, hd, hdd = body_offset_slot_rates(eta_l, eta_l_dot, eta_l_ddot, l, l_dot, l_ddot)
        w = jacobian(eta, self.ell, self.fully)
        c = constraint(eta, h, self.ell, eta_l[2] if self.fully else None)
        c_dot = w @ eta_dot - (np.append(hd, eta_l_dot[2]) if self.fully else hd)
        wdot = jacobian_dot_eta_dot(eta, eta_dot, self.ell, self.fully)
        rr = rot3(eta[2])
        nu = rr.T @ eta_dot
        u_s = max(float(nu[0]), p["limits.u_min"])
        kp, kd = p["gains.kp"], p["gains.kd"]
        m_eta, n_eta = n_inertial(eta, eta_dot, self.model.n_body(nu, u_s), self.model.mass_matrix)
        if self.fully:
            gamma = -np.append(hdd, eta_l_ddot[2])
            lam = multiplier_solve(w, m_eta, np.zeros(3), n_eta, wdot, gamma, c, c_dot, kp, kd)
            tau_eta = -w.T @ lam
            raw = rr.T @ tau_eta
        else:
            a_des = rot2(eta[2]).T @ (hdd - kd * c_dot - kp * c)
            raw = np.array(car_command(a_des, nu, self.model, self.ell, u_s, p["lateral_law"]))
            tau_eta = rr @ (self.model.input_matrix @ raw)
        eta_ddot = np.linalg.solve(m_eta, tau_eta - n_eta)
        return {"h": h, "c": c, "c_dot": c_dot, "nu": nu, "raw": raw, "eta_ddot": eta_ddot}

    def _control(self, t, eta, eta_dot, eta_l, est, truth) -> np.ndarray:
        p = self.params
        dt = p["dt"]
        eta_l_dot, eta_l_ddot, eta_l_jerk = self._leader_terms(est, truth, t)
        # command filter: starts from the measured offset of P at the first control step
        rl = rot2(eta_l[2])
        p_pt = eta[:2] + self.ell * rot2(eta[2])[:, 0]
        measured = rl.T @ (p_pt - eta_l[:2])
        omega = p["filter.omega_c"]
        if omega <= 0.0:
            self._l, self._l_dot = self.l_cmd.copy(), np.zeros(2)
        elif self._l is None:
            self._l = measured.copy()

        def l_acc(l, ld):
            return omega ** 2 * (self.l_cmd - l) - 2.0 * omega * ld if omega > 0.0 else np.zeros(2)

        now = self._law(eta, eta_dot, eta_l, eta_l_dot, eta_l_ddot, self._l, self._l_dot,
                        l_acc(self._l, self._l_dot))
        raw = now["raw"]
        if p["zoh_compensation"]:
            # the command is held over [t, t + dt]: aim it at the interval's midpoint
            hh = 0.5 * dt
            acc = now["eta_ddot"]
            eta_m = eta + hh * eta_dot + 0.5 * hh * hh * acc
            eta_dot_m = eta_dot + hh * acc
            lead_m = eta_l + hh * eta_l_dot + 0.5 * hh * hh * eta_l_ddot
            lead_dot_m = eta_l_dot + hh * eta_l_ddot
            lead_ddot_m = eta_l_ddot + hh * eta_l_jerk
            if omega > 0.0:
                l_m, ld_m = filter_step(self._l, self._l_dot, self.l_cmd, omega, hh)
            else:
                l_m, ld_m = self._l, self._l_dot
            raw = self._law(eta_m, eta_dot_m, lead_m, lead_dot_m, lead_ddot_m, l_m, ld_m,
                            l_acc(l_m, ld_m))["raw"]
        if self.fully:
            cmd, a_x, delta, sat_a, sat_d = self._saturate_body(raw)
        else:
            cmd, a_x, delta, sat_a, sat_d = self._saturate_car(raw[0], raw[1], dt)
        l_now = self._l.copy()
        if omega > 0.0:  # advance the command filter to t + dt
            self._l, self._l_dot = filter_step(self._l, self._l_dot, self.l_cmd, omega, dt)
        slot_cmd = body_offset_slot(eta_l, self.l_cmd)
        st = self._base_status(float(now["nu"][0]), a_x, delta)
        st.update(
            commanded=self._spec_dict(self.l_cmd), desired=self._spec_dict(l_now),
            measured=self._spec_dict(measured), formation_error=[float(x) for x in now["c"]],
            position_error=float(np.linalg.norm(p_pt - slot_cmd)),
            leader_term_estimate=[float(x) for x in est[2]],
            reference_motion_estimate=[float(x) for x in (*est[1], *est[2])],
            leader_term_true=([float(x) for x in truth[1]] if truth is not None else [math.nan] * 3),
            commanded_heading=float(eta_l[2]) if self.fully else float(eta[2]),
            speed_saturated=bool(sat_a), steering_saturated=bool(sat_d))
        self._status = st
        return cmd

    def _saturate_body(self, tau: np.ndarray):
        p = self.params
        m = self.model.m
        fx = float(np.clip(tau[0], p["limits.accel_min"] * m, p["limits.accel_max"] * m))
        return (np.array([fx, tau[1], 0.0, 0.0, 0.0, tau[2]]), fx / m, 0.0,
                abs(fx - tau[0]) > 1e-9, False)

    def _saturate_car(self, fx: float, delta: float, dt: float):
        p = self.params
        a_raw = fx / self.model.m
        a_x = min(max(a_raw, p["limits.accel_min"]), p["limits.accel_max"])
        d_rate = p["limits.delta_rate_max"] * dt
        d_lim = min(max(delta, self._delta_prev - d_rate), self._delta_prev + d_rate)
        d_lim = min(max(d_lim, -p["limits.delta_max"]), p["limits.delta_max"])
        self._delta_prev = d_lim
        return (np.array([a_x, d_lim, 0.0, 0.0, 0.0, 0.0]), a_x, d_lim, a_x != a_raw,
                abs(d_lim - delta) > 1e-12)

    # ----------------------------------------------------------------- status
    def _spec_dict(self, offset: np.ndarray) -> dict[str, Any]:
        return {"kind": BODY_OFFSET, "reference": self.params["spec.reference"], "distance": 0.0,
                "bearing": 0.0, "elevation": 0.0,
                "offset": [float(offset[0]), float(offset[1]), 0.0]}

    def _base_status(self, u: float, a_x: float, delta: float) -> dict[str, Any]:
        nan3 = [math.nan] * (3 if self.fully else 2)
        return {"controller": f"multibody/{self.params['variant']}",
                "commanded": self._spec_dict(self.l_cmd), "desired": self._spec_dict(self.l_cmd),
                "measured": self._spec_dict(np.full(2, math.nan)), "formation_error": nan3,
                "position_error": math.nan, "leader_term_estimate": [math.nan] * 3,
                "leader_term_true": [math.nan] * 3, "commanded_heading": 0.0,
                "speed_saturated": False, "steering_saturated": False,
                "commanded_speed": float(u + a_x * self.params["dt"]),
                "commanded_acceleration": float(a_x), "commanded_steering": float(delta),
                "commanded_yaw_rate": 0.0, "adaptive_gain": 0.0,
                "input_rejected": False, "missed_inputs": self._missed}

    def status(self) -> dict[str, Any]:
        """FollowerStatus fields of the last step (see module docstring for their meaning)."""
        return dict(self._status)

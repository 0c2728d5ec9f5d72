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
  in ``range(R B)`` (the closed form of §6.2, which equals the generic solve
  :func:`actuated_solve`). Heading is left free (zero dynamics, stable for ell > -l_r while
  driving forward). The lateral force is realised by inverting the front-tyre LPV model:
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
  designed on), so the car model lives in :mod:`formation_ctrl.vehicle_models`, which the
  simulated world uses too. Feeding the truth in from the world instead (like the NN scheme's
  ``leader_twist``) would need a leader-acceleration input that no other scheme uses and would
  change the baseline's numbers (the lockstep copy starts from the first received pose).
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
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_ctrl import vehicle_models
from formation_ctrl.geometry import wrap
from formation_ctrl.params import ParameterError, ParamSpec, validate_params
from formation_ctrl.pose import planar
from formation_ctrl.schemes.multibody.leader_estimate import LeaderEstimate

S2 = np.array([[0.0, -1.0], [1.0, 0.0]])
S3 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
VARIANTS = ("underactuated", "fully_actuated")
LATERAL_LAWS = ("exact", "steady_state")
FEEDFORWARD = ("estimate", "truth", "truth_no_accel")
BODY_OFFSET = 2  # FormationSpec.kind


# =========================================================================== design model

@dataclass(frozen=True)
class DesignModel:
    """The controller's car model (spec §3.2/§3.4; linear tyres, LPV in u)."""

    m: float = 1500.0
    iz: float = 2500.0
    lf: float = 1.2
    lr: float = 1.5
    cf: float = 80_000.0
    cr: float = 100_000.0
    ca: float = 0.40
    fr: float = 0.015
    g: float = 9.81

    @property
    def mass_matrix(self) -> np.ndarray:
        """M = diag(m, m, I_z) ``(3, 3)``."""
        return np.diag([self.m, self.m, self.iz])

    @property
    def input_matrix(self) -> np.ndarray:
        """B ``(3, 2)`` mapping mu = [F_x, delta] to body forces (§3.2)."""
        return np.array([[1.0, 0.0], [0.0, self.cf], [0.0, self.lf * self.cf]])

    @property
    def understeer_gradient(self) -> float:
        """K (s^2/m)."""
        big_l = self.lf + self.lr
        return self.m * (self.lr * self.cr - self.lf * self.cf) / (big_l * self.cf * self.cr)

    def resistance(self, u: float) -> float:
        """F_res(u) = c_a u|u| + f_r m g tanh(u/0.5) (N); same smoothing as the plant."""
        return self.ca * u * abs(u) + self.fr * self.m * self.g * math.tanh(u / 0.5)

    def n_body(self, nu: np.ndarray, u_sched: float | None = None) -> np.ndarray:
        """n(nu) ``(3,)`` of §3.2 (Coriolis, resistance, tyres at delta = 0), body frame (N, N, N m).

        ``u_sched`` replaces u in the tyre denominators (speed floor); default u.
        """
        u, v, r = nu
        us = u if u_sched is None else u_sched
        yf = (v + self.lf * r) / us
        yr = (v - self.lr * r) / us
        return np.array([-self.m * v * r + self.resistance(u),
                         self.m * u * r + self.cf * yf + self.cr * yr,
                         self.lf * self.cf * yf - self.lr * self.cr * yr])


def rot2(psi: float) -> np.ndarray:
    """R2(psi) ``(2, 2)``, body -> inertial."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def rot3(psi: float) -> np.ndarray:
    """R(psi) ``(3, 3)``, body -> inertial (planar)."""
    out = np.eye(3)
    out[:2, :2] = rot2(psi)
    return out


def n_inertial(eta: np.ndarray, eta_dot: np.ndarray, n_b: np.ndarray, mass: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(M_eta, n_eta)`` of §4: ``M_eta = R M R^T``, ``n_eta = R n - M_eta psi' S3 eta'``."""
    rr = rot3(eta[2])
    m_eta = rr @ mass @ rr.T
    return m_eta, rr @ n_b - m_eta @ (eta_dot[2] * S3 @ eta_dot)


# =========================================================================== constraints

def slot(leader: np.ndarray, leader_dot: np.ndarray, leader_ddot: np.ndarray,
         l: np.ndarray, l_dot: np.ndarray, l_ddot: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(h, h', h'')`` ``(2,)`` each: the slot ``p_L + R2(psi_L) l`` and its derivatives (§5.4).

    Args:
        leader, leader_dot, leader_ddot: ``(3,)`` eta_L, eta_L', eta_L'' (inertial; m, rad, /s, /s^2).
        l, l_dot, l_ddot: ``(2,)`` offset in the leader frame and its derivatives (m, m/s, m/s^2).
    """
    rl = rot2(leader[2])
    w, wd = leader_dot[2], leader_ddot[2]
    h = leader[:2] + rl @ l
    hd = leader_dot[:2] + rl @ (w * S2 @ l + l_dot)
    hdd = leader_ddot[:2] + rl @ ((wd * S2 - w * w * np.eye(2)) @ l + 2.0 * w * S2 @ l_dot + l_ddot)
    return h, hd, hdd


def constraint(eta: np.ndarray, h: np.ndarray, ell: float, psi_leader: float | None = None
               ) -> np.ndarray:
    """C ``(2,)`` or ``(3,)`` (with the heading row when ``psi_leader`` is given), m and rad."""
    c, s = math.cos(eta[2]), math.sin(eta[2])
    pos = np.array([eta[0] + ell * c - h[0], eta[1] + ell * s - h[1]])
    if psi_leader is None:
        return pos
    return np.append(pos, wrap(eta[2] - psi_leader))


def jacobian(eta: np.ndarray, ell: float, heading: bool) -> np.ndarray:
    """W = dC/d eta ``(p, 3)``, p = 3 with the heading row, else 2."""
    c, s = math.cos(eta[2]), math.sin(eta[2])
    w = np.array([[1.0, 0.0, -ell * s], [0.0, 1.0, ell * c], [0.0, 0.0, 1.0]])
    return w if heading else w[:2]


def jacobian_dot_eta_dot(eta: np.ndarray, eta_dot: np.ndarray, ell: float, heading: bool
                         ) -> np.ndarray:
    """W' eta' ``(p,)`` = ``-ell psi'^2 R2(psi) e1`` (+ 0)."""
    c, s = math.cos(eta[2]), math.sin(eta[2])
    out = -ell * eta_dot[2] ** 2 * np.array([c, s])
    return np.append(out, 0.0) if heading else out


def multiplier_solve(w: np.ndarray, m_eta: np.ndarray, tau0: np.ndarray, n_eta: np.ndarray,
                     wdot_etadot: np.ndarray, gamma: np.ndarray, c: np.ndarray, c_dot: np.ndarray,
                     kp: np.ndarray | float, kd: np.ndarray | float) -> np.ndarray:
    """Lagrange multipliers lambda ``(p,)`` of §5.3 (Baumgarte-stabilised).

    Solves ``(W M^-1 W^T) lambda = W M^-1 (tau0 - n_eta) + W' eta' + gamma + K_d C' + K_p C`` so
    that with ``tau_eta = tau0 - W^T lambda`` the constraint obeys ``C'' + K_d C' + K_p C = 0``.
    """
    m_inv_wt = np.linalg.solve(m_eta, w.T)
    rhs = w @ np.linalg.solve(m_eta, tau0 - n_eta) + wdot_etadot + gamma + kd * c_dot + kp * c
    return np.linalg.solve(w @ m_inv_wt, rhs)


def actuated_solve(w: np.ndarray, m_eta: np.ndarray, rb: np.ndarray, n_eta: np.ndarray,
                   wdot_etadot: np.ndarray, h_ddot: np.ndarray, c: np.ndarray, c_dot: np.ndarray,
                   kp: float, kd: float) -> np.ndarray:
    """Actuator values mu ``(k,)`` with the constraint force in range(R B) (§6.1).

    ``(W M^-1 R B) mu = W M^-1 n_eta - W' eta' + h'' - K_d C' - K_p C`` (square: k = p).
    """
    lhs = w @ np.linalg.solve(m_eta, rb)
    rhs = w @ np.linalg.solve(m_eta, n_eta) - wdot_etadot + h_ddot - kd * c_dot - kp * c
    return np.linalg.solve(lhs, rhs)


def car_command(a_des_body: np.ndarray, nu: np.ndarray, model: DesignModel, ell: float,
                u_sched: float, lateral_law: str = "exact") -> tuple[float, float]:
    """``(F_x, delta)`` (N, rad) of §6.2 (``"exact"``) or §6.4 (``"steady_state"``).

    Args:
        a_des_body: ``(2,)`` desired acceleration of P in the body frame,
            ``R2(psi)^T (h'' - K_d C' - K_p C)`` (m/s^2).
        nu: ``(3,)`` [u, v, r] (m/s, m/s, rad/s).
        u_sched: scheduling speed ``max(u, u_min)`` (m/s).
    """
    u, v, r = nu
    fx = model.m * (a_des_body[0] + ell * r * r) + model.resistance(u)
    if lateral_law == "steady_state":
        big_l = model.lf + model.lr
        return fx, a_des_body[1] * (big_l + model.understeer_gradient * u_sched ** 2) / u_sched ** 2
    fyr = -model.cr * (v - model.lr * r) / u_sched
    fyf = ((a_des_body[1] - fyr * (1.0 / model.m - ell * model.lr / model.iz))
           / (1.0 / model.m + ell * model.lf / model.iz))
    return fx, (v + model.lf * r) / u_sched + fyf / model.cf



# =========================================================================== estimators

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


def _unwrap(psi: float, previous: float | None) -> float:
    if previous is None:
        return psi
    return previous + wrap(psi - previous)


def filter_step(l: np.ndarray, l_dot: np.ndarray, l_cmd: np.ndarray, omega: float, h: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Exact step of ``l'' = w^2 (l_c - l) - 2 w l'`` over h (s) (critically damped)."""
    e0, ed0 = l - l_cmd, l_dot
    b = ed0 + omega * e0
    decay = math.exp(-omega * h)
    e = (e0 + b * h) * decay
    ed = (b - omega * (e0 + b * h)) * decay
    return l_cmd + e, ed


# =========================================================================== parameters

_VEHICLE = DesignModel()
PARAMETERS: list[ParamSpec] = [
    ParamSpec("variant", "underactuated", "follower model: underactuated car (F_x, delta) or "
              "fully actuated body (X, Y, N)", choices=VARIANTS),
    ParamSpec("dt", 0.01, "control step (s); also the leader-truth integration step", 1e-4, 1.0),
    ParamSpec("control_start", 0.0, "scenario time (s) of the first control step; before it the "
              "follower only feeds its estimators and holds speed", -1e6, 1e6),
    ParamSpec("initial_speed", -1.0, "own surge speed at the first sample (m/s, odometer); < 0: "
              "unknown (first command holds resistance at u = 0)", -1.0, 100.0),
    ParamSpec("spec.reference", "leader", "name of the leader vehicle"),
    ParamSpec("spec.offset", [-10.0, 0.0, 0.0], "commanded offset l_c of P in the leader's body "
              "frame [x fwd, y left, z] (m); z ignored", -1e3, 1e3, length=3),
    ParamSpec("gains.kp", 1.0, "Baumgarte K_p (1/s^2)", 1e-6, 1e4),
    ParamSpec("gains.kd", 2.0, "Baumgarte K_d (1/s)", 1e-6, 1e3),
    ParamSpec("filter.omega_c", 1.0, "command-filter bandwidth omega_c (rad/s); 0: no filter "
              "(l = l_c)", 0.0, 100.0),
    ParamSpec("lookahead", 0.0, "ell: constrained point ahead of the CG (m); must be > -l_r and "
              "> -I_z/(m l_f)", -10.0, 20.0),
    ParamSpec("lateral_law", "exact", "car lateral inversion: exact LPV front-tyre inversion "
              "(§6.2) or steady-state LPV gain (§6.4, comparison)", choices=LATERAL_LAWS),
    ParamSpec("zoh_compensation", True, "aim the held command at the middle of [t, t + dt] "
              "(model-based half-step prediction); removes the O(dt) hold bias"),
    ParamSpec("leader_feedforward", "estimate", "leader velocity/acceleration: own Kalman "
              "estimate from poses, or (baseline) the truth with/without acceleration",
              choices=FEEDFORWARD),
    ParamSpec("vehicle.m", _VEHICLE.m, "design mass (kg)", 1.0, 1e5),
    ParamSpec("vehicle.iz", _VEHICLE.iz, "design yaw inertia (kg m^2)", 1.0, 1e6),
    ParamSpec("vehicle.lf", _VEHICLE.lf, "CG to front axle (m)", 0.05, 10.0),
    ParamSpec("vehicle.lr", _VEHICLE.lr, "CG to rear axle (m)", 0.05, 10.0),
    ParamSpec("vehicle.cf", _VEHICLE.cf, "front axle cornering stiffness (N/rad)", 1.0, 1e7),
    ParamSpec("vehicle.cr", _VEHICLE.cr, "rear axle cornering stiffness (N/rad)", 1.0, 1e7),
    ParamSpec("vehicle.ca", _VEHICLE.ca, "aerodynamic drag coefficient 1/2 rho C_d A (N s^2/m^2)",
              0.0, 100.0),
    ParamSpec("vehicle.fr", _VEHICLE.fr, "rolling-resistance coefficient", 0.0, 1.0),
    ParamSpec("vehicle.g", _VEHICLE.g, "gravity (m/s^2)", 0.1, 100.0),
    ParamSpec("limits.delta_max", 0.5, "steering angle limit |delta| (rad)", 0.0, 1.5),
    ParamSpec("limits.delta_rate_max", 1.0, "steering rate limit |delta'| (rad/s)", 0.0, 100.0),
    ParamSpec("limits.accel_min", -8.0, "lower limit of a_x = F_x/m (m/s^2)", -50.0, 0.0),
    ParamSpec("limits.accel_max", 5.0, "upper limit of a_x = F_x/m (m/s^2)", 0.0, 50.0),
    ParamSpec("limits.u_min", 5.0, "speed floor of the LPV scheduling (m/s)", 0.1, 100.0),
    ParamSpec("estimator.position_noise", 0.01, "leader KF: position measurement std (m)", 1e-9, 10.0),
    ParamSpec("estimator.yaw_noise", 0.001, "leader KF: yaw measurement std (rad)", 1e-12, 1.0),
    ParamSpec("estimator.snap_density", 30.0, "leader KF: white-snap density (m/s^4/sqrt(Hz))",
              1e-6, 1e6),
    ParamSpec("estimator.yaw_snap_density", 3.0, "leader KF: yaw white-snap density "
              "(rad/s^4/sqrt(Hz))", 1e-6, 1e6),
    ParamSpec("estimator.adaptive_noise", True, "leader KF: estimate the pose noise from the "
              "stream (the noise parameters are then its start value)"),
    ParamSpec("leader.speed_mean", 30.0, "truth baseline: leader speed programme mean (m/s)", 0.0, 100.0),
    ParamSpec("leader.speed_amplitude", 5.0, "truth baseline: u_L = mean - amplitude cos(2 pi t/T) "
              "(m/s)", -100.0, 100.0),
    ParamSpec("leader.speed_period", 20.0, "truth baseline: speed programme period T (s)", 1e-3, 1e6),
    ParamSpec("leader.steer_t0", [2.0, 12.0], "truth baseline: steering pulse starts (s)"),
    ParamSpec("leader.steer_t1", [12.0, 22.0], "truth baseline: steering pulse ends (s)"),
    ParamSpec("leader.steer_amplitude", [-0.03, 0.02], "truth baseline: sin^2 pulse amplitudes (rad)"),
    ParamSpec("leader.substeps", 2, "truth baseline: RK4 sub-steps per dt (as the world)", 1, 1000),
]
_SPECS = {s.name: s for s in PARAMETERS}
RUNTIME_PARAMETERS = frozenset({
    "spec.offset", "gains.kp", "gains.kd", "filter.omega_c", "lateral_law",
    "limits.delta_max", "limits.delta_rate_max", "limits.accel_min", "limits.accel_max",
    "limits.u_min"})


def _check_consistency(p: dict[str, Any]) -> None:
    model = _model_from(p)
    ell = p["lookahead"]
    if p["variant"] == "underactuated" and not (ell > -model.lr and ell > -model.iz / (model.m * model.lf)):
        raise ParameterError(f"parameter 'lookahead': {ell} makes the zero dynamics unstable "
                             f"(need > {-min(model.lr, model.iz / (model.m * model.lf)):.3f} m)")
    if p["limits.accel_min"] >= p["limits.accel_max"]:
        raise ParameterError("parameter 'limits.accel_min' must be < 'limits.accel_max'")
    if not (len(p["leader.steer_t0"]) == len(p["leader.steer_t1"]) == len(p["leader.steer_amplitude"])):
        raise ParameterError("parameters 'leader.steer_t0/t1/amplitude' need equal lengths")


def _model_from(p: dict[str, Any]) -> DesignModel:
    return DesignModel(**{k: p[f"vehicle.{k}"] for k in ("m", "iz", "lf", "lr", "cf", "cr", "ca", "fr", "g")})


def controller_from_params(params: dict[str, Any]) -> "MultibodyController":
    """A controller from a flat parameter dict (defaults for missing names).

    Raises:
        ParameterError: unknown name, wrong type, out of range, or inconsistent values.
    """
    p = validate_params(PARAMETERS, params)
    _check_consistency(p)
    return MultibodyController(p)


# =========================================================================== controller

_TRUTH_CACHE: dict[tuple, dict[str, Any]] = {}


class _LeaderTruth:
    """Lockstep copy of the nominal leader (baseline 'truth' modes only)."""

    def __init__(self, p: dict[str, Any], model: DesignModel) -> None:
        self.prog = vehicle_models.LeaderProgramme(
            p["leader.speed_mean"], p["leader.speed_amplitude"], p["leader.speed_period"],
            tuple(p["leader.steer_t0"]), tuple(p["leader.steer_t1"]),
            tuple(p["leader.steer_amplitude"]))
        self.vp = vehicle_models.VehicleParams(m=model.m, iz=model.iz, lf=model.lf, lr=model.lr,
                                               cf=model.cf, cr=model.cr, ca=model.ca, fr=model.fr,
                                               g=model.g)
        self.dt, self.substeps = p["dt"], p["leader.substeps"]
        self.x: np.ndarray | None = None
        self.t = 0.0

    def derivatives(self, t: float, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True (eta', eta'') at t; starts from the first pose with v = r = 0, u = u_L(t).

        The trajectory is a pure function of (programme, model, dt, substeps, start), memoised
        per process so that followers in one process integrate it once.
        """
        if self.x is None:
            x0 = vehicle_models.initial_state(eta[0], eta[1], eta[2], self.prog.speed(t))
            key = (self.prog, self.vp, self.dt, self.substeps, t, tuple(x0))
            self._traj = _TRUTH_CACHE.setdefault(key, {"t0": t, "x": [x0], "d": []})
            self.x = x0
        traj = self._traj
        k = int(round((t - traj["t0"]) / self.dt))
        fn = self.prog.input_fn(self.vp)
        while len(traj["x"]) <= k:
            i = len(traj["x"]) - 1
            traj["x"].append(vehicle_models.rk4_step(traj["x"][i], traj["t0"] + i * self.dt, self.dt,
                                                fn, self.vp, self.substeps))
        while len(traj["d"]) <= k:
            i = len(traj["d"])
            traj["d"].append(vehicle_models.leader_derivatives(traj["x"][i], traj["t0"] + i * self.dt,
                                                          self.prog, self.vp))
        return traj["d"][k]


class MultibodyController:
    """One follower of the multibody formation (see module docstring). Build with
    :func:`controller_from_params`."""

    def __init__(self, p: dict[str, Any]) -> None:
        self._apply(p)
        self._kf = LeaderEstimate((p["estimator.position_noise"],) * 2 + (p["estimator.yaw_noise"],),
                                  (p["estimator.snap_density"],) * 2 + (p["estimator.yaw_snap_density"],),
                                  p["estimator.adaptive_noise"])
        self._truth = _LeaderTruth(p, self.model) if p["leader_feedforward"] != "estimate" else None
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
        self.model = _model_from(p)
        self.fully = p["variant"] == "fully_actuated"
        self.ell = p["lookahead"]
        self.l_cmd = np.asarray(p["spec.offset"][:2], float)

    def update_params(self, changed: dict[str, Any]) -> None:
        """Change runtime parameters (``RUNTIME_PARAMETERS``); all-or-nothing.

        Raises:
            ParameterError: unknown or non-runtime name, invalid value; the controller is unchanged.
        """
        fixed = sorted(set(changed) - RUNTIME_PARAMETERS)
        unknown = [n for n in fixed if n not in _SPECS]
        if unknown:
            raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}")
        if fixed:
            raise ParameterError(f"parameter(s) {', '.join(fixed)} cannot be changed at runtime; "
                                 f"runtime: {', '.join(sorted(RUNTIME_PARAMETERS))}")
        merged = validate_params(PARAMETERS, {**self.params, **changed})
        _check_consistency(merged)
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
        self._psi_l = _unwrap(float(eta_l[2]), self._psi_l)
        self._psi = _unwrap(float(eta[2]), self._psi)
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
        h, hd, hdd = slot(eta_l, eta_l_dot, eta_l_ddot, l, l_dot, l_ddot)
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
        slot_cmd = eta_l[:2] + rl @ self.l_cmd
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

"""Planar vehicle dynamics ``M nu' + n(nu) = tau`` (spec MULTIBODY_CONSTRAINT_FORMATION §3).

Vehicle-side code: the single-track car model is shared by the simulated plants of the multibody
world (:mod:`formation_ctrl.schemes.multibody.world`) and by the multibody controller's 'truth'
baselines, which integrate the nominal leader (its :class:`LeaderProgramme`, as if the leader
broadcast its programme). It imports nothing from ``sim_world``.

Pure model functions ``f(x, w, p) -> dx`` with the parameters as a frozen data object, in the
style of commonroad-vehicle-models, vectorized over a leading batch axis (one row per vehicle),
and a fixed-step RK4 integrator.

One model covers every vehicle of the multibody scheme: a rigid car body with a front and a rear
axle tyre, driven by generalised body-frame forces and a road-wheel steering angle.

State ``x`` ``(..., 7)``: ``[X, Y, psi, u, v, r, delta]``. X, Y (m) and yaw psi (rad) are
inertial. Surge u, sway v (m/s, body frame: x forward, y left) and yaw rate r (rad/s) are body
velocities. delta (rad) is the actual road-wheel steering angle (> 0 turns left).

Input ``w`` ``(..., 4)``: ``[X_b, Y_b, N_b, delta_cmd]``. These are the generalised forces in the
body frame (N, N, N m) and the commanded steering angle (rad).

* underactuated single-track car (§3.2): ``w = [F_x, 0, 0, delta_cmd]`` (see :func:`car_input`);
* fully actuated body (§3.3): ``w = [X, Y, N, 0]``. The tyres stay passive at delta = 0, and the
  actuator supplies the free force.

The tyre model is chosen by ``VehicleParams.tyre``:

* ``"linear"``: the design/nominal model of §3.2. Small slip angles ``alpha_f = delta - (v + l_f
  r)/u``, ``F_y = C alpha``, no delta coupling. This is the LPV model in u.
* ``"tanh"``: the robustness plant of §9.3. Slip ``alpha_f = delta - atan((v + l_f r)/u)``,
  saturation ``F_y = D tanh(C alpha / D)`` with ``D = mu F_z``, and the front force acts along the
  wheel (``cos delta`` lateral/yaw, ``-sin delta`` longitudinal).
* ``"pacejka"``: the Magic Formula of spec NN_ADAPTIVE_LEADER_FOLLOWER §11,
  ``D sin(C atan(B a - E (B a - atan(B a))))``, ``B = C_alpha/(C D)``, atan2 slip, the same delta
  coupling.

Steering actuator: with ``steer_lag > 0`` (s), ``delta' = (delta_cmd - delta)/steer_lag``.
With ``steer_lag == 0`` the tyres use ``delta_cmd`` directly, and the integrator copies it into the
state.

Decision (spec silent): the plant divides by ``max(u, u_eps)``, with ``u_eps = 0.5 m/s``, so it
never produces inf/NaN. The models are meant for forward driving at speed (the scenarios run at
25–35 m/s).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from formation_ctrl.tyres import pacejka_lateral_force

STATE_SIZE = 7
INPUT_SIZE = 4
TYRE_MODELS = ("linear", "tanh", "pacejka")
U_EPS = 0.5  # m/s, speed floor in the plant's slip-angle denominators


@dataclass(frozen=True)
class VehicleParams:
    """Car parameters (spec §3.4 defaults: mid-size understeering car)."""

    m: float = 1500.0          # kg
    iz: float = 2500.0         # kg m^2, yaw inertia
    lf: float = 1.2            # m, CG to front axle
    lr: float = 1.5            # m, CG to rear axle
    cf: float = 80_000.0       # N/rad, front axle cornering stiffness
    cr: float = 100_000.0      # N/rad, rear axle cornering stiffness
    ca: float = 0.40           # N s^2/m^2, aerodynamic drag 1/2 rho C_d A
    fr: float = 0.015          # rolling-resistance coefficient
    g: float = 9.81            # m/s^2
    mu: float = 1.0            # road friction (nonlinear tyres only)
    tyre: str = "linear"       # one of TYRE_MODELS
    steer_lag: float = 0.0     # s, first-order steering actuator time constant (0: none)
    pacejka_c: float = 1.3     # Magic Formula shape factor C
    pacejka_e: float = -0.5    # Magic Formula curvature factor E

    def __post_init__(self) -> None:
        if self.tyre not in TYRE_MODELS:
            raise ValueError(f"tyre model '{self.tyre}' is not one of {', '.join(TYRE_MODELS)}")
        for name in ("m", "iz", "lf", "lr", "cf", "cr", "g", "mu"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"vehicle parameter '{name}' must be > 0, got {getattr(self, name)}")
        if self.steer_lag < 0.0 or self.ca < 0.0 or self.fr < 0.0:
            raise ValueError("steer_lag, ca and fr must be >= 0")

    @property
    def wheelbase(self) -> float:
        """L = l_f + l_r (m)."""
        return self.lf + self.lr

    @property
    def understeer_gradient(self) -> float:
        """K = m (l_r C_r - l_f C_f) / (L C_f C_r) (s^2/m); > 0 understeer."""
        return self.m * (self.lr * self.cr - self.lf * self.cf) / (self.wheelbase * self.cf * self.cr)

    def with_(self, **changes) -> "VehicleParams":
        """Copy with fields replaced (e.g. ``p.with_(cf=0.8 * p.cf, tyre="tanh")``)."""
        return replace(self, **changes)


def resistance(u: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Driving resistance ``F_res = c_a u|u| + f_r m g`` (N) at surge u (m/s).

    Rolling resistance is smoothed as ``tanh(u / 0.5)`` so it vanishes at standstill (equal to the
    spec's constant for u > 3 m/s to 1e-5).
    """
    u = np.asarray(u, dtype=float)
    return p.ca * u * np.abs(u) + p.fr * p.m * p.g * np.tanh(u / 0.5)


def axle_loads(p: VehicleParams) -> tuple[float, float]:
    """Static vertical axle loads ``(F_zf, F_zr)`` (N)."""
    w = p.m * p.g / p.wheelbase
    return w * p.lr, w * p.lf


def tyre_forces(u: np.ndarray, v: np.ndarray, r: np.ndarray, delta: np.ndarray,
                p: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """Lateral axle forces ``(F_yf, F_yr)`` (N, in the wheel frames) of ``p.tyre``."""
    us = np.maximum(u, U_EPS)
    if p.tyre == "linear":
        return p.cf * (delta - (v + p.lf * r) / us), -p.cr * (v - p.lr * r) / us
    alpha_f = delta - np.arctan2(v + p.lf * r, us)
    alpha_r = -np.arctan2(v - p.lr * r, us)
    fzf, fzr = axle_loads(p)
    df, dr = p.mu * fzf, p.mu * fzr
    if p.tyre == "tanh":
        return df * np.tanh(p.cf * alpha_f / df), dr * np.tanh(p.cr * alpha_r / dr)
    return (pacejka_lateral_force(alpha_f, p.cf, df, p.pacejka_c, p.pacejka_e),
            pacejka_lateral_force(alpha_r, p.cr, dr, p.pacejka_c, p.pacejka_e))


def vehicle_dynamics(x: np.ndarray, w: np.ndarray, p: VehicleParams) -> np.ndarray:
    """State derivative ``dx`` ``(..., 7)`` of the planar car body.

    Args:
        x: ``(..., 7)`` state [X, Y, psi, u, v, r, delta] (m, m, rad, m/s, m/s, rad/s, rad).
        w: ``(..., 4)`` input [X_b, Y_b, N_b, delta_cmd] (N, N, N m, rad), body frame.
        p: vehicle parameters.
    """
    x = np.asarray(x, dtype=float)
    w = np.asarray(w, dtype=float)
    psi, u, v, r = x[..., 2], x[..., 3], x[..., 4], x[..., 5]
    delta = x[..., 6] if p.steer_lag > 0.0 else w[..., 3]
    fyf, fyr = tyre_forces(u, v, r, delta, p)
    if p.tyre == "linear":
        fxf, fyf_b = 0.0, fyf
    else:
        fxf, fyf_b = -fyf * np.sin(delta), fyf * np.cos(delta)
    c, s = np.cos(psi), np.sin(psi)
    ddelta = (w[..., 3] - x[..., 6]) / p.steer_lag if p.steer_lag > 0.0 else np.zeros_like(u)
    dx = np.stack([c * u - s * v, s * u + c * v, r,
                   (w[..., 0] + fxf - resistance(u, p)) / p.m + v * r,
                   (w[..., 1] + fyf_b + fyr) / p.m - u * r,
                   (w[..., 2] + p.lf * fyf_b - p.lr * fyr) / p.iz,
                   np.broadcast_to(ddelta, np.shape(u))], axis=-1)
    return dx


def car_input(force_x: np.ndarray, delta_cmd: np.ndarray) -> np.ndarray:
    """Input ``(..., 4)`` of the underactuated car from F_x (N) and delta_cmd (rad)."""
    force_x = np.asarray(force_x, float)
    delta_cmd = np.broadcast_to(np.asarray(delta_cmd, float), force_x.shape)
    zero = np.zeros_like(force_x)
    return np.stack([force_x, zero, zero, delta_cmd], axis=-1)


def body_force_input(tau: np.ndarray) -> np.ndarray:
    """Input ``(..., 4)`` of the fully actuated body from ``tau`` ``(..., 3)`` [X, Y, N]."""
    tau = np.asarray(tau, dtype=float)
    w = np.zeros(tau.shape[:-1] + (INPUT_SIZE,))
    w[..., 0:3] = tau
    return w


def initial_state(x: float, y: float, psi: float, u: float, v: float = 0.0, r: float = 0.0,
                  delta: float = 0.0) -> np.ndarray:
    """State ``(7,)`` from its components (m, m, rad, m/s, m/s, rad/s, rad)."""
    return np.array([x, y, psi, u, v, r, delta], dtype=float)


InputFn = Callable[[float, np.ndarray], np.ndarray]


def rk4_step(x: np.ndarray, t: float, h: float, input_fn: InputFn, p: VehicleParams,
             substeps: int = 1) -> np.ndarray:
    """Advance ``x`` ``(..., 7)`` from t to t + h (s) with ``substeps`` classical RK4 steps.

    ``input_fn(t, x) -> w`` ``(..., 4)`` is evaluated at every stage (a held command ignores its
    arguments; a prescribed programme, such as the leader's, uses them). Without steering lag,
    the commanded angle is copied into the delta state after each sub-step.
    """
    hs = h / substeps
    for k in range(substeps):
        tk = t + k * hs
        k1 = vehicle_dynamics(x, input_fn(tk, x), p)
        x2 = x + 0.5 * hs * k1
        k2 = vehicle_dynamics(x2, input_fn(tk + 0.5 * hs, x2), p)
        x3 = x + 0.5 * hs * k2
        k3 = vehicle_dynamics(x3, input_fn(tk + 0.5 * hs, x3), p)
        x4 = x + hs * k3
        k4 = vehicle_dynamics(x4, input_fn(tk + hs, x4), p)
        x = x + hs / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if p.steer_lag == 0.0:
            x[..., 6] = input_fn(tk + hs, x)[..., 3]
    return x


def held(w: np.ndarray) -> InputFn:
    """Zero-order-hold input function for :func:`rk4_step`."""
    return lambda t, x: w


# --------------------------------------------------------------------------- leader programme

@dataclass(frozen=True)
class LeaderProgramme:
    """The prescribed motion of the multibody scenario's leader (spec §7).

    Speed reference: ``u_L(t) = speed_mean - speed_amplitude cos(2 pi t / speed_period)`` (m/s),
    tracked exactly by F_x. Steering: ``delta_L(t) = sum_k a_k sin^2(pi (t - t0_k)/(t1_k - t0_k))``
    on each ``[t0_k, t1_k]`` (rad). The vehicle is the nominal (linear-tyre) single-track car.
    """

    speed_mean: float = 30.0
    speed_amplitude: float = 5.0
    speed_period: float = 20.0
    steer_t0: tuple[float, ...] = (2.0, 12.0)
    steer_t1: tuple[float, ...] = (12.0, 22.0)
    steer_amplitude: tuple[float, ...] = (-0.030, 0.020)

    def __post_init__(self) -> None:
        if not (len(self.steer_t0) == len(self.steer_t1) == len(self.steer_amplitude)):
            raise ValueError("leader steering pulses: t0, t1 and amplitude must have equal lengths")
        if any(t1 <= t0 for t0, t1 in zip(self.steer_t0, self.steer_t1)):
            raise ValueError("leader steering pulses need t1 > t0")
        if self.speed_period <= 0.0:
            raise ValueError("leader speed_period must be > 0")

    def speed(self, t: float) -> float:
        """u_L(t) (m/s)."""
        return self.speed_mean - self.speed_amplitude * np.cos(2.0 * np.pi * t / self.speed_period)

    def acceleration(self, t: float) -> float:
        """u_L'(t) (m/s^2)."""
        w = 2.0 * np.pi / self.speed_period
        return self.speed_amplitude * w * np.sin(w * t)

    def steering(self, t: float) -> float:
        """delta_L(t) (rad)."""
        out = 0.0
        for t0, t1, a in zip(self.steer_t0, self.steer_t1, self.steer_amplitude):
            if t0 <= t <= t1:
                out += a * np.sin(np.pi * (t - t0) / (t1 - t0)) ** 2
        return out

    def input_fn(self, p: VehicleParams) -> InputFn:
        """Input function for :func:`rk4_step`: ``F_x = m (u_L' - v r) + F_res(u)``, delta_L."""
        def fn(t: float, x: np.ndarray) -> np.ndarray:
            fx = p.m * (self.acceleration(t) - x[..., 4] * x[..., 5]) + resistance(x[..., 3], p)
            return car_input(fx, self.steering(t))
        return fn

    def position_straight(self, t: float) -> float:
        """Distance (m) driven from time 0 to t on straight road (valid while delta_L = 0)."""
        w = 2.0 * np.pi / self.speed_period
        return self.speed_mean * t - self.speed_amplitude / w * np.sin(w * t)


def leader_derivatives(x: np.ndarray, t: float, prog: LeaderProgramme, p: VehicleParams
                       ) -> tuple[np.ndarray, np.ndarray]:
    """True inertial velocity and acceleration ``(eta', eta'')``, each ``(3,)``, of the leader.

    ``eta' = R nu`` and ``eta'' = R (nu' + r S nu)``, with ``nu'`` from the model at state x ``(7,)``.
    """
    dx = vehicle_dynamics(x, prog.input_fn(p)(t, x), p)
    psi, u, v, r = x[2], x[3], x[4], x[5]
    du, dv, dr = dx[3], dx[4], dx[5]
    c, s = np.cos(psi), np.sin(psi)
    ax_b, ay_b = du - v * r, dv + u * r
    return (np.array([dx[0], dx[1], r]),
            np.array([c * ax_b - s * ay_b, s * ax_b + c * ay_b, dr]))

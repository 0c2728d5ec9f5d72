"""Leader reference of the NN leader–follower scenario (spec NN_ADAPTIVE_LEADER_FOLLOWER §11).

A nonlinear dynamic single-track (bicycle) model with Pacejka lateral tyres, surge speed and
road-wheel steering *rate* prescribed as sums of raised-cosine-edged pulses, integrated with
RK4 (h = 1 ms by default) and sampled every dt. States X, Y (m, inertial), psi (rad), body
velocities u, v (m/s), r (rad/s) and steering angle delta (rad)::

    alpha_f = delta - atan2(v + lf r, u),   alpha_r = -atan2(v - lr r, u)
    Fy = D sin(C atan(B a - E (B a - atan(B a)))),  D = mu Fz,  B = C_alpha / (C D)
    v_dot = (Fyf cos(delta) + Fyr)/m - u r,   r_dot = (lf Fyf cos(delta) - lr Fyr)/Iz
    u_dot = a(t),  delta_dot = omega(t),  X/Y/psi from the planar kinematics [5.1].

Why not ``commonroad-vehicle-models`` (``vehiclemodels.vehicle_dynamics_st``, v3.0.2, checked):
its single-track model has *linear* tyres (cornering coefficient from the Pacejka slope p_ky1
only, no saturation), states the speed along the velocity vector rather than the surge u, adds
load transfer through the CoG height, applies its own steering/acceleration constraints and
comes with parameter sets of real cars (m, Iz, lf, lr, C) different from the spec's table.
It cannot be configured to the spec's Pacejka tyres and vehicle. Driven with the spec's input
profile (its vehicle 2, RK4 1 ms) it gives over the first 10 s r −0.242…+0.122 rad/s,
|beta| ≤ 1.61° and y(10 s) = −102 m, against r −0.124…+0.070 rad/s, 1.18° and −72 m of the
spec's model, so it would not reproduce the reference motion the spec's prototype numbers were
made with (x 0…726 m, y −208.5…0 m, u 25…34.9 m/s, |v| ≤ 0.72 m/s, |beta| ≤ 1.18°,
r −0.124…+0.070 rad/s). The model here is the spec's and reproduces exactly these ranges.

One integrator (:func:`_integrate`) serves one trajectory, evaluated in scalar ``math`` (25 s at
h = 1 ms: ~0.2 s; cached per scenario in memory, :func:`leader_trajectory`), and a batch of
maneuver/tyre variants, evaluated with numpy across the variants (:func:`simulate_leader_batch`,
for Monte-Carlo). The tyres are :func:`formation_ctrl.tyres.pacejka_lateral_force`.

Maneuver and vehicle data come from the scenario file (section ``leader``), see
:func:`leader_config`.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Callable, Mapping

import numpy as np

from formation_ctrl.tyres import pacejka_lateral_force
from sim_world.scenario_fields import field_error, finite_number, mapping

DEFAULT_VEHICLE = {
    "mass": 1500.0,                     # kg
    "yaw_inertia": 2500.0,              # kg m^2
    "lf": 1.2,                          # m, CoG to front axle
    "lr": 1.4,                          # m, CoG to rear axle
    "mu": 1.0,                          # road friction coefficient
    "cornering_stiffness_front": 1.0e5,  # N/rad (axle)
    "cornering_stiffness_rear": 1.2e5,   # N/rad (axle)
    "pacejka_C": 1.3,
    "pacejka_E": -0.5,
    "gravity": 9.81,                    # m/s^2
}


@dataclass(frozen=True)
class Pulse:
    """Rectangular pulse of ``value`` on [start, end] (s) with raised-cosine edges of width
    ``edge`` (s) *inside* the interval (area = value * (end - start - edge))."""

    start: float
    end: float
    value: float
    edge: float

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.edge <= 0.0:
            return np.where((t >= self.start) & (t <= self.end), self.value, 0.0)
        rise = np.clip((t - self.start) / self.edge, 0.0, 1.0)
        fall = np.clip((self.end - t) / self.edge, 0.0, 1.0)
        return self.value * (0.5 - 0.5 * np.cos(np.pi * rise)) * (0.5 - 0.5 * np.cos(np.pi * fall))


@dataclass(frozen=True)
class LeaderTrajectory:
    """Leader samples at ``t = 0, dt, ..., t_end``.

    Attributes:
        t: ``(K,)`` sample times (s).
        state: ``(K, 3)`` [X, Y, psi] (m, m, rad), inertial; psi not wrapped.
        nu: ``(K, 3)`` body velocity [u, v, r] (m/s, m/s, rad/s).
        delta: ``(K,)`` road-wheel steering angle (rad).
        lateral_acc: ``(K,)`` lateral acceleration a_y = v_dot + u r (m/s^2), body.
        dt: sample period (s).
        initial_speed: u(0) (m/s), used for the straight pre-run at t < 0.
    """

    t: np.ndarray
    state: np.ndarray
    nu: np.ndarray
    delta: np.ndarray
    lateral_acc: np.ndarray
    dt: float
    initial_speed: float

    def index(self, t: float) -> int:
        """Sample index of time t (s, t >= 0), rounded to the nearest sample."""
        return int(round(t / self.dt))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Planar state ``(3,)`` and body velocity ``(3,)`` at scenario time t (s).

        For t < 0 (pre-initialisation, spec §9) the leader drives straight at u(0) with
        v = r = 0 and reaches its t = 0 pose at t = 0. Beyond the last sample the last sample
        is held (the scenario never asks for it).
        """
        return sample_trajectories(self.state, self.nu, self.initial_speed, self.dt, t)


def sample_trajectories(state: np.ndarray, nu: np.ndarray, initial_speed: float, dt: float,
                        t: float) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`LeaderTrajectory.sample` of one or a batch of trajectories.

    Args:
        state, nu: ``(..., S, 3)`` samples at t = 0, dt, ... (as in :class:`LeaderTrajectory`);
        initial_speed: u(0) (m/s), the same for the batch; t: scenario time (s).

    Returns:
        planar state ``(..., 3)`` and body velocity ``(..., 3)`` at t (copies).
    """
    if t < 0.0:
        x0, y0, p0 = state[..., 0, 0], state[..., 0, 1], state[..., 0, 2]
        pl = np.stack([x0 + initial_speed * t * np.cos(p0),
                       y0 + initial_speed * t * np.sin(p0), p0], axis=-1)
        return pl, np.broadcast_to(np.array([initial_speed, 0.0, 0.0]), pl.shape).copy()
    k = min(int(round(t / dt)), state.shape[-2] - 1)
    return state[..., k, :].copy(), nu[..., k, :].copy()


def _pulses(items: Any, what: str) -> list[Pulse]:
    if items is None:
        return []
    if not isinstance(items, list):
        raise field_error(f"leader.{what}", "expected a list of pulses")
    out = []
    for j, p in enumerate(items):
        field = f"leader.{what}.{j}"
        p = mapping(p, field)
        pulse = Pulse(*(finite_number(p.get(k), f"{field}.{k}") for k in ("start", "end", "value")),
                      finite_number(p.get("edge", 0.0), f"{field}.edge"))
        if pulse.end < pulse.start or pulse.edge < 0 or 2 * pulse.edge > pulse.end - pulse.start:
            raise field_error(field, "need start <= end, 0 <= edge <= (end-start)/2")
        out.append(pulse)
    return out


def leader_config(section: Mapping[str, Any]) -> dict[str, Any]:
    """Validated leader configuration from a scenario's ``leader`` mapping.

    Keys: ``initial`` {x, y, psi, u} (m, m, rad, m/s), ``vehicle`` (overrides of
    :data:`DEFAULT_VEHICLE`), ``integration_step`` (s, default 0.001), ``surge_acceleration`` and
    ``steering_rate``: lists of pulses {start, end, value, edge} (s, s, m/s^2 or rad/s, s).

    Raises:
        ScenarioError: naming the offending field (``leader.initial.u``, ...).
    """
    section = mapping(section, "leader")
    init = mapping(section.get("initial"), "leader.initial", {})
    unknown = set(init) - {"x", "y", "psi", "u"}
    if unknown:
        raise field_error("leader.initial", f"unknown keys {sorted(unknown)}")
    initial = {k: finite_number(init.get(k, d), f"leader.initial.{k}")
               for k, d in (("x", 0.0), ("y", 0.0), ("psi", 0.0), ("u", 25.0))}
    vehicle = dict(DEFAULT_VEHICLE)
    for k, v in mapping(section.get("vehicle"), "leader.vehicle", {}).items():
        if k not in DEFAULT_VEHICLE:
            raise field_error(f"leader.vehicle.{k}", "unknown vehicle parameter; known: "
                              f"{', '.join(DEFAULT_VEHICLE)}")
        v = finite_number(v, f"leader.vehicle.{k}")
        if not v > 0 and k != "pacejka_E":
            raise field_error(f"leader.vehicle.{k}", f"expected a positive number, got {v!r}")
        vehicle[k] = v
    h = finite_number(section.get("integration_step", 0.001), "leader.integration_step")
    if not h > 0:
        raise field_error("leader.integration_step", "must be > 0")
    if initial["u"] <= 0:
        raise field_error("leader.initial.u", "must be > 0 (the tyre model divides by u)")
    return {"initial": initial, "vehicle": vehicle, "integration_step": h,
            "surge_acceleration": _pulses(section.get("surge_acceleration"), "surge_acceleration"),
            "steering_rate": _pulses(section.get("steering_rate"), "steering_rate")}


def _profile(pulses: list[Pulse], t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(t)
    for p in pulses:
        out += p(t)
    return out


def peak_lateral_forces(veh: Mapping[str, Any]) -> tuple[float, float]:
    """Pacejka peak factors D = mu F_z of the front and rear axle (N), static axle loads."""
    m, lf, lr = veh["mass"], veh["lf"], veh["lr"]
    ll = lf + lr
    return (veh["mu"] * m * veh["gravity"] * lr / ll, veh["mu"] * m * veh["gravity"] * lf / ll)


def simulate_leader(config: Mapping[str, Any], dt: float, t_end: float) -> LeaderTrajectory:
    """Integrate the single-track leader with RK4 from t = 0 to t_end, sampled every dt (s).

    The RK4 step is ``dt / round(dt / h)`` so samples fall on step boundaries. Scalar
    (:mod:`math`) evaluation of :func:`_integrate`.
    """
    out = _integrate(config, dt, t_end, 1.0, 1.0, 1.0, math)
    # lateral acceleration at the samples, from the tyre forces
    rates = _rates(config, 1.0, math)
    ay = np.empty(len(out))
    for k, (_, _, psi, u, v, r, dl) in enumerate(out.tolist()):
        ay[k] = rates(psi, u, v, r, dl)[3] + u * r
    return LeaderTrajectory(t=np.arange(len(out)) * dt, state=out[:, 0:3].copy(),
                            nu=out[:, 3:6].copy(), delta=out[:, 6].copy(), lateral_acc=ay,
                            dt=float(dt), initial_speed=float(config["initial"]["u"]))


def simulate_leader_batch(config: Mapping[str, Any], dt: float, t_end: float,
                          acc_scale: np.ndarray, steer_scale: np.ndarray,
                          stiffness_scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`simulate_leader` for M variants at once (the same RK4, numpy across variants).

    The surge-acceleration / steering-rate profiles are the configured ones times
    ``acc_scale`` / ``steer_scale`` ``(M,)``; both axle cornering stiffnesses are times
    ``stiffness_scale`` ``(M,)``.

    Returns:
        ``(state (M, S, 3) [X, Y, psi], nu (M, S, 3) [u, v, r])`` at t = 0, dt, ..., t_end.
    """
    scales = [np.asarray(s, float).reshape(-1) for s in (acc_scale, steer_scale,
                                                          stiffness_scale)]
    out = _integrate(config, dt, t_end, *scales, np).transpose(2, 0, 1)
    return out[..., 0:3].copy(), out[..., 3:6].copy()


def _rates(config: Mapping[str, Any], stiffness_scale: Any, xp: ModuleType) -> Callable:
    """``(psi, u, v, r, delta) -> (X', Y', psi', v', r')`` of the single-track model (module
    docstring), evaluated with ``xp`` (:mod:`math` on floats or :mod:`numpy` on arrays)."""
    veh = config["vehicle"]
    m, iz, lf, lr = veh["mass"], veh["yaw_inertia"], veh["lf"], veh["lr"]
    cc, ee = veh["pacejka_C"], veh["pacejka_E"]
    df, dr = peak_lateral_forces(veh)
    cf = veh["cornering_stiffness_front"] * stiffness_scale
    cr = veh["cornering_stiffness_rear"] * stiffness_scale
    atan2, sin, cos = xp.atan2, xp.sin, xp.cos

    def rates(psi: Any, u: Any, v: Any, r: Any, dl: Any) -> tuple[Any, ...]:
        fyf = pacejka_lateral_force(dl - atan2(v + lf * r, u), cf, df, cc, ee, xp)
        fyr = pacejka_lateral_force(-atan2(v - lr * r, u), cr, dr, cc, ee, xp)
        cd = cos(dl)
        c, s = cos(psi), sin(psi)
        return (u * c - v * s, u * s + v * c, r,
                (fyf * cd + fyr) / m - u * r, (lf * fyf * cd - lr * fyr) / iz)
    return rates


def _integrate(config: Mapping[str, Any], dt: float, t_end: float, acc_scale: Any,
               steer_scale: Any, stiffness_scale: Any, xp: ModuleType) -> np.ndarray:
    """RK4 of the single-track leader; the scales are floats (``xp`` = :mod:`math`) or
    arrays ``(M,)`` (``xp`` = :mod:`numpy`).

    Returns:
        ``(S, 7)`` or ``(S, 7, M)`` samples [X, Y, psi, u, v, r, delta] at t = 0, dt, ...
    """
    rates = _rates(config, stiffness_scale, xp)
    sa, sw = acc_scale, steer_scale
    sub = max(1, int(round(dt / config["integration_step"])))
    h = dt / sub
    n_samples = int(round(t_end / dt)) + 1
    n_steps = (n_samples - 1) * sub
    t_half = np.arange(2 * n_steps + 1) * (0.5 * h)
    acc = _profile(config["surge_acceleration"], t_half)
    omg = _profile(config["steering_rate"], t_half)
    hh, h6 = 0.5 * h, h / 6.0
    # per-step increments of the (scale-linear) surge and steering integrals: stages 2, 3, 4, sum
    a0, a1, a2 = acc[0:-1:2], acc[1::2], acc[2::2]
    w0, w1, w2 = omg[0:-1:2], omg[1::2], omg[2::2]
    du = np.stack([hh * a0, hh * a1, h * a1, h6 * (a0 + 4 * a1 + a2)], 1).tolist()
    dd = np.stack([hh * w0, hh * w1, h * w1, h6 * (w0 + 4 * w1 + w2)], 1).tolist()
    ini = config["initial"]
    zero = sa * 0.0
    x, y, psi, u = (float(ini[k]) + zero for k in ("x", "y", "psi", "u"))
    v, r, dl = zero, zero, zero
    out = np.empty((n_samples, 7) + np.shape(zero))
    out[0] = (x, y, psi, u, v, r, dl)
    for n in range(n_steps):
        (ua, ub, uc, ud), (da, db, dc, dd_) = du[n], dd[n]
        k1 = rates(psi, u, v, r, dl)
        k2 = rates(psi + hh * k1[2], u + sa * ua, v + hh * k1[3], r + hh * k1[4], dl + sw * da)
        k3 = rates(psi + hh * k2[2], u + sa * ub, v + hh * k2[3], r + hh * k2[4], dl + sw * db)
        k4 = rates(psi + h * k3[2], u + sa * uc, v + h * k3[3], r + h * k3[4], dl + sw * dc)
        x = x + h6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y = y + h6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        psi = psi + h6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        v = v + h6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
        r = r + h6 * (k1[4] + 2 * k2[4] + 2 * k3[4] + k4[4])
        u = u + sa * ud
        dl = dl + sw * dd_
        if (n + 1) % sub == 0:
            out[(n + 1) // sub] = (x, y, psi, u, v, r, dl)
    return out


def scaled_leader_section(section: Mapping[str, Any], acc_scale: float, steer_scale: float,
                          stiffness_scale: float) -> dict[str, Any]:
    """A scenario ``leader`` section with the pulse values and cornering stiffnesses scaled
    (the variant :func:`simulate_leader_batch` integrates, as a section)."""
    sec = copy.deepcopy(dict(section))
    acc_scale, steer_scale = float(acc_scale), float(steer_scale)
    stiffness_scale = float(stiffness_scale)
    for key, s in (("surge_acceleration", acc_scale), ("steering_rate", steer_scale)):
        if sec.get(key):
            sec[key] = [{**p, "value": float(p["value"]) * s} for p in sec[key]]
    if stiffness_scale != 1.0:
        veh = leader_config({k: v for k, v in sec.items() if k != "name"})["vehicle"]
        sec["vehicle"] = {**dict(sec.get("vehicle", {})),
                          "cornering_stiffness_front":
                              veh["cornering_stiffness_front"] * stiffness_scale,
                          "cornering_stiffness_rear":
                              veh["cornering_stiffness_rear"] * stiffness_scale}
    return sec


_CACHE: dict[str, LeaderTrajectory] = {}


def leader_trajectory(section: Mapping[str, Any], dt: float, t_end: float) -> LeaderTrajectory:
    """Cached :func:`simulate_leader` for a scenario ``leader`` section (in-memory, per process)."""
    key = json.dumps([section, dt, t_end], sort_keys=True, default=str)
    traj = _CACHE.get(key)
    if traj is None:
        traj = simulate_leader(leader_config(section), dt, t_end)
        _CACHE[key] = traj
    return traj

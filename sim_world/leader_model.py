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
r −0.124…+0.070 rad/s). The model here is the spec's and reproduces exactly these ranges; it is
written in scalar ``math`` (25 s at h = 1 ms: ~0.1 s) and cached per scenario in memory.

Maneuver and vehicle data come from the scenario file (section ``leader``), see
:func:`leader_config`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from sim_world.scenario import field_error, finite_number, mapping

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
        if t < 0.0:
            x0, y0, p0 = self.state[0]
            u0 = self.initial_speed
            return (np.array([x0 + u0 * t * math.cos(p0), y0 + u0 * t * math.sin(p0), p0]),
                    np.array([u0, 0.0, 0.0]))
        k = min(self.index(t), len(self.t) - 1)
        return self.state[k].copy(), self.nu[k].copy()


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

    The RK4 step is ``dt / round(dt / h)`` so samples fall on step boundaries.
    """
    veh = config["vehicle"]
    m, iz, lf, lr = veh["mass"], veh["yaw_inertia"], veh["lf"], veh["lr"]
    cc, ee = veh["pacejka_C"], veh["pacejka_E"]
    df, dr = peak_lateral_forces(veh)
    bf = veh["cornering_stiffness_front"] / (cc * df)
    br = veh["cornering_stiffness_rear"] / (cc * dr)
    sub = max(1, int(round(dt / config["integration_step"])))
    h = dt / sub
    n_samples = int(round(t_end / dt)) + 1
    n_steps = (n_samples - 1) * sub
    t_half = np.arange(2 * n_steps + 1) * (0.5 * h)
    acc = _profile(config["surge_acceleration"], t_half).tolist()
    omg = _profile(config["steering_rate"], t_half).tolist()
    atan, atan2, sin, cos = math.atan, math.atan2, math.sin, math.cos

    def deriv(psi: float, u: float, v: float, r: float, dl: float) -> tuple[float, ...]:
        a = bf * (dl - atan2(v + lf * r, u))
        fyf = df * sin(cc * atan(a - ee * (a - atan(a))))
        a = br * (-atan2(v - lr * r, u))
        fyr = dr * sin(cc * atan(a - ee * (a - atan(a))))
        cd = cos(dl)
        c, s = cos(psi), sin(psi)
        return (u * c - v * s, u * s + v * c, r,
                (fyf * cd + fyr) / m - u * r, (lf * fyf * cd - lr * fyr) / iz)

    ini = config["initial"]
    x, y, psi, u, v, r, dl = ini["x"], ini["y"], ini["psi"], ini["u"], 0.0, 0.0, 0.0
    out = np.empty((n_samples, 7))
    out[0] = (x, y, psi, u, v, r, dl)
    hh = 0.5 * h
    for n in range(n_steps):
        a0, a1, a2 = acc[2 * n], acc[2 * n + 1], acc[2 * n + 2]
        w0, w1, w2 = omg[2 * n], omg[2 * n + 1], omg[2 * n + 2]
        k1 = deriv(psi, u, v, r, dl)
        u1, d1 = u + hh * a0, dl + hh * w0
        k2 = deriv(psi + hh * k1[2], u1, v + hh * k1[3], r + hh * k1[4], d1)
        u2, d2 = u + hh * a1, dl + hh * w1
        k3 = deriv(psi + hh * k2[2], u2, v + hh * k2[3], r + hh * k2[4], d2)
        u3, d3 = u + h * a1, dl + h * w1
        k4 = deriv(psi + h * k3[2], u3, v + h * k3[3], r + h * k3[4], d3)
        h6 = h / 6.0
        x += h6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y += h6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        psi += h6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        v += h6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
        r += h6 * (k1[4] + 2 * k2[4] + 2 * k3[4] + k4[4])
        u += h6 * (a0 + 4 * a1 + a2)
        dl += h6 * (w0 + 4 * w1 + w2)
        if (n + 1) % sub == 0:
            out[(n + 1) // sub] = (x, y, psi, u, v, r, dl)
    # lateral acceleration at the samples, from the tyre forces
    ay = np.empty(n_samples)
    for k in range(n_samples):
        d = deriv(out[k, 2], out[k, 3], out[k, 4], out[k, 5], out[k, 6])
        ay[k] = d[3] + out[k, 3] * out[k, 5]
    return LeaderTrajectory(t=np.arange(n_samples) * dt, state=out[:, 0:3].copy(),
                            nu=out[:, 3:6].copy(), delta=out[:, 6].copy(), lateral_acc=ay,
                            dt=float(dt), initial_speed=float(ini["u"]))


_CACHE: dict[str, LeaderTrajectory] = {}


def leader_trajectory(section: Mapping[str, Any], dt: float, t_end: float) -> LeaderTrajectory:
    """Cached :func:`simulate_leader` for a scenario ``leader`` section (in-memory, per process)."""
    key = json.dumps([section, dt, t_end], sort_keys=True, default=str)
    traj = _CACHE.get(key)
    if traj is None:
        traj = simulate_leader(leader_config(section), dt, t_end)
        _CACHE[key] = traj
    return traj

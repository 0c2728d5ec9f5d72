"""Scheme ``multibody``: constraint-force leader–follower formation of dynamic cars (seed 000 §5.3).

Spec: MULTIBODY_CONSTRAINT_FORMATION.md (§7 scenario). The world vehicles are
``["leader", f1, ..., fn]``, and each one is a dynamic planar car (:mod:`formation_ctrl.vehicle_models`),
integrated with fixed-step RK4 (``world.substeps`` per dt, vectorized over the followers). The
leader is the nominal linear-tyre single-track car driven by its programme (§7). It tracks the
speed reference exactly through F_x, ignores commands, and its pose is the only reference
(``reference_names = ["leader"]``). Each follower runs
:class:`formation_ctrl.schemes.multibody.controller.MultibodyController` and is either an underactuated car
(command ``[a_x, delta, 0, 0, 0, 0]``) or a fully actuated body (``[X, Y, 0, 0, 0, N]``).

Scenario sections (see ``scenarios/v_shape_multibody.yaml``):

* ``vehicle``: design/nominal parameters (m, iz, lf, lr, cf, cr, ca, fr). They are used by the
  leader, by the controllers, and by the follower plants before the ``plant`` changes.
* ``plant``: the follower plants. ``tyre`` is linear | tanh | pacejka, ``mu``, ``cf_scale``,
  ``cr_scale`` and ``steer_lag`` (s). These are robustness perturbations the controller does
  not know.
* ``world``: ``substeps`` (RK4 sub-steps per dt; dt/substeps <= 0.01 s, i.e. >= 100 Hz).
* ``leader``: ``speed: {mean, amplitude, period}`` and ``steering: [{t0, t1, amplitude}]`` (the
  data of :class:`formation_ctrl.vehicle_models.LeaderProgramme`). At t = 0 the leader is at (0, 0) with
  heading 0, and it drives straight before its first steering pulse. For ``t_start < 0``
  (pre-init) it starts where its programme puts it at t_start.
* ``followers``: a list of ``{name, offset: [x, y], initial_error: [x, y], initial_speed}``. The
  offset is the commanded slot in the leader frame (m). ``initial_error`` is the position error
  of P from its slot at t = 0 in the leader frame (m), and ``initial_speed`` is u at t = 0 (m/s).
  At t = 0 the heading is 0 and v = r = 0. For t_start < 0 the followers drive straight at
  constant speed ("hold") and reach these states at t = 0.
* ``controller``: parameters of :data:`formation_ctrl.schemes.multibody.controller.PARAMETERS` for
every follower
  (nested mappings are flattened with dots, e.g. ``gains: {kp: 1}``).
* ``presets``: ``{name: {controller overrides}}``, and ``default_preset``.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.evaluation.metrics import settle_time_below
from formation_ctrl.geometry import wrap
from formation_ctrl.schemes.multibody.controller import PARAMETERS, controller_from_params
from formation_ctrl.params import ParameterError, validate_params
from formation_ctrl.pose import from_planar, planar_twist
from formation_ctrl import vehicle_models as dyn
from sim_world.scheme import Setup

from sim_world.scenario import field_error as _err
from sim_world.scenario import finite_number as _num
from sim_world.scenario import mapping

_PARAM_NAMES = {s.name for s in PARAMETERS}
_VEHICLE_KEYS = ("m", "iz", "lf", "lr", "cf", "cr", "ca", "fr", "g")
_DERIVED = {"dt", "control_start", "initial_speed", "spec.offset", "spec.reference"}




def _vec(value: Any, n: int, field: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise _err(field, f"expected a list of {n} numbers, got {value!r}")
    return np.array([_num(v, f"{field}.{i}") for i, v in enumerate(value)])


def _mapping(scenario: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    return mapping(scenario.get(key), key, {})


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out[prefix] = value


class MultibodyWorld:
    """Leader plus n follower cars, RK4-integrated (see module docstring)."""

    def __init__(self, t0: float, dt: float, substeps: int, leader_params: dyn.VehicleParams,
                 programme: dyn.LeaderProgramme, leader_x0: np.ndarray,
                 plant: dyn.VehicleParams, followers_x0: np.ndarray, fully_actuated: list[bool]
                 ) -> None:
        self.t = t0
        self.dt, self.substeps = dt, substeps
        self._lp, self._plant = leader_params, plant
        self._leader_fn = programme.input_fn(leader_params)
        self.leader = np.array(leader_x0, float)
        self.followers = np.array(followers_x0, float).reshape(-1, dyn.STATE_SIZE)
        self._fully = np.array(fully_actuated, bool)

    def states(self) -> np.ndarray:
        """``(n_vehicles, 7)`` full states [X, Y, psi, u, v, r, delta] (ground truth)."""
        return np.vstack([self.leader[None], self.followers])

    def poses(self) -> np.ndarray:
        """``(n_vehicles, 7)`` poses, map frame."""
        return from_planar(self.states()[:, 0:3])

    def twists(self) -> np.ndarray:
        """``(n_vehicles, 6)`` true body twists."""
        s = self.states()
        return planar_twist(s[:, 3], s[:, 4], s[:, 5])

    def inputs(self, commands: np.ndarray) -> np.ndarray:
        """Plant inputs ``(n_followers, 4)`` from the commands ``(n_followers, 6)``."""
        c = np.asarray(commands, float).reshape(-1, 6)
        car = dyn.car_input(self._plant.m * c[:, 0], c[:, 1])
        body = dyn.body_force_input(c[:, [0, 1, 5]])
        return np.where(self._fully[:, None], body, car)

    def step(self, commands: np.ndarray) -> None:
        """Advance by dt, followers holding ``commands`` ``(n_followers, 6)``."""
        w = self.inputs(commands)
        if self._plant == self._lp:  # one vectorized integration of all vehicles
            lead_fn = self._leader_fn

            def fn(t: float, x: np.ndarray) -> np.ndarray:
                return np.vstack([lead_fn(t, x[0])[None], w])

            x = dyn.rk4_step(self.states(), self.t, self.dt, fn, self._lp, self.substeps)
            self.leader, self.followers = x[0], x[1:]
        else:
            self.leader = dyn.rk4_step(self.leader, self.t, self.dt, self._leader_fn, self._lp,
                                       self.substeps)
            self.followers = dyn.rk4_step(self.followers, self.t, self.dt, dyn.held(w),
                                          self._plant, self.substeps)
        self.t += self.dt


def _programme(sec: Mapping[str, Any]) -> dyn.LeaderProgramme:
    speed = sec.get("speed", {})
    if not isinstance(speed, Mapping):
        raise _err("leader.speed", "expected a mapping {mean, amplitude, period}")
    pulses = sec.get("steering", [])
    if not isinstance(pulses, list):
        raise _err("leader.steering", "expected a list of {t0, t1, amplitude}")
    t0, t1, amp = [], [], []
    for i, pulse in enumerate(pulses):
        if not isinstance(pulse, Mapping):
            raise _err(f"leader.steering.{i}", "expected a mapping {t0, t1, amplitude}")
        t0.append(_num(pulse.get("t0"), f"leader.steering.{i}.t0"))
        t1.append(_num(pulse.get("t1"), f"leader.steering.{i}.t1"))
        amp.append(_num(pulse.get("amplitude"), f"leader.steering.{i}.amplitude"))
        if t1[-1] <= t0[-1]:
            raise _err(f"leader.steering.{i}.t1", "must be greater than t0")
    period = _num(speed.get("period", 20.0), "leader.speed.period")
    if period <= 0.0:
        raise _err("leader.speed.period", "must be > 0")
    return dyn.LeaderProgramme(_num(speed.get("mean", 30.0), "leader.speed.mean"),
                               _num(speed.get("amplitude", 5.0), "leader.speed.amplitude"),
                               period, tuple(t0), tuple(t1), tuple(amp))


def _vehicle(scenario: Mapping[str, Any]) -> dyn.VehicleParams:
    sec = _mapping(scenario, "vehicle")
    unknown = sorted(set(sec) - set(_VEHICLE_KEYS))
    if unknown:
        raise _err(f"vehicle.{unknown[0]}", f"unknown; known: {', '.join(_VEHICLE_KEYS)}")
    try:
        return dyn.VehicleParams(**{k: _num(v, f"vehicle.{k}") for k, v in sec.items()})
    except ValueError as err:
        raise _err("vehicle", str(err)) from None


def _plant(scenario: Mapping[str, Any], nominal: dyn.VehicleParams) -> dyn.VehicleParams:
    sec = _mapping(scenario, "plant")
    known = ("tyre", "mu", "cf_scale", "cr_scale", "steer_lag")
    unknown = sorted(set(sec) - set(known))
    if unknown:
        raise _err(f"plant.{unknown[0]}", f"unknown; known: {', '.join(known)}")
    tyre = sec.get("tyre", "linear")
    if tyre not in dyn.TYRE_MODELS:
        raise _err("plant.tyre", f"{tyre!r} is not one of {', '.join(dyn.TYRE_MODELS)}")
    cfs = _num(sec.get("cf_scale", 1.0), "plant.cf_scale")
    crs = _num(sec.get("cr_scale", 1.0), "plant.cr_scale")
    lag = _num(sec.get("steer_lag", 0.0), "plant.steer_lag")
    mu = _num(sec.get("mu", nominal.mu), "plant.mu")
    if cfs <= 0 or crs <= 0 or lag < 0 or mu <= 0:
        raise _err("plant", "cf_scale, cr_scale and mu must be > 0, steer_lag >= 0")
    return nominal.with_(tyre=tyre, cf=nominal.cf * cfs, cr=nominal.cr * crs, steer_lag=lag, mu=mu)


def _controller_overrides(scenario: Mapping[str, Any], preset: str | None) -> tuple[str, dict]:
    flat: dict[str, Any] = {}
    _flatten("", dict(_mapping(scenario, "controller")), flat)
    presets = _mapping(scenario, "presets")
    name = preset if preset is not None else scenario.get("default_preset")
    if name is not None:
        if not isinstance(name, str) or name not in presets:
            raise _err("presets", f"unknown preset {name!r}; known: {', '.join(presets)}")
        extra: dict[str, Any] = {}
        _flatten("", dict(mapping(presets[name], f"presets.{name}", {})), extra)
        flat.update(extra)
    for key in flat:
        if key not in _PARAM_NAMES:
            raise _err(f"controller.{key}", "not a parameter of formation_ctrl.schemes.multibody.controller")
        if key in _DERIVED or key.split(".")[0] in ("leader", "vehicle"):
            raise _err(f"controller.{key}", "set by the scenario (dt, followers, leader, vehicle "
                                            "sections), not by the controller section")
    return (name or "default"), flat


def build_setup(scenario: dict[str, Any], preset: str | None = None) -> Setup:
    """The :class:`Setup` of a multibody scenario (see module docstring).

    Raises:
        ScenarioError: invalid content, naming the field.
    """
    dt = _num(scenario["dt"], "dt")
    t_start, t_end = _num(scenario["t_start"], "t_start"), _num(scenario["t_end"], "t_end")
    n_steps = int(round((t_end - t_start) / dt))
    substeps = _mapping(scenario, "world").get("substeps", 2)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise _err("world.substeps", f"expected a positive integer, got {substeps!r}")
    if dt / substeps > 0.01 + 1e-12:
        raise _err("world.substeps", f"dt/substeps = {dt / substeps} s: need >= 100 Hz integration")
    nominal = _vehicle(scenario)
    plant = _plant(scenario, nominal)
    leader_sec = _mapping(scenario, "leader")
    prog = _programme(leader_sec)
    leader_name = str(leader_sec.get("name", "leader"))
    if t_start < 0.0 and any(t0 < 0.0 for t0 in prog.steer_t0):
        raise _err("leader.steering", "pulses must start at t >= 0 when t_start < 0")
    followers = scenario.get("followers")
    if not isinstance(followers, list) or not followers:
        raise _err("followers", "expected a non-empty list")
    preset_name, overrides = _controller_overrides(scenario, preset)
    t_pre = min(t_start, 0.0)
    leader_x0 = dyn.initial_state(prog.position_straight(t_pre), 0.0, 0.0, prog.speed(t_pre))
    names, offsets, x0s = [], [], []
    for i, f in enumerate(followers):
        if not isinstance(f, Mapping) or "name" not in f:
            raise _err(f"followers.{i}", "expected a mapping with name, offset, initial_error, "
                                         "initial_speed")
        names.append(str(f["name"]))
        off = _vec(f.get("offset"), 2, f"followers.{i}.offset")
        e0 = _vec(f.get("initial_error", [0.0, 0.0]), 2, f"followers.{i}.initial_error")
        u0 = _num(f.get("initial_speed", prog.speed(0.0)), f"followers.{i}.initial_speed")
        if u0 <= 0.0:
            raise _err(f"followers.{i}.initial_speed", "must be > 0 (forward driving)")
        offsets.append(off)
        ell = _num(overrides.get("lookahead", 0.0), "controller.lookahead")
        pos0 = off + e0 - np.array([ell, 0.0])  # CG such that P = CG + ell e1 has the error e0
        x0s.append(dyn.initial_state(pos0[0] + u0 * t_pre, pos0[1], 0.0, u0))
    if len(set(names + [leader_name])) != len(names) + 1:
        raise _err("followers", "vehicle names must be unique")

    def controller_params(name: str) -> dict[str, Any]:
        i = names.index(name)
        p = {"dt": dt, "control_start": 0.0, "initial_speed": float(x0s[i][3]),
             "spec.reference": leader_name, "spec.offset": [float(offsets[i][0]), float(offsets[i][1]), 0.0],
             "leader.speed_mean": prog.speed_mean, "leader.speed_amplitude": prog.speed_amplitude,
             "leader.speed_period": prog.speed_period, "leader.steer_t0": list(prog.steer_t0),
             "leader.steer_t1": list(prog.steer_t1), "leader.steer_amplitude": list(prog.steer_amplitude),
             "leader.substeps": substeps}
        p.update({f"vehicle.{k}": float(getattr(nominal, k)) for k in _VEHICLE_KEYS})
        p.update(overrides)
        return p

    try:
        checked = validate_params(PARAMETERS, controller_params(names[0]))
    except ParameterError as err:
        raise _err("controller", str(err)) from None
    fully = checked["variant"] == "fully_actuated"

    def make_world() -> MultibodyWorld:
        return MultibodyWorld(t_start, dt, substeps, nominal, prog, leader_x0, plant,
                              np.array(x0s), [fully] * len(names))

    return Setup(scenario=dict(scenario), dt=dt, t_start=t_start, n_steps=n_steps,
                 world_vehicles=[leader_name] + names, follower_names=names,
                 reference_names=[leader_name], make_world=make_world,
                 make_controller=lambda n: controller_from_params(controller_params(n)),
                 controller_params=controller_params,
                 command_kind="wrench" if fully else "drive",
                 extra={"preset": preset_name, "programme": prog, "nominal": nominal,
                        "plant": plant, "offsets": {n: o for n, o in zip(names, offsets)},
                        "lookahead": float(checked["lookahead"]), "fully_actuated": fully})


# --------------------------------------------------------------------------- evaluation

def formation_errors(setup: Setup, planar_poses: np.ndarray) -> np.ndarray:
    """Distance (m) ``(K, n_followers)`` of each P_i from its commanded slot (spec §9 metric).

    Args:
        planar_poses: ``(K, n_vehicles, 3)`` [x, y, psi] in the order of ``setup.world_vehicles``.
    """
    ell = setup.extra["lookahead"]
    lead = planar_poses[:, 0]
    c, s = np.cos(lead[:, 2]), np.sin(lead[:, 2])
    out = []
    for j, name in enumerate(setup.follower_names):
        lx, ly = setup.extra["offsets"][name]
        slot = lead[:, :2] + np.stack([c * lx - s * ly, s * lx + c * ly], axis=-1)
        f = planar_poses[:, j + 1]
        pt = f[:, :2] + ell * np.stack([np.cos(f[:, 2]), np.sin(f[:, 2])], axis=-1)
        out.append(np.linalg.norm(pt - slot, axis=-1))
    return np.stack(out, axis=-1)


def summarize(setup: Setup, run: dict[str, Any], steady_from: float = 10.0) -> dict[str, float]:
    """Spec §9 figures of a run (``sim_world.offline.run_offline`` output), over t >= 0.

    Keys: peak_error, t_01 (s, error < 0.1 m from then on; NaN = never), t_001, steady_max,
    steady_rms, error_end, ax_min/ax_max (m/s^2; car a_x or X/m), delta_min/delta_max (all, rad),
    delta_min_steady/delta_max_steady, delta_rate_max (rad/s; includes the engagement at t = 0),
    delta_rate_max_engaged (t >= 0.1 s), slip_max (rad, max |front/rear slip angle| of the
    followers; command delta used as the wheel angle), heading_offset_steady (rad, max
    |psi_i - psi_L| for t >= steady_from), lat_acc_max (m/s^2, |v' + u r|),
    lateral_force_per_mass_max |Y/m| and yaw_moment_per_inertia_max |N/I_z| (fully actuated),
    saturated (any limit active at any step).
    """
    t = run["t"]
    sel = t >= -1e-9
    err = formation_errors(setup, run["planar"])[sel]
    tt = t[sel]
    worst = err.max(axis=1)
    steady = tt >= steady_from - 1e-9
    cmd = run["commands"][sel]
    fully = setup.extra["fully_actuated"]
    ax = cmd[:, :, 0] / (setup.extra["nominal"].m if fully else 1.0)
    delta = np.zeros_like(ax) if fully else cmd[:, :, 1]
    engaged = tt >= 0.1 - 1e-9
    tw = run["twists"][sel]
    u, v, r = tw[:, 1:, 0], tw[:, 1:, 1], tw[:, 1:, 5]
    nom = setup.extra["nominal"]
    us = np.maximum(u, 1.0)
    slip_f = delta - np.arctan2(v + nom.lf * r, us)
    slip_r = -np.arctan2(v - nom.lr * r, us)
    heading = run["planar"][sel][:, 1:, 2] - run["planar"][sel][:, :1, 2]
    heading = wrap(heading)
    # body-frame lateral acceleration a_y = v' + u r of the followers (central differences)
    lat = np.gradient(v, tt, axis=0) + u * r
    sat = np.zeros(1, bool)
    for key in ("status.steering_saturated", "status.speed_saturated"):
        if key in run:
            sat = sat | np.any(run[key][sel])
    return {
        "peak_error": float(worst.max()),
        "t_01": settle_time_below(tt, worst, 0.1, -math.inf),
        "t_001": settle_time_below(tt, worst, 0.01, -math.inf),
        "steady_max": float(err[steady].max()), "steady_rms": float(np.sqrt(np.mean(err[steady] ** 2))),
        "error_end": float(worst[-1]),
        "ax_min": float(ax.min()), "ax_max": float(ax.max()),
        "delta_min": float(delta.min()), "delta_max": float(delta.max()),
        "delta_min_steady": float(delta[steady].min()), "delta_max_steady": float(delta[steady].max()),
        "delta_rate_max": float(np.abs(np.diff(delta, axis=0)).max() / setup.dt),
        "delta_rate_max_engaged": float(np.abs(np.diff(delta[engaged], axis=0)).max() / setup.dt),
        "slip_max": float(max(np.abs(slip_f).max(), np.abs(slip_r).max())),
        "heading_offset_steady": float(np.abs(heading[steady]).max()),
        "lat_acc_max": float(np.abs(lat).max()),
        "lateral_force_per_mass_max": float(np.abs(cmd[:, :, 1]).max() / nom.m) if fully else 0.0,
        "yaw_moment_per_inertia_max": float(np.abs(cmd[:, :, 5]).max() / nom.iz) if fully else 0.0,
        "saturated": bool(sat.any()),
    }

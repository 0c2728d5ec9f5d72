"""World builder of ``multibody``: constraint-force leader–follower formation of dynamic cars
(seed 000 §5.3).

Spec: MULTIBODY_CONSTRAINT_FORMATION.md (§7 scenario). The world vehicles are
``["leader", f1, ..., fn]``, and each one is a dynamic planar car
(:mod:`formation_ctrl.schemes.multibody.vehicle_model`),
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
  data of :class:`formation_ctrl.schemes.multibody.vehicle_model.LeaderProgramme`). At t = 0 the
  leader is at (0, 0) with heading 0, and it drives straight before its first steering pulse.
  For ``t_start < 0`` (pre-init) it starts where its programme puts it at t_start.
* ``followers``: a list of ``{name, offset: [x, y], initial_error: [x, y], initial_speed}``. The
  offset is the commanded slot in the leader frame (m). ``initial_error`` is the position error
  of P from its slot at t = 0 in the leader frame (m), and ``initial_speed`` is u at t = 0 (m/s).
  At t = 0 the heading is 0 and v = r = 0. For t_start < 0 the followers drive straight at
  constant speed ("hold") and reach these states at t = 0.
* ``controller``: parameters of :data:`formation_ctrl.schemes.multibody.controller.PARAMETERS`
  for every follower (nested mappings are flattened with dots, e.g. ``gains: {kp: 1}``).
* ``presets``: ``{name: {controller overrides}}``, and ``default_preset``.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from formation_ctrl.params import ParameterError, validate_params
from formation_ctrl.pose import from_planar, planar_twist
from formation_ctrl.schemes.multibody import SCHEME
from formation_ctrl.schemes.multibody import vehicle_model as dyn
from formation_ctrl.schemes.multibody.controller import controller_from_params
from formation_ctrl.schemes.multibody.params import PARAMETERS
from sim_world.scenario_fields import field_error as _err
from sim_world.scenario_fields import finite_number as _num
from sim_world.scenario_fields import mapping
from sim_world.setup import Setup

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

    return Setup(scenario=dict(scenario), scheme=SCHEME, dt=dt, t_start=t_start, n_steps=n_steps,
                 world_vehicles=[leader_name] + names, follower_names=names,
                 reference_names=[leader_name], make_world=make_world,
                 make_controller=lambda n: controller_from_params(controller_params(n)),
                 controller_params=controller_params, preset=preset_name,
                 command_kind="wrench" if fully else "drive",
                 extra={"programme": prog, "nominal": nominal,
                        "plant": plant, "offsets": {n: o for n, o in zip(names, offsets)},
                        "lookahead": float(checked["lookahead"]), "fully_actuated": fully})

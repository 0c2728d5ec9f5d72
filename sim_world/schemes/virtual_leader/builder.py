"""World builder of ``virtual_leader``: scalable formation generation with two virtual leaders
(seed 001).

Scenario sections (besides name, scheme, description, dt, t_start, t_end):

* ``dimension``: 2 (USVs, speed-state unicycle) or 3 (kinematic UUVs, z up).
* ``virtual_leaders``: the VL motion
  (:class:`sim_world.schemes.virtual_leader.reference_motion.VirtualLeaderMotion`):
  ``motion: literal | rigid``, ``vl1: {position, heading, speed, pitch (3-D), yaw_rate: {bias,
  amplitude, frequency, phase}}``, ``vl2: {position, speed (literal), heading (literal,
  optional)}``, ``baumgarte: [k_b0, k_b1]`` (literal), ``kappa`` (rigid).
* ``controller``: ``law`` (cartesian | polar), gains as ``omega_n`` and ``zeta`` (k0 = omega_n^2,
  k1 = 2 zeta omega_n on every axis) or explicit ``k0``/``k1`` lists of 3, ``inverse_eps``,
  ``rho_min``, ``limits: {acceleration, yaw_rate, pitch_rate, pitch, cos_min}``,
  ``estimator: {order, window}``.
* ``followers``: columns (one entry per vehicle, vehicle i goes to slot i): ``x, y, heading,
  speed, distance, bearing_deg`` and in 3-D ``z, pitch, elevation_deg``; optional ``names``
  (default f1..fN).
* ``presets``: ``{name: {dotted.field: value}}`` overrides; ``default_preset`` names the one
  used when none is given.
* ``safety`` (optional): the collision-avoidance filter (:mod:`formation_ctrl.safety`), keys
  are the ``safety.*`` parameters without the prefix (``enabled, distance, gamma, share,
  neighbor_acceleration, max_acceleration, max_yaw_rate, weight_speed, penalty, solver,
  tracker: {alpha, beta, gate, max_speed, timeout}``); the same for every follower.
* ``sensing`` (optional): the range sensor of every vehicle (:mod:`sim_world.range_sensor`):
  ``{radius, noise_std, dropout, seed}``; the world then offers ``neighbors()``. Required when
  the filter is enabled.

The world integrates only the followers (:mod:`sim_world.schemes.virtual_leader.vehicles`);
vl1/vl2 come from ``Setup.reference_source`` (the VL motion, ``poses(t) -> (2, 7)``). The
spec's figures of a run: :mod:`sim_world.schemes.virtual_leader.studies`.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Mapping

import numpy as np

from formation_ctrl.params import ParameterError
from formation_ctrl.safety import SAFETY_NAMES
from formation_ctrl.schemes.virtual_leader import SCHEME
from formation_ctrl.schemes.virtual_leader.controller import controller_from_params
from formation_ctrl.slots import virtual_leader_offsets
from sim_world.range_sensor import sensor_from_config
from sim_world.scenario_fields import ScenarioError, mapping
from sim_world.schemes.virtual_leader.reference_motion import VirtualLeaderMotion
from sim_world.schemes.virtual_leader.vehicles import SpeedUnicycleWorld, UUVWorld
from sim_world.setup import Setup

# --------------------------------------------------------------------------------------------
# scenario -> setup
# --------------------------------------------------------------------------------------------

def _apply_preset(scenario: dict[str, Any], preset: str | None) -> dict[str, Any]:
    data = copy.deepcopy(scenario)
    presets = mapping(data.get("presets"), "presets", {})
    name = preset if preset is not None else data.get("default_preset")
    if name is None:
        return data
    if not isinstance(name, str) or name not in presets:
        raise ScenarioError(f"'presets': unknown preset {name!r}; known: "
                            f"{', '.join(presets) or '(none)'}")
    for dotted, value in mapping(presets[name], f"presets.{name}", {}).items():
        node = data
        keys = str(dotted).split(".")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise ScenarioError(f"'presets.{name}': {dotted!r} does not name a mapping field")
        node[keys[-1]] = copy.deepcopy(value)
    data["preset"] = name
    return data


def _column(fol: Mapping[str, Any], key: str, n: int | None, default: float | None = None
            ) -> list[float]:
    value = fol.get(key)
    if value is None and default is not None and n is not None:
        return [default] * n
    if not isinstance(value, list) or not value or (n is not None and len(value) != n) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value):
        want = f"{n} finite numbers" if n else "a non-empty list of finite numbers"
        raise ScenarioError(f"'followers.{key}': expected {want}, got {value!r}")
    return [float(v) for v in value]


def _followers(sc: Mapping[str, Any], dim: int) -> dict[str, Any]:
    fol = sc.get("followers")
    if not isinstance(fol, Mapping):
        raise ScenarioError("'followers': expected a mapping of columns (x, y, heading, ...)")
    x = _column(fol, "x", None)
    n = len(x)
    out = {"x": x, "y": _column(fol, "y", n), "heading": _column(fol, "heading", n),
           "speed": _column(fol, "speed", n), "distance": _column(fol, "distance", n),
           "bearing": [math.radians(v) for v in _column(fol, "bearing_deg", n)]}
    if any(d < 0 for d in out["distance"]):
        raise ScenarioError("'followers.distance': every d_i must be >= 0 m")
    if any(abs(b) > math.pi + 1e-12 for b in out["bearing"]):
        raise ScenarioError("'followers.bearing_deg': angles must lie in [-180, 180] deg")
    out["bearing"] = [max(-math.pi, min(math.pi, b)) for b in out["bearing"]]
    if dim == 3:
        out["z"] = _column(fol, "z", n)
        out["pitch"] = _column(fol, "pitch", n, 0.0)
        out["elevation"] = [math.radians(v) for v in _column(fol, "elevation_deg", n, 0.0)]
        if any(abs(p) >= 1.3 for p in out["pitch"]):
            raise ScenarioError("'followers.pitch': |pitch| must be < 1.3 rad")
    names = fol.get("names") or [f"f{i + 1}" for i in range(n)]
    if not isinstance(names, list) or len(names) != n or len(set(names)) != n or not all(
            isinstance(s, str) and s for s in names):
        raise ScenarioError(f"'followers.names': expected {n} distinct names")
    out["names"] = names
    return out


def _controller_common(sc: Mapping[str, Any], dim: int) -> dict[str, Any]:
    c = sc.get("controller") or {}
    if not isinstance(c, Mapping):
        raise ScenarioError("'controller': expected a mapping")
    if "k0" in c or "k1" in c:
        k0, k1 = c.get("k0"), c.get("k1")
    else:
        wn, zeta = c.get("omega_n", 0.5), c.get("zeta", 1.0)
        if not all(isinstance(v, (int, float)) and v > 0 for v in (wn, zeta)):
            raise ScenarioError("'controller.omega_n': omega_n and zeta must be > 0")
        k0, k1 = [wn * wn] * 3, [2.0 * zeta * wn] * 3
    lim = mapping(c.get("limits"), "controller.limits", {})
    est = mapping(c.get("estimator"), "controller.estimator", {})
    out = {"model": "uuv" if dim == 3 else "unicycle", "law": c.get("law", "cartesian"),
           "dt": float(sc["dt"]), "gains.k0": list(k0), "gains.k1": list(k1),
           "inverse_eps": c.get("inverse_eps", 0.2), "polar.rho_min": c.get("rho_min", 0.5)}
    for key in ("acceleration", "yaw_rate", "pitch_rate", "pitch", "cos_min"):
        if key in lim:
            out[f"limits.{key}"] = lim[key]
    for key in ("order", "window"):
        if key in est:
            out[f"estimator.{key}"] = est[key]
    return out


def _safety_section(sc: Mapping[str, Any]) -> dict[str, Any]:
    """Flat ``safety.*`` parameters of the scenario's ``safety`` section ({} if absent)."""
    sec = sc.get("safety")
    if sec is None:
        return {}
    if not isinstance(sec, Mapping):
        raise ScenarioError("'safety': expected a mapping (enabled, distance, gamma, ...)")
    out: dict[str, Any] = {}

    def flat(node: Mapping[str, Any], prefix: str) -> None:
        for key, value in node.items():
            name = f"{prefix}.{key}"
            if isinstance(value, Mapping):
                flat(value, name)
            elif name not in SAFETY_NAMES:
                raise ScenarioError(f"'{name}': unknown field; known: "
                                    f"{', '.join(sorted(n[7:] for n in SAFETY_NAMES))}")
            else:
                out[name] = value
    flat(sec, "safety")
    return out


def build_setup(scenario: dict[str, Any], preset: str | None = None) -> Setup:
    """The :class:`Setup` of a virtual-leader scenario (see the module docstring).

    Raises:
        ScenarioError: invalid content, naming the field.
    """
    sc = _apply_preset(scenario, preset)
    dim = sc.get("dimension", 2)
    if dim not in (2, 3):
        raise ScenarioError(f"'dimension': expected 2 or 3, got {dim!r}")
    vls = sc.get("virtual_leaders")
    if not isinstance(vls, Mapping):
        raise ScenarioError("'virtual_leaders': expected a mapping (motion, vl1, vl2)")
    try:
        motion = VirtualLeaderMotion(vls, dim)
    except ValueError as err:
        raise ScenarioError(str(err)) from None
    fol = _followers(sc, dim)
    common = dict(_controller_common(sc, dim), **_safety_section(sc))
    try:
        sensor_from_config(sc.get("sensing"))          # validate the section
    except ValueError as err:
        raise ScenarioError(str(err)) from None
    if common.get("safety.enabled") and sc.get("sensing") is None:
        raise ScenarioError("'safety.enabled': the safety filter needs a 'sensing' section "
                            "(radius, noise_std, dropout, seed)")
    names = fol["names"]
    n = len(names)
    dt, t0 = float(sc["dt"]), float(sc["t_start"])
    n_steps = int(round((float(sc["t_end"]) - t0) / dt))

    def params(name: str) -> dict[str, Any]:
        if name not in names:
            raise KeyError(f"no follower {name!r}; followers: {', '.join(names)}")
        i = names.index(name)
        p = dict(common, vehicle=name, **{"initial_speed": fol["speed"][i],
                                          "spec.distance": fol["distance"][i],
                                          "spec.bearing": fol["bearing"][i]})
        if dim == 3:
            p["spec.elevation"] = fol["elevation"][i]
        return p

    try:
        for name in names:
            controller_from_params(params(name))
    except ParameterError as err:
        raise ScenarioError(f"'controller': {err}") from None

    if dim == 2:
        states = np.stack([fol["x"], fol["y"], fol["heading"], fol["speed"]], axis=-1)

        def make_world() -> SpeedUnicycleWorld:
            return SpeedUnicycleWorld(states, dt, t0, sensor_from_config(sc.get("sensing")))
    else:
        states = np.stack([fol["x"], fol["y"], fol["z"], fol["pitch"], fol["heading"],
                           fol["speed"]], axis=-1)

        def make_world() -> UUVWorld:
            return UUVWorld(states, dt, t0, sensor_from_config(sc.get("sensing")))

    offsets = virtual_leader_offsets(fol["distance"], fol["bearing"],
                                     fol["elevation"] if dim == 3 else 0.0)
    return Setup(scenario=sc, scheme=SCHEME, dt=dt, t_start=t0, n_steps=n_steps,
                 world_vehicles=list(names), follower_names=list(names),
                 reference_names=["vl1", "vl2"], make_world=make_world,
                 make_controller=lambda name: controller_from_params(params(name)),
                 controller_params=params, preset=sc.get("preset"), reference_source=motion,
                 sensing=sc.get("sensing") is not None,
                 extra={"dimension": dim, "motion": motion, "offsets": offsets, "n_followers": n})

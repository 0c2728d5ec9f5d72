"""Scheme ``virtual_leader``: scalable formation generation with two virtual leaders (seed 001).

Scenario sections (besides name, scheme, description, dt, t_start, t_end):

* ``dimension``: 2 (USVs, speed-state unicycle) or 3 (kinematic UUVs, z up).
* ``virtual_leaders``: the VL motion (:class:`sim_world.reference_motion.VirtualLeaderMotion`):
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

The world integrates only the followers; vl1/vl2 come from ``Setup.reference_source`` (the VL
motion, ``poses(t) -> (2, 7)``). ``Setup.extra['make_batch_controller'](exact_reference=False)``
gives one batched controller for all followers (identical math to the per-follower ones), which
:func:`simulate` uses; :func:`summarize` computes the spec's figures.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Any, Mapping

import numpy as np

from formation_ctrl.evaluation.metrics import settle_time_below
from formation_ctrl.safety import SAFETY_NAMES, wrap_safety
from formation_ctrl.schemes.virtual_leader.controller import (VirtualLeaderController,
                                                              batch_from_params,
                                                              controller_from_params)
from formation_ctrl.schemes.virtual_leader.geometry import desired_spatial, slot_offsets
from sim_world.range_sensor import sensor_from_config
from sim_world.reference_motion import VirtualLeaderMotion
from sim_world.scheme import Setup
from sim_world.vl_vehicles import SpeedUnicycleWorld, UUVWorld

from sim_world.scenario import ScenarioError, mapping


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

    from formation_ctrl.params import ParameterError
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

    def make_batch(exact_reference: bool = False) -> Any:
        return batch_from_params([params(nm) for nm in names],
                                 exact_reference=motion if exact_reference else None)

    offsets = slot_offsets(fol["distance"], fol["bearing"],
                           fol["elevation"] if dim == 3 else 0.0)
    return Setup(scenario=sc, dt=dt, t_start=t0, n_steps=n_steps, world_vehicles=list(names),
                 follower_names=list(names), reference_names=["vl1", "vl2"],
                 make_world=make_world,
                 make_controller=lambda name: controller_from_params(params(name)),
                 controller_params=params, reference_source=motion,
                 extra={"dimension": dim, "motion": motion, "offsets": offsets,
                        "make_batch_controller": make_batch, "n_followers": n})


# --------------------------------------------------------------------------------------------
# offline run (batched) and the spec's figures
# --------------------------------------------------------------------------------------------

def slot_positions(setup: Setup, t: float) -> np.ndarray:
    """``(N, 3)`` true slot positions at t from the exact VL state (m)."""
    s = setup.reference_source.state(t)
    rd, _, _ = desired_spatial(s.r1, s.v1, s.a1, s.r2 - s.r1, s.v2 - s.v1, s.a2 - s.a1,
                               setup.extra["offsets"])
    return rd


def simulate(setup: Setup, *, exact_reference: bool = False, batched: bool = True,
             n_steps: int | None = None) -> dict[str, np.ndarray]:
    """Offline lockstep run (:func:`sim_world.offline.run_offline`, the one step loop) with the
    spec's series: poses(t_k) -> controllers -> world.step, as over DDS.

    Args:
        exact_reference: controllers get the analytic VL derivatives (tests only).
        batched: one batched controller for all followers (fast) or one follower runtime per
            follower (``setup.make_controller``, exactly what ROS followers run).
        n_steps: run this many steps instead of ``setup.n_steps``.

    Returns:
        ``t (K+1,)``, ``pos (K+1, N, 3)``, ``slot (K+1, N, 3)``, ``error (K+1, N)`` (m, true
        distance to the slot), ``speed (K+1, N)``, ``cmd (K, N, 6)``, ``wall`` (s).
    """
    from sim_world.offline import run_offline
    run = dataclasses.replace(setup, n_steps=setup.n_steps if n_steps is None else n_steps)
    if exact_reference:
        params, motion = setup.controller_params, setup.reference_source
        run = dataclasses.replace(
            run, make_controller=lambda nm: wrap_safety(VirtualLeaderController(
                params(nm), exact_reference=motion), params(nm)),
            extra={**setup.extra,
                   "make_batch_controller": lambda: setup.extra["make_batch_controller"](True)})
    wall = time.perf_counter()
    res = run_offline(run, fast=batched)
    wall = time.perf_counter() - wall
    t, pos = res["t"], res["poses"][..., 0:3]
    slot = np.stack([slot_positions(setup, tk) for tk in t])
    error = np.linalg.norm(pos - slot, axis=-1)
    return {"t": t, "pos": pos, "slot": slot, "error": error, "speed": res["twists"][..., 0],
            "cmd": res["commands"][:-1], "wall": np.array(wall)}


def fitted_rate(t: np.ndarray, emax: np.ndarray, hi: float = 0.1, lo: float = 1e-4) -> float:
    """Exponential decay rate (1/s) of ``emax``: log-linear LS from t(emax < hi) on, emax > lo.

    The default window 0.1 m .. 1e-4 m stays above the O(dt^2) floor of the sampled loop
    (~1e-5 m); on the ideal critically damped curve of the hexagon it gives 0.4645 1/s
    (the spec's continuous prototype, fitted down to 1e-10 m: 0.472 1/s).
    """
    t0 = settle_time_below(t, emax, hi, -math.inf)
    m = (t >= t0) & (emax > lo)
    if not np.isfinite(t0) or m.sum() < 10:
        return math.nan
    slope = np.polyfit(t[m], np.log(emax[m]), 1)[0]
    return float(-slope)


def min_pair_distance(pos: np.ndarray, t: np.ndarray) -> tuple[float, int, int, float]:
    """Minimum inter-vehicle distance over the run: ``(d (m), i, j, t (s))`` (0-based i < j)."""
    n = pos.shape[1]
    iu, ju = np.triu_indices(n, 1)
    best = (math.inf, -1, -1, math.nan)
    for s in range(0, len(t), 2048):               # chunked: (K, pairs) can be large
        diff = pos[s:s + 2048, iu] - pos[s:s + 2048, ju]
        d = np.linalg.norm(diff, axis=-1)
        k, pidx = np.unravel_index(np.argmin(d), d.shape)
        if d[k, pidx] < best[0]:
            best = (float(d[k, pidx]), int(iu[pidx]), int(ju[pidx]), float(t[s + k]))
    return best


def summarize(res: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The spec §8 figures of a :func:`simulate` result."""
    t, e = res["t"], res["error"].max(axis=1)
    dmin, i, j, tmin = min_pair_distance(res["pos"], t)
    cmd = res["cmd"]
    return {"max_e0": float(e[0]), "t_1m": settle_time_below(t, e, 1.0, -math.inf),
            "t_0.1m": settle_time_below(t, e, 0.1, -math.inf),
            "t_0.01m": settle_time_below(t, e, 0.01, -math.inf),
            "rate": fitted_rate(t, e), "final_error": float(e[-1]),
            "max_error_after_30s": float(e[t >= 30.0].max()) if np.any(t >= 30.0) else math.nan,
            "min_pair": dmin, "min_pair_i": i + 1, "min_pair_j": j + 1, "min_pair_t": tmin,
            "peak_yaw_rate": float(np.abs(cmd[..., 5]).max()) if cmd.size else math.nan,
            "min_speed": float(np.abs(res["speed"]).min()), "wall": float(res["wall"])}


# --------------------------------------------------------------------------------------------
# scaling study
# --------------------------------------------------------------------------------------------

def scaled_hexagon_scenario(n: int, seed: int = 1, t_end: float = 60.0,
                            dt: float = 0.01) -> dict[str, Any]:
    """A hexagon-family scenario with n followers (n = 6, 24, 96, ...) for the scaling study.

    Slots on concentric rings about VL1: ring j (d = 10 j m) holds up to 6 j vehicles, evenly
    spaced (ring 1 is the seed's hexagon, angles +-30, +-90, +-150 deg); the last ring may be
    partial. Rigid VS with amplitude 0.05 * 10 / d_max rad/s so that the design rule
    ``|v1| - |omega| d_max >= 0.5 m/s`` holds; clamped inverse eps = 0.2 m/s. Initial states are
    random (seeded): x in U[-40, 60], y in U[-60 - 2 d_max, -50] m, psi in U[-pi, pi],
    u = 10 m/s, with a minimum initial separation of 2 m.
    """
    dist, bear = [], []
    ring = 1
    while len(dist) < n:
        cap = 6 * ring
        k = min(cap, n - len(dist))
        for m in range(k):
            dist.append(10.0 * ring)
            bear.append(math.degrees(math.pi / 6 + 2 * math.pi * m / k) if ring == 1 and k == 6
                        else math.degrees(2 * math.pi * (m + 0.5 * (ring % 2)) / k))
        ring += 1
    bear = [((b + 180.0) % 360.0) - 180.0 for b in bear]
    dmax = max(dist)
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        cand = np.array([rng.uniform(-40, 60), rng.uniform(-60 - 2 * dmax, -50)])
        if all(np.linalg.norm(cand - q) >= 2.0 for q in pts):
            pts.append(cand)
    xy = np.array(pts)
    return {
        "name": f"hexagon_scaled_{n}", "scheme": "virtual_leader",
        "description": f"Scaling study: {n} USVs on concentric rings about VL1 (rigid VS), "
                       "generated by formation_ctrl.schemes.virtual_leader.world.scaled_hexagon_scenario",
        "dt": dt, "t_start": 0.0, "t_end": t_end, "dimension": 2,
        "virtual_leaders": {"motion": "rigid",
                            "vl1": {"position": [-10.0, -20.0], "heading": math.pi / 2,
                                    "speed": 1.0, "yaw_rate": {"amplitude": round(0.5 / dmax, 6),
                                                               "frequency": 0.1}},
                            "vl2": {"position": [0.0, -20.0]}, "kappa": 1.0},
        "controller": {"law": "cartesian", "omega_n": 0.5, "zeta": 1.0, "inverse_eps": 0.2},
        "followers": {"x": [round(float(v), 3) for v in xy[:, 0]],
                      "y": [round(float(v), 3) for v in xy[:, 1]],
                      "heading": [round(float(v), 4) for v in rng.uniform(-math.pi, math.pi, n)],
                      "speed": [10.0] * n, "distance": dist,
                      "bearing_deg": [round(b, 6) for b in bear]},
    }


# --------------------------------------------------------------------------------------------
# random starts, batched (collision-avoidance study)
# --------------------------------------------------------------------------------------------

def random_start_states(n_runs: int, n: int, seed: int = 1, min_separation: float = 2.0,
                        speed: float = 10.0, dmax: float = 10.0) -> np.ndarray:
    """``(n_runs, n, 4)`` random initial [x, y, psi, u], drawn as :func:`scaled_hexagon_scenario`
    does: x in U[-40, 60] m, y in U[-60 - 2 dmax, -50] m (rejection sampling for a minimum
    pairwise separation ``min_separation``, m), psi in U[-pi, pi], u = ``speed`` (m/s).
    One seeded generator for all runs (run r uses the r-th draws)."""
    rng = np.random.default_rng(seed)
    out = np.empty((n_runs, n, 4))
    for r in range(n_runs):
        pts: list[np.ndarray] = []
        while len(pts) < n:
            cand = np.array([rng.uniform(-40, 60), rng.uniform(-60 - 2 * dmax, -50)])
            if all(np.linalg.norm(cand - q) >= min_separation for q in pts):
                pts.append(cand)
        out[r, :, 0:2] = pts
        out[r, :, 2] = rng.uniform(-math.pi, math.pi, n)
        out[r, :, 3] = speed
    return out


def simulate_random_starts(setup: Setup, states: np.ndarray, *, n_steps: int | None = None,
                           safety: bool | None = None, settle: float = 0.1
                           ) -> dict[str, np.ndarray]:
    """Many runs of a 2-D virtual-leader setup from different initial states, as **one** batch.

    All runs share the VL motion, so one batched controller steps the ``R N`` followers and one
    world integrates them; the range sensor (scenario ``sensing``) uses blocks of N, so runs do
    not see each other. The math per vehicle is that of R separate runs (the sensor noise is
    drawn from one generator for all runs, so with noise the draws differ from separate runs).

    Args:
        states: ``(R, N, 4)`` initial [x, y, psi, u] (see :func:`random_start_states`).
        safety: override ``safety.enabled`` (None: as in the scenario).
        settle: threshold (m) of the convergence time.

    Returns:
        ``t (K+1,)``, ``max_error (K+1, R)`` (m, worst vehicle), ``min_pair (K+1, R)`` (m),
        ``min_pair_run (R,)``, ``t_settle (R,)`` (s, NaN if not settled), ``safety_active
        (K, R)`` (fraction of the run's vehicles whose command the filter changed), ``wall``
        (s) and ``timing`` (filter/QP figures, when the filter is on).
    """
    from sim_world.range_sensor import RangeSensor
    states = np.asarray(states, float)
    n_runs, n = states.shape[0], states.shape[1]
    if setup.extra["dimension"] != 2 or n != setup.extra["n_followers"]:
        raise ValueError("simulate_random_starts: 2-D setups, states (R, n_followers, 4)")
    k_end = setup.n_steps if n_steps is None else n_steps
    plist = []
    for _ in range(n_runs):
        for i, nm in enumerate(setup.follower_names):
            p = setup.controller_params(nm)
            if safety is not None:
                p["safety.enabled"] = bool(safety)
            plist.append(p)
    for j, p in enumerate(plist):
        p["initial_speed"] = float(states.reshape(-1, 4)[j, 3])
    ctl = batch_from_params(plist)
    sens = setup.scenario.get("sensing")
    sensor = None
    if sens is not None:
        base = sensor_from_config(sens)
        sensor = RangeSensor(base.radius, base.noise_std, base.dropout, base.seed, block=n)
    world = SpeedUnicycleWorld(states.reshape(-1, 4), setup.dt, setup.t_start, sensor)
    needs = bool(getattr(ctl, "needs_neighbors", False))
    iu, ju = np.triu_indices(n, 1)
    t = np.empty(k_end + 1)
    emax = np.empty((k_end + 1, n_runs))
    dmin = np.empty((k_end + 1, n_runs))
    act = np.zeros((k_end, n_runs))
    wall = time.perf_counter()
    for k in range(k_end + 1):
        tk = setup.time(k)
        poses = world.poses()
        pos = poses[:, 0:2].reshape(n_runs, n, 2)
        slot = slot_positions(setup, tk)[:, 0:2]
        t[k] = tk
        emax[k] = np.linalg.norm(pos - slot, axis=-1).max(-1)
        dmin[k] = np.linalg.norm(pos[:, iu] - pos[:, ju], axis=-1).min(-1)
        if k == k_end:
            break
        ref = setup.reference_source.poses(tk)
        kw = {"neighbors": world.neighbors_dense()} if needs else {}
        c = ctl.step(tk, ref, poses, **kw)
        if needs:
            act[k] = ctl.activity()[0].reshape(n_runs, n).mean(-1)
        world.step(c)
    wall = time.perf_counter() - wall
    t_settle = np.array([settle_time_below(t, emax[:, r], settle, -math.inf)
                         for r in range(n_runs)])
    out = {"t": t, "max_error": emax, "min_pair": dmin, "min_pair_run": dmin.min(0),
           "t_settle": t_settle, "safety_active": act, "wall": np.array(wall)}
    if needs:
        out["timing"] = ctl.timing()
    return out

"""Studies of ``virtual_leader`` (offline): a run with the spec's series and figures (spec
VIRTUAL_LEADER_FORMATION §8), the scaling scenarios and batched random starts for the
collision-avoidance study (``scripts/bench_virtual_leader.py``, ``bench_safety.py``, the README's
virtual-leader tables). Every step loop is the one of :mod:`sim_world.stepping`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Mapping

import numpy as np

from formation_ctrl.evaluation.metrics import settle_time_below
from formation_ctrl.safety import wrap_safety
from formation_ctrl.schemes.virtual_leader.controller import VirtualLeaderController, batch_from_params
from formation_ctrl.slots import virtual_leader_slot_rates
from sim_world.offline import run_offline
from sim_world.range_sensor import RangeSensor, sensor_from_config
from sim_world.schemes.virtual_leader.vehicles import SpeedUnicycleWorld
from sim_world.setup import Setup
from sim_world.stepping import WorldStepper


def slot_positions(setup: Setup, t: float) -> np.ndarray:
    """``(N, 3)`` true slot positions at t from the exact VL state (m)."""
    s = setup.reference_source.state(t)
    return slots_of(s.r1, s.r2, setup.extra["offsets"])


_ZERO3 = np.zeros(3)


def slots_of(r1: np.ndarray, r2: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """``(N, 3)`` slots (m, map) of VL1 at ``r1`` and VL2 at ``r2`` ``(3,)``: the positions
    of :func:`~formation_ctrl.slots.virtual_leader_slot_rates` (they need no derivative)."""
    rd, _, _ = virtual_leader_slot_rates(r1, _ZERO3, _ZERO3, r2 - r1, _ZERO3, _ZERO3, offsets)
    return rd


def simulate(setup: Setup, *, exact_reference: bool = False, batched: bool = True,
             n_steps: int | None = None) -> dict[str, np.ndarray]:
    """Offline lockstep run (:func:`sim_world.offline.run_offline`, the one step loop) with the
    spec's series: poses(t_k) -> controllers -> world.step, as over DDS.

    Args:
        exact_reference: controllers get the analytic VL derivatives (one controller per
            follower; tests only).
        batched: one batched controller for all followers (fast) or one follower runtime per
            follower (``setup.make_controller``, exactly what ROS followers run).
        n_steps: run this many steps instead of ``setup.n_steps``.

    Returns:
        ``t (K+1,)``, ``pos (K+1, N, 3)``, ``slot (K+1, N, 3)``, ``error (K+1, N)`` (m, true
        distance to the slot), ``speed (K+1, N)``, ``cmd (K, N, 6)``, ``wall`` (s).
    """
    run = dataclasses.replace(setup, n_steps=setup.n_steps if n_steps is None else n_steps)
    if exact_reference:
        params, motion = setup.controller_params, setup.reference_source
        run = dataclasses.replace(
            run, make_controller=lambda nm: wrap_safety(VirtualLeaderController(
                params(nm), exact_reference=motion), params(nm)))
        batched = False
    wall = time.perf_counter()
    res = run_offline(run, fast=batched)
    return spec_series(setup, res, time.perf_counter() - wall)


def spec_series(setup: Setup, res: Mapping[str, Any], wall: float = math.nan
                ) -> dict[str, np.ndarray]:
    """The spec's series (those of :func:`simulate`) of an offline run ``res``
    (:func:`sim_world.offline.run_offline`) of ``setup``; ``wall`` (s) the run took."""
    t, pos = res["t"], res["poses"][..., 0:3]
    refs, offsets = res["reference_poses"][..., 0:3], setup.extra["offsets"]
    slot = np.stack([slots_of(r[0], r[1], offsets) for r in refs])   # the exact VL positions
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


def spec_figures(res: Mapping[str, np.ndarray]) -> dict[str, float]:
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
                       "generated by sim_world.schemes.virtual_leader.studies."
                       "scaled_hexagon_scenario",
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
    world integrates them (one :class:`~sim_world.stepping.WorldStepper`); the range sensor
    (scenario ``sensing``) uses blocks of N, so runs do not see each other. The math per vehicle
    is that of R separate runs (the sensor noise is drawn from one generator for all runs, so
    with noise the draws differ from separate runs).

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
    states = np.asarray(states, float)
    n_runs, n = states.shape[0], states.shape[1]
    if setup.extra["dimension"] != 2 or n != setup.extra["n_followers"]:
        raise ValueError("simulate_random_starts: 2-D setups, states (R, n_followers, 4)")
    k_end = setup.n_steps if n_steps is None else n_steps
    plist = []
    for _ in range(n_runs):
        for nm in setup.follower_names:
            p = setup.controller_params(nm)
            if safety is not None:
                p["safety.enabled"] = bool(safety)
            plist.append(p)
    for j, p in enumerate(plist):
        p["initial_speed"] = float(states.reshape(-1, 4)[j, 3])
    ctl = batch_from_params(plist)
    needs = setup.scheme.needs(plist[0]).neighbors
    sens = setup.scenario.get("sensing")
    sensor = None
    if sens is not None:
        base = sensor_from_config(sens)
        sensor = RangeSensor(base.radius, base.noise_std, base.dropout, base.seed, block=n)
    names = [f"{nm}_{r}" for r in range(n_runs) for nm in setup.follower_names]
    batch = dataclasses.replace(
        setup, n_steps=k_end, world_vehicles=names, follower_names=names,
        make_world=lambda: SpeedUnicycleWorld(states.reshape(-1, 4), setup.dt, setup.t_start,
                                              sensor))
    stepper = WorldStepper(batch)
    iu, ju = np.triu_indices(n, 1)
    t = np.empty(k_end + 1)
    emax = np.empty((k_end + 1, n_runs))
    dmin = np.empty((k_end + 1, n_runs))
    act = np.zeros((k_end, n_runs))
    wall = time.perf_counter()
    for k in range(k_end + 1):
        w = stepper.sample(k)
        pos = w.poses[:, 0:2].reshape(n_runs, n, 2)
        slot = slots_of(w.references[0, 0:3], w.references[1, 0:3], setup.extra["offsets"])[:, 0:2]
        t[k] = w.t
        emax[k] = np.linalg.norm(pos - slot, axis=-1).max(-1)
        dmin[k] = np.linalg.norm(pos[:, iu] - pos[:, ju], axis=-1).min(-1)
        if k == k_end:
            break
        kw = {"neighbors": stepper.world.neighbors_dense()} if needs else {}
        c = ctl.step(w.t, w.references, w.poses, **kw)
        if needs:
            act[k] = ctl.activity()[0].reshape(n_runs, n).mean(-1)
        stepper.advance(c)
    wall = time.perf_counter() - wall
    t_settle = np.array([settle_time_below(t, emax[:, r], settle, -math.inf)
                         for r in range(n_runs)])
    out = {"t": t, "max_error": emax, "min_pair": dmin, "min_pair_run": dmin.min(0),
           "t_settle": t_settle, "safety_active": act, "wall": np.array(wall)}
    if needs:
        out["timing"] = ctl.timing()
    return out

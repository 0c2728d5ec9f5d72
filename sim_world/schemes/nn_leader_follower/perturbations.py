"""Monte-Carlo perturbations of ``nn_leader_follower``: :data:`HOOKS`.

What the randomizations mean here:

* ``initial_pose``: the followers' initial x, y (leader axes at t_start) get the position
  offset; the heading offset is added to the yaw (``at_leader`` headings are re-aimed from the
  perturbed position first).
* ``maneuver``: ``acceleration_scale`` / ``steering_scale`` multiply *all* surge-acceleration /
  steering-rate pulse values of the leader (one factor per profile keeps the maneuver's shape:
  the steering pulses still sum to a straight final course).
* ``model``: ``yaw_rate_lag`` T: the follower yaw rate follows the command through a
  first-order lag (:class:`sim_world.vehicles.LagUnicycle`; T = 0: the ideal unicycle);
  ``cornering_stiffness_scale`` multiplies both axle cornering stiffnesses of the leader's tyres.

The position error is the true one (spec §12, truth poses). :func:`run_batched` steps all runs at
once: one :class:`~formation_ctrl.schemes.nn_leader_follower.controller.NNAdaptiveBatch` of batch
N x n_followers, the follower unicycle arcs vectorized, the leader trajectories precomputed per
distinct (maneuver, stiffness) variant (:func:`sim_world.leader_model.simulate_leader_batch`; the
nominal one is the scheme's own cached trajectory).
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import numpy as np

from formation_ctrl.evaluation import metrics as M
from formation_ctrl.geometry import unicycle_arc
from formation_ctrl.pose import from_planar, planar
from formation_ctrl.runtime.health import HealthLimits, HealthMonitor
from formation_ctrl.schemes.nn_leader_follower.controller import NNAdaptiveBatch
from sim_world.leader_model import (
    leader_config,
    sample_trajectories,
    scaled_leader_section,
    simulate_leader_batch,
)
from sim_world.monte_carlo.config import MCConfig
from sim_world.monte_carlo.hooks import MonteCarloHooks, Progress
from sim_world.monte_carlo.memory import array_bytes
from sim_world.monte_carlo.metrics import BatchMetrics
from sim_world.monte_carlo.variants import BatchedMeasurement, Variants
from sim_world.schemes.nn_leader_follower.builder import initial_state
from sim_world.setup import Setup
from sim_world.vehicles import LagUnicycle, PlanarWorld, lag_coefficients, lag_unicycle_step


def variant_scenario(scenario: dict[str, Any], setup: Setup, var: Variants,
                     i: int) -> dict[str, Any]:
    """Scenario mapping of run i: the leader maneuver and tyres scaled, the followers' initial
    x, y (leader axes) moved and their headings (``at_leader`` re-aimed first) turned."""
    sc = copy.deepcopy(scenario)
    sc["leader"] = {**scaled_leader_section(sc["leader"], var.acceleration_scale[i],
                                            var.steering_scale[i], var.stiffness_scale[i])}
    if np.any(var.position_offset[i] != 0) or np.any(var.heading_offset[i] != 0):
        lead = [float(v) for v in setup.leader_trajectory.sample(setup.t_start)[0]]
        for j, f in enumerate(sc["followers"]):
            init = dict(f.get("initial", {}))
            init["x"] = float(init["x"]) + float(var.position_offset[i, j, 0])
            init["y"] = float(init["y"]) + float(var.position_offset[i, j, 1])
            if init.get("heading", "at_leader") == "at_leader":
                psi = initial_state(lead, init, f"followers.{j}.initial")[2]
                rel = float(psi) - lead[2]
            else:
                rel = float(init["heading"])
            init["heading"] = float(rel + float(var.heading_offset[i, j]))
            f["initial"] = init
    return sc


def variant_setup(vs: Setup, var: Variants, i: int) -> Setup:
    """Run i with a yaw-rate lag T > 0: the followers become :class:`LagUnicycle` s."""
    if not var.yaw_rate_lag[i] > 0:
        return vs
    init = np.concatenate([vs.extra["initial_states"], np.zeros((len(vs.follower_names), 1))],
                          axis=1)
    traj = vs.leader_trajectory
    lname = vs.reference_names[0]
    model = LagUnicycle(var.yaw_rate_lag[i])
    names, dt, t0 = list(vs.world_vehicles), vs.dt, vs.t_start
    fnames = list(vs.follower_names)
    return dataclasses.replace(vs, make_world=lambda: PlanarWorld(
        names, {lname: traj.sample}, fnames, model, init, dt, t0))


# --------------------------------------------------------------------------------------------
# batched execution
# --------------------------------------------------------------------------------------------

def _can_batch(setup: Setup) -> bool:
    return setup.leader_trajectory is not None and "initial_states" in setup.extra


def _initial_states(setup: Setup, var: Variants) -> np.ndarray:
    """``(N, n_f, 3)`` perturbed initial follower states [x, y, psi] (inertial), as the world
    builder places them."""
    nominal = np.asarray(setup.extra["initial_states"], float)
    out = np.repeat(nominal[None], var.n, axis=0)
    moved = np.any(var.position_offset != 0, axis=(1, 2)) | np.any(var.heading_offset != 0, 1)
    if not moved.any():
        return out
    lead = setup.leader_trajectory.sample(setup.t_start)[0]
    followers = setup.scenario["followers"]
    for i in np.flatnonzero(moved):
        for j, f in enumerate(followers):
            init = dict(f.get("initial", {}))
            init["x"] = float(init["x"]) + var.position_offset[i, j, 0]
            init["y"] = float(init["y"]) + var.position_offset[i, j, 1]
            out[i, j] = initial_state(lead, init, f"followers.{j}.initial")
            out[i, j, 2] += var.heading_offset[i, j]
    return out


def _leaders(setup: Setup, var: Variants, times: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leader planar/nu on the time grid per distinct variant ``(M, K, 3)`` and the run ->
    variant index ``(N,)``. The nominal variant uses the scheme's own trajectory."""
    keys = np.stack([var.acceleration_scale, var.steering_scale, var.stiffness_scale], 1)
    uniq, index = np.unique(keys, axis=0, return_inverse=True)
    traj = setup.leader_trajectory
    states = np.empty((len(uniq), len(traj.t), 3))
    nus = np.empty_like(states)
    nominal = np.all(uniq == 1.0, axis=1)
    states[nominal], nus[nominal] = traj.state, traj.nu
    other = np.flatnonzero(~nominal)
    if other.size:
        sec = {k: v for k, v in setup.scenario["leader"].items() if k != "name"}
        t_end = float(setup.scenario["t_end"])
        st, nu = simulate_leader_batch(leader_config(sec), setup.dt, t_end, uniq[other, 0],
                                       uniq[other, 1], uniq[other, 2])
        states[other], nus[other] = st, nu
    lp = np.empty((len(uniq), len(times), 3))
    lnu = np.empty_like(lp)
    for k, t in enumerate(times):
        lp[:, k], lnu[:, k] = sample_trajectories(states, nus, traj.initial_speed, traj.dt, t)
    return lp, lnu, np.asarray(index).reshape(-1)


def run_batched(setup: Setup, cfg: MCConfig, var: Variants,
                progress: Progress | None = None, record: bool = False) -> dict[str, Any]:
    """All variants of a setup of this scheme stepped together (the hooks' batched runner,
    called through :func:`sim_world.monte_carlo.runner.run_batched`).

    Loop order per step k equals :func:`run_offline`: poses of step k (through the quaternion
    form) -> measurement (noise, delay) -> one :class:`NNAdaptiveBatch` step for all
    N x n_f followers -> follower arcs. ``progress(1)`` after every time step.

    Returns:
        dict with ``t`` ``(K,)``, ``per_run`` (metric arrays ``(N,)``), ``worst_error``
        ``(K, N)`` (m) and, with ``record=True``, ``planar`` ``(K, N, n_vehicles, 3)`` and
        ``commands`` ``(K, N, n_f, 2)`` [u, r].
    """
    if not _can_batch(setup):
        raise ValueError("run_batched needs an nn_leader_follower setup")
    n, nf = var.n, len(setup.follower_names)
    n_k = setup.n_steps + 1
    times = np.array([setup.time(k) for k in range(n_k)])
    lead_p, lead_nu, lidx = _leaders(setup, var, times)
    same_leader = lead_p.shape[0] == 1
    params = setup.controller_params(setup.follower_names[0])
    specs = np.array([setup.extra["specs"][nm] for nm in setup.follower_names], float)
    ctrl = NNAdaptiveBatch(params, specs=np.tile(specs, (n, 1)))
    truth_nu = ctrl.law == "true_delta"
    f_c = np.tile(specs, (n, 1)).reshape(n, nf, 2)
    states = _initial_states(setup, var)
    r_act = np.zeros((n, nf))
    lag = np.repeat(var.yaw_rate_lag[:, None], nf, axis=1)
    use_lag = bool(np.any(lag > 0))
    lag_c = lag_coefficients(lag, setup.dt)
    measure = BatchedMeasurement(cfg, var, n_k, nf, 2)
    acc = BatchMetrics(n, n_k, setup.dt)
    health = HealthMonitor(HealthLimits(), setup.dt, rows=n * nf)   # the followers' own monitor
    rec_pl = np.empty((n_k, n, nf + 1, 3)) if record else None
    rec_cmd = np.empty((n_k, n, nf, 2)) if record else None
    for k in range(n_k):
        tk = times[k]
        allp = np.empty((n, nf + 1, 3))
        allp[:, 0] = lead_p[0, k][None] if same_leader else lead_p[lidx, k]
        allp[:, 1:] = states
        poses = from_planar(allp)                                   # (N, n_f + 1, 7)
        pl = planar(poses)                                          # what a message carries
        seen = np.empty((n, nf, 2, 7))
        seen[:, :, 0] = poses[:, None, 0]
        seen[:, :, 1] = poses[:, 1:]
        meas = measure(k, seen)                                     # (N, n_f, 2, 3)
        nu = None
        if truth_nu:
            lnu = lead_nu[0, k][None] if same_leader else lead_nu[lidx, k]
            nu = np.repeat(np.broadcast_to(lnu, (n, 3)), nf, axis=0)
        u, r = ctrl.step(tk, meas[:, :, 0].reshape(n * nf, 3), meas[:, :, 1].reshape(n * nf, 3),
                         nu)
        u2, r2 = u.reshape(n, nf), r.reshape(n, nf)
        # metrics on the truth (the published poses)
        worst = M.worst_norm(M.position_error_leader_axes(pl[:, 0], pl[:, 1:], f_c))
        acc.add(k, tk, worst, allp, pl[:, :, 0:2], u2, r2, ctrl.flip.reshape(n, nf).sum(axis=1))
        commands = np.zeros((n * nf, 6))
        commands[:, 0], commands[:, 5] = u, r
        health.check(tk, commands, {"position_error": ctrl.position_error,
                                    "leader_term_estimate": ctrl.delta_hat,
                                    "speed_saturated": ctrl.u_sat, "yaw_rate_saturated": ctrl.r_sat,
                                    "heading_flip": ctrl.flip})
        if record:
            rec_pl[k], rec_cmd[k, ..., 0], rec_cmd[k, ..., 1] = pl, u2, r2
        if k < setup.n_steps:
            if use_lag:
                states, r_act = lag_unicycle_step(states, r_act, u2, r2, lag, setup.dt, lag_c)
            else:
                states = unicycle_arc(states, u2, r2, setup.dt)
        if progress is not None:
            progress(1)
    per_run = acc.finish(times, cfg, health.trips.reshape(n, nf).sum(axis=1))
    out: dict[str, Any] = {"t": times, "per_run": per_run, "worst_error": acc.worst}
    if record:
        out["planar"], out["commands"] = rec_pl, rec_cmd
    return out


def batch_memory(setup: Setup, cfg: MCConfig) -> tuple[float, float]:
    """Bytes one run takes in :func:`run_batched`, and bytes per time step.

    Per run: each follower row's controller and health-monitor state three times over (the
    state and the temporaries of a step), six pose-sized temporaries per vehicle, and the
    measurement's noise block and delay history (:meth:`BatchedMeasurement.bytes_per_run`).
    Per time step: the worst-error series (1 float) and, when the maneuver or the tyres are
    randomized (one leader trajectory per run), the leader's batch integration at its peak
    (7 samples integrated, copied to 2 x 3 state / velocity: 13 floats).
    """
    nf = len(setup.follower_names)
    n_k = setup.n_steps + 1
    first = setup.follower_names[0]
    params = setup.controller_params(first)
    row = NNAdaptiveBatch(params, specs=np.array([setup.extra["specs"][first]], float))
    row_state = array_bytes(row) + array_bytes(HealthMonitor(HealthLimits(), setup.dt, rows=1))
    temporaries = 8 * 6 * 7 * (nf + 1)
    measurement = BatchedMeasurement.bytes_per_run(cfg, n_k, nf, 2, int(cfg.delay_steps[1]))
    per_run = 3 * nf * row_state + temporaries + measurement
    own_leader = bool({"acceleration_scale", "steering_scale", "cornering_stiffness_scale"}
                      & cfg.active_fields())
    return float(per_run), float(8 * (1 + (13 if own_leader else 0)))


HOOKS = MonteCarloHooks(
    randomizations=frozenset({"initial_pose", "maneuver", "model"}),
    variant_scenario=variant_scenario,
    variant_setup=variant_setup,
    batched_runner=run_batched,
    can_batch=_can_batch,
    batch_memory=batch_memory,
    true_error=True,
)

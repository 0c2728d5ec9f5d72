"""Monte-Carlo execution: the runs of a configuration, batched or looped, and the summary.

* batched (:func:`run_batched`): the scheme's hooks step all runs at once
  (``MonteCarloHooks.batched_runner``).
* looped (:func:`run_looped`, any scheme): each variant's Setup (:func:`variant_setup`) runs
  through :func:`sim_world.offline.run_offline`; sensor noise and delay wrap the controllers,
  the other randomizations come from the scheme's hooks.

:func:`monte_carlo` runs either in this process or, given a Dask client, on the cluster
(:mod:`sim_world.monte_carlo.cluster`), in chunks of runs sized to the memory
(:mod:`sim_world.monte_carlo.memory`); same numbers.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import numpy as np

from sim_world.monte_carlo.config import MCConfig
from sim_world.monte_carlo.hooks import check_support, hooks_for
from sim_world.monte_carlo.memory import (ChunkPlan, MemoryEstimate, available_memory,
                                          check_results_fit, chunk_budget, estimate_memory,
                                          plan_chunks)
from sim_world.monte_carlo.metrics import distributions, failure_summary, run_metrics
from sim_world.monte_carlo.variants import (MeasuredController, Variants, noise_generator,
                                            sample_variants)
from sim_world.offline import run_offline
from sim_world.scheme import Setup

Progress = Callable[[float], None]
"""Called with the number of units (time steps or runs) just completed (runs can be
fractional on a cluster: a chunk's share as it advances)."""


# --------------------------------------------------------------------------------------------
# batched execution
# --------------------------------------------------------------------------------------------

def can_batch(setup: Setup) -> bool:
    """True when :func:`run_batched` applies (the scheme's hooks have a batched runner that
    accepts this setup)."""
    hooks = hooks_for(setup.scenario["scheme"])
    return hooks.batched_runner is not None and hooks.can_batch(setup)


def run_batched(setup: Setup, cfg: MCConfig, var: Variants | None = None,
                progress: Progress | None = None, record: bool = False) -> dict[str, Any]:
    """All variants stepped together by the scheme's batched runner.

    The loop order per step equals :func:`run_offline`; ``progress(1)`` after every time step.

    Returns:
        dict with ``t`` ``(K,)``, ``per_run`` (metric arrays ``(N,)``), ``worst_error``
        ``(K, N)`` (m) and, with ``record=True``, ``planar`` ``(K, N, n_vehicles, 3)`` and
        ``commands`` ``(K, N, n_f, 2)`` [u, r].

    Raises:
        ValueError: the scheme has no batched runner for this setup.
    """
    if not can_batch(setup):
        raise ValueError(f"scheme {setup.scenario['scheme']!r}: no batched Monte-Carlo runner "
                         f"for this setup (use run_looped)")
    var = var or sample_variants(cfg, len(setup.follower_names))
    runner = hooks_for(setup.scenario["scheme"]).batched_runner
    return runner(setup, cfg, var, progress, record)


# --------------------------------------------------------------------------------------------
# looped execution (any scheme)
# --------------------------------------------------------------------------------------------

def variant_setup(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, var: Variants, i: int,
                  preset: str | None = None) -> tuple[Setup, bool]:
    """The Setup of run i (for :func:`run_offline`) and whether its controllers are wrapped
    (then run it with ``fast=False``)."""
    from sim_world.scenario import build_setup

    hooks = hooks_for(scenario["scheme"])
    vs = setup
    if hooks.variant_scenario is not None and cfg.active_fields() & hooks.own_fields():
        vs = build_setup(hooks.variant_scenario(scenario, setup, var, i), preset)
    if hooks.variant_setup is not None:
        vs = hooks.variant_setup(vs, var, i)
    noise_on = cfg.noise_position_std > 0 or cfg.noise_yaw_std > 0
    delay = int(var.delay[i])
    if not noise_on and delay == 0:
        return vs, False
    nf, nr = len(vs.follower_names), len(vs.reference_names)
    noise = None
    if noise_on:
        scale = np.array([cfg.noise_position_std, cfg.noise_position_std, cfg.noise_yaw_std])
        noise = noise_generator(cfg.seed, int(var.ids[i])).standard_normal((vs.n_steps + 1, nf, nr + 1, 3))
        noise *= scale
    base = vs.make_controller
    index = {nm: j for j, nm in enumerate(vs.follower_names)}
    extra = {k: v for k, v in vs.extra.items() if k != "make_batch_controller"}
    return dataclasses.replace(vs, make_controller=lambda nm: MeasuredController(
        base(nm), index[nm], noise, delay, vs.t_start, vs.dt,
        noisy_references=vs.reference_source is None), extra=extra), True


def run_looped(scenario: dict[str, Any], setup: Setup, cfg: MCConfig,
               var: Variants | None = None, preset: str | None = None,
               progress: Progress | None = None,
               keep_runs: bool = False) -> dict[str, Any]:
    """Run every variant with :func:`run_offline` one by one (any scheme).

    Args:
        scenario: the scenario mapping ``setup`` was built from (with any overrides applied).
        keep_runs: also return the :func:`run_offline` results (memory!).

    Returns:
        dict with ``per_run`` (metric arrays ``(N,)``) and, optionally, ``runs``.
    """
    var = var or sample_variants(cfg, len(setup.follower_names))
    true_error = hooks_for(scenario["scheme"]).true_error
    rows, runs = [], []
    for i in range(var.n):
        vs, wrapped = variant_setup(scenario, setup, cfg, var, i, preset)
        run = run_offline(vs, fast=not wrapped)
        rows.append(run_metrics(run, cfg, true_error))
        if keep_runs:
            runs.append(run)
        if progress is not None:
            progress(1)
    per_run = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    out: dict[str, Any] = {"per_run": per_run}
    if keep_runs:
        out["runs"] = runs
    return out


# --------------------------------------------------------------------------------------------
# top level
# --------------------------------------------------------------------------------------------

def monte_carlo(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, loop: bool = False,
                preset: str | None = None, progress: Progress | None = None,
                on_start: Callable[[str, int, str], None] | None = None,
                client: Any = None, chunks: int | None = None,
                worker_memory: float | None = None,
                on_plan: Callable[[MemoryEstimate, ChunkPlan], None] | None = None
                ) -> dict[str, Any]:
    """Run ``cfg.runs`` variants (batched when possible unless ``loop``) and summarize.

    The runs go in chunks sized to the memory (:func:`~sim_world.monte_carlo.memory.
    plan_chunks`: ``chunks``, default one per worker thread, more when a chunk would not fit
    a worker, ``worker_memory`` bytes each if given): in this process without ``client``
    (one after the other), with a :class:`distributed.Client` on its cluster
    (:func:`~sim_world.monte_carlo.cluster.run_on_cluster`). Same per-run numbers either way.
    ``on_plan(estimate, plan)`` is called once the chunks are known.

    ``on_start(mode, total, unit)`` is called before running with mode "batched" or "looped";
    ``progress(units)`` then counts up to ``total`` ``unit`` s: time steps of every chunk
    (batched, in this process) or runs (looped, or on a cluster: fractions of runs as the
    chunks advance).

    Returns:
        dict: ``mode``, ``notes``, ``variants`` (per-run draws), ``per_run``,
        ``distributions``, ``failures``, ``memory`` (the estimate) and ``plan`` (the chunks).

    Raises:
        MCConfigError: an explicitly set randomization the scheme does not apply.
        MemoryRefused: the per-run results do not fit in this process, or a chunk of the
            asked ``chunks`` (or one run) does not fit a worker.
        ClusterError: a chunk failed on the cluster.
    """
    notes = check_support(scenario["scheme"], cfg)
    batched = can_batch(setup) and not loop
    mode = "batched" if batched else "looped"
    est = estimate_memory(setup, cfg, batched)
    check_results_fit(est)
    if client is not None:
        from sim_world.monte_carlo.cluster import cluster_budget, run_on_cluster

        plan = plan_chunks(est, cluster_budget(client, worker_memory, est.result_bytes),
                           sum(client.nthreads().values()), chunks)
        if on_plan is not None:
            on_plan(est, plan)
        if on_start is not None:
            on_start(mode, cfg.runs, "run")
        per_run, var = run_on_cluster(client, scenario, setup, cfg, batched, plan, preset,
                                      _runs_done(progress, cfg.runs))
    else:
        plan = plan_chunks(est, process_budget(worker_memory, est.result_bytes), 1, chunks)
        if on_plan is not None:
            on_plan(est, plan)
        if on_start is not None:
            on_start(mode, plan.n_chunks * (setup.n_steps + 1) if batched else cfg.runs,
                     "step" if batched else "run")
        per_run, var = _run_in_process(scenario, setup, cfg, batched, plan, preset, progress)
    return {"mode": mode, "notes": notes, "variants": var,
            "per_run": per_run, "distributions": distributions(per_run),
            "failures": failure_summary(per_run), "memory": est, "plan": plan}


def process_budget(memory: float | None = None, reserve: float = 0.0) -> float:
    """Bytes a chunk may take in this process: :func:`~sim_world.monte_carlo.memory.
    chunk_budget` of ``memory`` (default: what this process holds plus what is available) and
    of what it holds now plus ``reserve`` bytes (the per-run results it will hold)."""
    import psutil

    rss = float(psutil.Process().memory_info().rss)
    return chunk_budget(memory or rss + available_memory(), rss + reserve)


def _run_in_process(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, batched: bool,
                    plan: ChunkPlan, preset: str | None, progress: Progress | None
                    ) -> tuple[dict[str, np.ndarray], Variants]:
    """The chunks of ``plan`` one after the other in this process."""
    parts = []
    for first, count in plan.spans():
        var = sample_variants(cfg, len(setup.follower_names), runs=count, first=first)
        if batched:
            per_run = run_batched(setup, cfg, var, progress)["per_run"]
        else:
            per_run = run_looped(scenario, setup, cfg, var, preset, progress)["per_run"]
        parts.append((per_run, var))
    if len(parts) == 1:
        return parts[0]
    return ({k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]},
            Variants.concatenate([p[1] for p in parts]))


def _runs_done(progress: Progress | None, n: int) -> Callable[[float], None] | None:
    """A cluster's fraction done as ``progress`` increments in runs."""
    if progress is None:
        return None
    last = [0.0]

    def update(frac: float) -> None:
        step = frac * n - last[0]
        if step > 0:
            last[0] += step
            progress(step)
    return update

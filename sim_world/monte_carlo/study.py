"""A Monte-Carlo study of a scenario: ``cfg.runs`` variants run and summarised (the top of
:mod:`sim_world.monte_carlo`, what ``formation-mc`` calls)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from sim_world.monte_carlo.cluster import cluster_budget, run_on_cluster
from sim_world.monte_carlo.config import MCConfig
from sim_world.monte_carlo.hooks import Progress
from sim_world.monte_carlo.memory import (
    ChunkPlan,
    MemoryEstimate,
    available_memory,
    check_results_fit,
    chunk_budget,
    plan_chunks,
)
from sim_world.monte_carlo.metrics import distributions, failure_counts
from sim_world.monte_carlo.runner import can_batch, check_support, estimate_memory, run_batched, run_looped
from sim_world.monte_carlo.variants import Variants, sample_variants
from sim_world.setup import Setup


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
            "failures": failure_counts(per_run), "memory": est, "plan": plan}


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

"""A Monte-Carlo study of a scenario: ``cfg.runs`` variants run and summarised (the top of
:mod:`sim_world.monte_carlo`, what ``formation-mc`` calls)."""

from __future__ import annotations

from typing import Any, Callable

from sim_world.monte_carlo.cluster import run_on_cluster
from sim_world.monte_carlo.config import MCConfig
from sim_world.monte_carlo.hooks import Progress
from sim_world.monte_carlo.metrics import distributions, failure_counts
from sim_world.monte_carlo.runner import can_batch, check_support, run_batched, run_looped
from sim_world.monte_carlo.variants import sample_variants
from sim_world.setup import Setup


def monte_carlo(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, loop: bool = False,
                preset: str | None = None, progress: Progress | None = None,
                on_start: Callable[[str, int, str], None] | None = None,
                client: Any = None, chunks: int | None = None) -> dict[str, Any]:
    """Run ``cfg.runs`` variants (batched when possible unless ``loop``) and summarize.

    In this process without ``client``; with a :class:`distributed.Client`, in chunks of runs
    on its cluster (:func:`~sim_world.monte_carlo.cluster.run_on_cluster`; ``chunks`` default:
    one per worker thread). Same per-run numbers either way.

    ``on_start(mode, total, unit)`` is called before running with mode "batched" or "looped";
    ``progress(units)`` then counts up to ``total`` ``unit`` s: time steps (batched, in this
    process) or runs (looped, or on a cluster: fractions of runs as the chunks advance).

    Returns:
        dict: ``mode``, ``notes``, ``variants`` (per-run draws), ``per_run``,
        ``distributions``, ``failures``.

    Raises:
        MCConfigError: an explicitly set randomization the scheme does not apply.
        ClusterError: a chunk failed on the cluster.
    """
    notes = check_support(scenario["scheme"], cfg)
    var = sample_variants(cfg, len(setup.follower_names))
    batched = can_batch(setup) and not loop
    mode = "batched" if batched else "looped"
    if client is not None:
        if on_start is not None:
            on_start(mode, var.n, "run")
        per_run = run_on_cluster(client, scenario, setup, cfg, var, batched, preset, chunks,
                                 _runs_done(progress, var.n))
    else:
        if on_start is not None:
            on_start(mode, setup.n_steps + 1 if batched else var.n, "step" if batched else "run")
        if batched:
            per_run = run_batched(setup, cfg, var, progress)["per_run"]
        else:
            per_run = run_looped(scenario, setup, cfg, var, preset, progress)["per_run"]
    return {"mode": mode, "notes": notes, "variants": var,
            "per_run": per_run, "distributions": distributions(per_run),
            "failures": failure_counts(per_run)}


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

"""Memory of a Monte-Carlo evaluation: estimated before it starts, chunks sized to fit.

A run in a chunk takes ``state + per_step * K`` bytes (K time steps): the scheme's
``MonteCarloHooks.batch_memory`` for its batched runner, a generic estimate for the looped
runner (one run at a time: only its metrics stay). A chunk of n runs takes n times that.
Chunks are sized so that one fits in :data:`CHUNK_SHARE` of a worker's memory limit minus
what the worker process holds already (interpreter, modules): Dask pauses a worker at 80 % of
its limit and restarts it at 95 %, so the estimate may be low by half before it matters. Local
workers without an explicit limit also keep to their share of the memory available now
(Dask's default limit divides the machine's whole memory, other processes' included).

What the caller keeps grows with the number of runs N: each run's metrics and draws
(:attr:`MemoryEstimate.result`). That part must fit in this process (:func:`check_results_fit`,
:data:`RESULT_SHARE` of the available memory); a request that does not fit is refused with the
estimate before anything starts (:class:`MemoryRefused`). So any N that fits here runs chunk by
chunk, each chunk in bounded memory on its worker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim_world.monte_carlo.config import MCConfig
from sim_world.monte_carlo.hooks import MonteCarloHooks
from sim_world.monte_carlo.variants import Variants

CHUNK_SHARE = 0.6
"""Share of a worker's memory limit one chunk may take (Dask's default "target" fraction)."""
RESULT_SHARE = 0.5
"""Share of this process's available memory the per-run results may take."""
METRIC_BYTES = 7 * 8 + 3
"""Bytes of one run's metrics (seven float64, three bool; :func:`~sim_world.monte_carlo.
metrics.finish_metrics`)."""
LOOPED_RUN_BYTES = 2048
"""Bytes one run of the looped runner keeps until its chunk ends (a row of Python floats)."""
LOOPED_STEP_BYTES = 400
"""Bytes per time step and vehicle of the one :func:`~sim_world.offline.run_offline` result a
looped chunk holds at a time (poses, twists, commands, statuses)."""


class MemoryRefused(ValueError):
    """The runs do not fit: the message gives the estimate and what would fit."""


def array_bytes(obj: Any) -> int:
    """Bytes of the numpy arrays among an object's attributes (a batch's state)."""
    return int(sum(v.nbytes for v in vars(obj).values() if isinstance(v, np.ndarray)))


@dataclass(frozen=True)
class MemoryEstimate:
    """What ``runs`` runs of K = ``n_steps`` time steps need (bytes).

    Attributes:
        state: per run in a chunk, whatever K (controller rows, noise, temporaries).
        per_step: per run and kept time step in a chunk (leader samples, error series).
        fixed: per chunk, whatever its runs (the looped runner's one run at a time).
        result: per run kept by the caller (metrics, draws; twice while they are joined).
    """

    runs: int
    n_steps: int
    state: float
    per_step: float
    fixed: float
    result: float

    @property
    def per_run(self) -> float:
        """Bytes one run takes in a chunk."""
        return self.state + self.per_step * self.n_steps

    def chunk_bytes(self, runs: int) -> float:
        """Bytes a chunk of ``runs`` runs takes on its worker."""
        return self.fixed + runs * self.per_run

    def runs_fitting(self, budget: float) -> int:
        """Most runs of one chunk within ``budget`` bytes (0: not even one)."""
        return max(0, int((budget - self.fixed) // self.per_run))

    @property
    def result_bytes(self) -> float:
        """Bytes the caller keeps for all runs."""
        return self.runs * self.result

    def describe(self) -> str:
        """``41.2 kiB per run in a chunk (39.0 kiB + 8 B x 281 time steps)``."""
        return (f"{size(self.per_run)} per run in a chunk ({size(self.state)} + "
                f"{size(self.per_step)} x {self.n_steps} time steps)")


@dataclass(frozen=True)
class ChunkPlan:
    """``runs`` runs in ``n_chunks`` contiguous chunks of nearly equal size, each within
    ``budget`` bytes of a worker's memory."""

    runs: int
    n_chunks: int
    budget: float

    @property
    def chunk_runs(self) -> int:
        """Runs of the largest chunk."""
        return -(-self.runs // self.n_chunks)

    def spans(self) -> list[tuple[int, int]]:
        """``(first run, runs)`` of each chunk, in run order (as :func:`numpy.array_split`)."""
        base, extra = divmod(self.runs, self.n_chunks)
        out, first = [], 0
        for j in range(self.n_chunks):
            count = base + (j < extra)
            out.append((first, count))
            first += count
        return out


def estimate_with(hooks: MonteCarloHooks, setup: Any, cfg: MCConfig,
                  batched: bool) -> MemoryEstimate:
    """The memory ``cfg.runs`` runs of ``setup`` need, batched (the scheme's ``hooks.
    batch_memory``) or looped; see the module docstring.
    (:func:`sim_world.monte_carlo.runner.estimate_memory` finds the scheme's hooks.)"""
    nf = len(setup.follower_names)
    n_k = setup.n_steps + 1
    result = 2 * (METRIC_BYTES + Variants.bytes_per_run(nf))
    if batched and hooks.batch_memory is not None:
        state, per_step = hooks.batch_memory(setup, cfg)
        return MemoryEstimate(cfg.runs, n_k, float(state), float(per_step), 0.0, result)
    if batched:      # a scheme without its own figure: its state and a pose per vehicle-step
        per_step = 8 * 7 * len(setup.world_vehicles)
        return MemoryEstimate(cfg.runs, n_k, 16384.0 * nf, float(per_step), 0.0, result)
    fixed = LOOPED_STEP_BYTES * n_k * len(setup.world_vehicles)
    return MemoryEstimate(cfg.runs, n_k, float(LOOPED_RUN_BYTES), 0.0, float(fixed), result)


def available_memory() -> float:
    """Bytes of memory available on this machine now (psutil)."""
    import psutil
    return float(psutil.virtual_memory().available)


def check_results_fit(est: MemoryEstimate, extra_per_run: float = 0.0,
                      available: float | None = None) -> None:
    """Refuse runs whose per-run results (plus ``extra_per_run`` bytes each, e.g. a report)
    would not fit in :data:`RESULT_SHARE` of this process's available memory.

    Raises:
        MemoryRefused: with the estimate and the largest number of runs that fits.
    """
    free = available_memory() if available is None else available
    per_run = est.result + extra_per_run
    need = est.runs * per_run
    if need <= RESULT_SHARE * free:
        return
    most = int(RESULT_SHARE * free // per_run)
    raise MemoryRefused(f"{est.runs} runs need about {size(need)} in this process for their "
                        f"per-run results ({size(per_run)} per run); {size(free)} available "
                        f"here: at most {most} runs")


def chunk_budget(limit: float, in_use: float) -> float:
    """Bytes a chunk may take in a worker whose memory limit is ``limit`` and that holds
    ``in_use`` bytes already: :data:`CHUNK_SHARE` of the limit, less what is in use."""
    return CHUNK_SHARE * float(limit) - float(in_use)


def plan_chunks(est: MemoryEstimate, budget: float, threads: int,
                chunks: int | None = None) -> ChunkPlan:
    """The chunks of ``est.runs`` runs: ``chunks`` (default one per worker thread), more when a
    chunk would not fit in ``budget`` bytes.

    Raises:
        MemoryRefused: not even one run fits, or the ``chunks`` asked for are too large.
    """
    fitting = est.runs_fitting(budget)
    if fitting < 1:
        raise MemoryRefused(f"one run needs about {size(est.chunk_bytes(1))} ({est.describe()})"
                            f", more than the {size(max(budget, 0.0))} a chunk may take on a "
                            "worker (--worker-memory)")
    wanted = max(1, min(int(chunks or threads), est.runs))
    needed = math.ceil(est.runs / fitting)
    if chunks is not None and needed > wanted:
        raise MemoryRefused(f"--chunks {chunks}: a chunk of {-(-est.runs // wanted)} runs needs "
                            f"about {size(est.chunk_bytes(-(-est.runs // wanted)))}, more than "
                            f"the {size(budget)} a chunk may take on a worker: use at least "
                            f"{needed} chunks, or leave --chunks out")
    return ChunkPlan(est.runs, max(wanted, needed), budget)


def size(n: float) -> str:
    """Bytes as ``512 B``, ``41.2 kiB``, ``3.1 GiB``."""
    n = float(n)
    for unit in ("B", "kiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"

"""Monte-Carlo runs on a Dask cluster (``dask.distributed``): chunks of runs as futures.

* :func:`local_cluster`: a :class:`distributed.LocalCluster` on this machine (worker
  processes, one thread each), bound to loopback only (127.0.0.1; no dashboard); its workers
  are forked from a forkserver in a process group of its own, so a Ctrl-C reaches this process
  only, and :func:`abort_local_workers` stops them all at once.
* :func:`connect`: a client of an existing scheduler (``tcp://host:8786``), with one-line
  errors (:class:`ClusterError`) for an unreachable address or a scheduler without workers.
* :func:`run_on_cluster`: the runs in the contiguous chunks of a
  :class:`~sim_world.monte_carlo.memory.ChunkPlan` (chunks sized to the workers' memory, see
  :func:`cluster_budget`), at most two chunks per worker thread submitted at a time, gathered
  with :func:`distributed.as_completed`. Each task draws its own runs' variants and reports its
  progress (time steps or runs done) as a worker event on a topic of its own, so a bar moves
  while the chunks run.

Same numbers whatever the chunking: run i draws from ``(seed, i)`` (its variant) and
``(seed, i, 1)`` (its sensor noise), see :mod:`sim_world.monte_carlo.variants`, and the
per-run arithmetic of the batched runner does not depend on the other runs of the batch.
The workers need this package installed (same version); the built
:class:`~sim_world.setup.Setup` goes to them once (scattered), so the scenario files need
not be there.
"""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import threading
import time
import uuid
from typing import Any, Callable

import numpy as np

from sim_world.monte_carlo.config import MCConfig
from sim_world.monte_carlo.memory import CHUNK_SHARE, ChunkPlan, available_memory, chunk_budget
from sim_world.monte_carlo.runner import run_batched, run_looped
from sim_world.monte_carlo.variants import Variants, sample_variants
from sim_world.monte_carlo.worker_group import FORKSERVER_ENV
from sim_world.setup import Setup

LOOPBACK = "127.0.0.1"
EVENT_INTERVAL = 0.25
"""Seconds between two progress events of a task."""

WORKER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.multiprocessing-method": "forkserver",
}
"""Dask settings of the local workers (see :func:`local_cluster`)."""
FORKSERVER_PRELOAD = ("sim_world.monte_carlo.worker_group", "distributed", "sim_world.monte_carlo")
"""Modules the local workers' forkserver imports once (every worker is forked with them)."""
START_TIMEOUT = 120.0
"""Seconds the local workers may take to start."""
UNLIMITED_WORKER_MEMORY = 4 * 2**30
"""Bytes assumed for a worker without a memory limit (a scheduler's own workers)."""

ChunkProgress = Callable[[float], None]
"""Called with the fraction (0..1) of all units done (chunks weighted by their runs)."""


class ClusterError(RuntimeError):
    """The cluster cannot be used (unreachable scheduler, no workers, a failed task): one line."""


def local_cluster(workers: int, memory_limit: str | float = "auto") -> Any:
    """A client of a new :class:`distributed.LocalCluster` of ``workers`` processes (one
    thread each, ``memory_limit`` bytes each, Dask's "auto": the machine's memory shared
    among them), listening on 127.0.0.1 only (scheduler, nanny and worker ports; the
    scheduler's HTTP endpoints on a free loopback port; the dashboard needs bokeh, not
    installed), Dask's own logs at CRITICAL (what fails is reported as one line:
    :class:`ClusterError`; a worker's "Compute Failed" log would repeat it with a traceback).

    Dask defaults changed for these workers (:data:`WORKER_CONFIG`): glibc's
    ``MALLOC_TRIM_THRESHOLD_`` is not set (Dask sets it to hand memory back to the OS early; it
    also turns off glibc's adaptive mmap threshold, and the batched runner's large temporaries
    then page-fault afresh every step: up to 1.3 M faults and 25 % more CPU per chunk,
    measured); the statistical profiler (for the dashboard) is off and the event-loop tick,
    memory and system monitors run every 1, 1 and 5 s instead of 20 ms, 100 ms and 0.5 s
    (each wake-up takes the GIL from the chunk; about 7 % less CPU per chunk, measured); the
    workers are forked from a forkserver (:func:`_start_forkserver`) in a process group of its
    own: a Ctrl-C, which the terminal sends to its foreground group, interrupts this process
    only, at any moment (while the workers start too), and :func:`abort_local_workers` stops
    them at once. ``client.close()`` leaves the cluster running: close both
    (:func:`close_client`).

    Raises:
        ClusterError: the workers did not start within :data:`START_TIMEOUT` s.
    """
    import logging

    import dask
    from distributed import Client, LocalCluster

    with dask.config.set(WORKER_CONFIG):
        _start_forkserver()
        cluster = LocalCluster(n_workers=0, threads_per_worker=1, processes=True,
                               host=LOOPBACK, dashboard_address=f"{LOOPBACK}:0",
                               silence_logs=logging.CRITICAL, memory_limit=memory_limit)
        client = Client(cluster, set_as_default=False)
        try:                      # the workers start while this thread waits (interruptible)
            cluster.scale(int(workers))
            client.wait_for_workers(int(workers), timeout=START_TIMEOUT)
        except (OSError, TimeoutError):
            abort_local_workers()
            raise ClusterError(f"the {workers} local Dask workers did not start within "
                               f"{START_TIMEOUT:g} s") from None
    return client


def _start_forkserver() -> None:
    """The forkserver of the local workers (:mod:`multiprocessing.forkserver`, Dask's
    ``forkserver`` method), started once per process with :data:`FORKSERVER_PRELOAD`: it moves
    into a process group of its own (:mod:`sim_world.monte_carlo.worker_group`), which the
    workers forked from it inherit. SIGINT is blocked in this thread while it is spawned: the
    forkserver and its workers inherit the mask (so none of them sees a Ctrl-C before it has
    left the foreground group), and a Ctrl-C of that moment is delivered here afterwards. Its
    resource tracker writes to /dev/null: its only words are about the workers' semaphores it
    removes after :func:`abort_local_workers`.
    """
    import multiprocessing.forkserver as forkserver
    from multiprocessing import resource_tracker

    from distributed.utils import get_mp_context

    get_mp_context().set_forkserver_preload(list(FORKSERVER_PRELOAD))
    devnull, saved = os.open(os.devnull, os.O_WRONLY), os.dup(2)
    os.dup2(devnull, 2)
    try:
        resource_tracker.ensure_running()    # (it unblocks SIGINT in this thread when done)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    os.environ[FORKSERVER_ENV] = str(os.getpid())
    try:
        forkserver.ensure_running()
    finally:
        os.environ.pop(FORKSERVER_ENV, None)
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def abort_local_workers(client: Any = None) -> None:
    """Stop every local worker of this process at once (SIGKILL to the forkserver's process
    group: the forkserver and all it forked) and remove the workers' directories of
    ``client``'s cluster. For an interrupted run that must end now; the cluster objects are
    not closed (exit the process)."""
    import multiprocessing.forkserver as forkserver

    dirs = []
    cluster = getattr(client, "cluster", None)
    for nanny in (getattr(cluster, "workers", None) or {}).values():
        process = getattr(nanny, "process", None)
        if getattr(process, "worker_dir", None):
            dirs.append(process.worker_dir)
    pid = forkserver._forkserver._forkserver_pid
    if pid:
        # its group (worker_group); none yet while it imports, before it forks anything
        for kill in (os.killpg, os.kill):
            try:
                kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)


def connect(address: str, timeout: float = 10.0) -> Any:
    """A client of the scheduler at ``address`` (e.g. ``tcp://host:8786``), with at least one
    worker, within ``timeout`` s.

    Raises:
        ClusterError: malformed or unreachable address, or no worker within ``timeout``.
    """
    from distributed import Client

    _check_address(address)
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, ValueError, TypeError) as err:
        raise ClusterError(f"cannot connect to scheduler {address!r}: "
                           f"{_one_line(err)}") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (OSError, TimeoutError):
        close_client(client)
        raise ClusterError(f"scheduler {address!r} has no worker (waited {timeout:g} s)"
                           ) from None
    return client


def _check_address(address: str) -> None:
    """A malformed address fails here, before a half-built Client would complain at exit."""
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, loc = parse_address(address)
        get_backend(scheme)
        if scheme in ("tcp", "tls"):
            parse_host_port(loc)
    except ValueError as err:
        raise ClusterError(f"bad scheduler address {address!r}: {_one_line(err)}") from None


def close_client(client: Any) -> None:
    """Close the client and, when it owns one (:func:`local_cluster`), its cluster."""
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def describe_client(client: Any) -> str:
    """``Dask LocalCluster, 2 workers`` or ``Dask scheduler tcp://..., 8 worker threads``."""
    threads = sum(client.nthreads().values())
    if getattr(client, "cluster", None) is not None:
        return f"Dask LocalCluster, {threads} workers"
    return f"Dask scheduler {client.scheduler.address}, {threads} worker threads"


def cluster_budget(client: Any, worker_memory: float | None = None,
                   reserve: float = 0.0) -> float:
    """Bytes one chunk may take on the cluster's tightest worker
    (:func:`~sim_world.monte_carlo.memory.chunk_budget` of its memory limit, or
    ``worker_memory``, and of what it holds now; a worker without a limit counts as
    :data:`UNLIMITED_WORKER_MEMORY`). The workers of a local cluster without
    ``worker_memory`` also share what this machine has available now, less ``reserve`` bytes
    (the per-run results this process will hold): Dask's limit is the machine's whole memory
    divided among them, other processes' included."""
    workers = list(client.scheduler_info(n_workers=-1)["workers"].values())
    budget = min(chunk_budget(worker_memory or w.get("memory_limit") or UNLIMITED_WORKER_MEMORY,
                              (w.get("metrics") or {}).get("memory", 0)) for w in workers)
    if getattr(client, "cluster", None) is not None and worker_memory is None:
        share = CHUNK_SHARE * (available_memory() - reserve) / max(1, len(workers))
        budget = min(budget, share)
    return budget


def chunk_runs(n: int, chunks: int) -> list[np.ndarray]:
    """Run indices 0..n-1 in ``chunks`` contiguous, nearly equal parts (none empty)."""
    return [c for c in np.array_split(np.arange(n), max(1, min(int(chunks), n))) if c.size]


def run_on_cluster(client: Any, scenario: dict[str, Any], setup: Setup, cfg: MCConfig,
                   batched: bool, plan: ChunkPlan, preset: str | None = None,
                   progress: ChunkProgress | None = None
                   ) -> tuple[dict[str, np.ndarray], Variants]:
    """The ``cfg.runs`` runs in the chunks of ``plan`` on the cluster of ``client``: per-run
    metric arrays ``(N,)`` in run order and the runs' variants, equal to one in-process batch
    (or loop). At most two chunks per worker thread are submitted at a time (each chunk's
    result is taken, and released on the cluster, as it completes).

    Args:
        batched: step each chunk with the scheme's batched runner (else one run at a time).
        progress: called with the fraction of the work done, from the worker events and
            (exactly) on each completed chunk.

    Raises:
        ClusterError: a task failed (its exception type and message, one line).
    """
    from distributed import as_completed

    spans = plan.spans()
    topic = f"formation-mc-{uuid.uuid4().hex}"
    meter = _Meter([count / plan.runs for _, count in spans], progress)
    if progress is not None:
        client.subscribe_topic(topic, meter.event)
    shared = client.scatter([scenario, setup], broadcast=True)
    futures: dict[Any, int] = {}

    def submit(j: int) -> Any:
        first, count = spans[j]
        fut = client.submit(run_span, *shared, cfg, first, count, batched, preset, (topic, j),
                            pure=False, key=f"formation-mc-chunk-{j}-{topic}")
        futures[fut] = j
        return fut

    pending = iter(range(len(spans)))
    window = 2 * max(1, sum(client.nthreads().values()))
    results: dict[int, tuple[dict[str, np.ndarray], Variants]] = {}
    try:
        done = as_completed([submit(j) for j in itertools.islice(pending, window)],
                            loop=client.loop)
        for fut in done:
            j = futures.pop(fut)
            if fut.status != "finished":
                raise ClusterError(chunk_failure(j, spans[j][1], fut.exception()))
            results[j] = fut.result()
            fut.release()
            meter.done(j)
            nxt = next(pending, None)
            if nxt is not None:
                done.add(submit(nxt))
    finally:
        if progress is not None:
            client.unsubscribe_topic(topic)
        client.cancel(list(futures) + list(shared))
    parts = [results[j] for j in range(len(spans))]
    per_run = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
    return per_run, Variants.concatenate([p[1] for p in parts])


def chunk_failure(chunk: int, runs: int, err: BaseException) -> str:
    """One line on a failed chunk (out of memory: what to change)."""
    text = f"Monte-Carlo chunk {chunk} ({runs} runs) failed: {type(err).__name__}: {_one_line(err)}"
    if isinstance(err, MemoryError) or type(err).__name__ == "KilledWorker":
        text += ("; the chunk did not fit its worker's memory (other processes need memory "
                 "too?): give a smaller --worker-memory for smaller chunks")
    return text


def run_span(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, first: int, count: int,
             batched: bool, preset: str | None, report: tuple[str, int] | None = None
             ) -> tuple[dict[str, np.ndarray], Variants]:
    """Runs ``first .. first + count - 1``: their variants drawn here and :func:`run_chunk`'s
    per-run metrics (the task a worker runs)."""
    var = sample_variants(cfg, len(setup.follower_names), runs=count, first=first)
    return run_chunk(scenario, setup, cfg, var, batched, preset, report), var


def run_chunk(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, var: Variants,
              batched: bool, preset: str | None,
              report: tuple[str, int] | None = None) -> dict[str, np.ndarray]:
    """One chunk's per-run metrics (the task a worker runs; in-process too).

    ``report = (topic, chunk)``: progress events ``(chunk, fraction done)`` on the worker's
    event log, at most every :data:`EVENT_INTERVAL` s (none outside a Dask worker).
    """
    total = setup.n_steps + 1 if batched else var.n
    tick = _event_sender(report, total)
    if batched:
        return run_batched(setup, cfg, var, tick)["per_run"]
    return run_looped(scenario, setup, cfg, var, preset, tick)["per_run"]


def _event_sender(report: tuple[str, int] | None, total: int) -> Callable[[int], None] | None:
    if report is None:
        return None
    try:
        from distributed import get_worker
        worker = get_worker()
    except ValueError:   # not in a worker
        return None
    topic, chunk = report
    state = {"done": 0, "sent": time.monotonic()}

    def tick(k: int) -> None:
        state["done"] += k
        now = time.monotonic()
        if now - state["sent"] >= EVENT_INTERVAL:
            state["sent"] = now
            worker.log_event(topic, (chunk, state["done"] / total))
    return tick


class _Meter:
    """Fraction of the work done from per-chunk fractions (events and completed chunks)."""

    def __init__(self, weights: list[float], progress: ChunkProgress | None) -> None:
        self.weights, self.progress = weights, progress
        self.frac = [0.0] * len(weights)
        self.lock = threading.Lock()

    def event(self, event: tuple[float, Any]) -> None:
        chunk, frac = event[1]
        self._set(int(chunk), float(frac))

    def done(self, chunk: int) -> None:
        self._set(chunk, 1.0)

    def _set(self, chunk: int, frac: float) -> None:
        with self.lock:   # events come on Dask's event-loop thread, completions on this one
            self.frac[chunk] = max(self.frac[chunk], min(frac, 1.0))
            if self.progress is not None:
                self.progress(sum(w * f for w, f in zip(self.weights, self.frac)))


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__

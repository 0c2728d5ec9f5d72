"""Monte-Carlo runs on a Dask cluster (``dask.distributed``): chunks of runs as futures.

* :func:`local_cluster`: a :class:`distributed.LocalCluster` on this machine (worker
  processes, one thread each), bound to loopback only (127.0.0.1; no dashboard).
* :func:`connect`: a client of an existing scheduler (``tcp://host:8786``), with one-line
  errors (:class:`ClusterError`) for an unreachable address or a scheduler without workers.
* :func:`run_on_cluster`: splits the runs into a few large contiguous chunks (default one per
  worker thread: the batched runner steps a whole chunk as one numpy batch, so larger chunks
  are cheaper per run), submits one task per chunk and gathers them with
  :func:`distributed.as_completed`. Each task reports its progress (time steps or runs done)
  as a worker event on a topic of its own, so a bar moves while the chunks run.

Same numbers whatever the chunking: run i draws from ``(seed, i)`` (its variant) and
``(seed, i, 1)`` (its sensor noise), see :mod:`sim_world.monte_carlo.variants`, and the
per-run arithmetic of the batched runner does not depend on the other runs of the batch.
The workers need this package installed (same version); the tasks carry the built
:class:`~sim_world.setup.Setup` (cloudpickle), so the scenario files need not be there.
"""

from __future__ import annotations

import signal
import threading
import time
import uuid
from typing import Any, Callable

import numpy as np

from sim_world.monte_carlo.config import MCConfig
from sim_world.monte_carlo.runner import run_batched, run_looped
from sim_world.monte_carlo.variants import Variants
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
}
"""Dask settings of the local workers (see :func:`local_cluster`)."""

ChunkProgress = Callable[[float], None]
"""Called with the fraction (0..1) of all units done (chunks weighted by their runs)."""


class ClusterError(RuntimeError):
    """The cluster cannot be used (unreachable scheduler, no workers, a failed task): one line."""


def local_cluster(workers: int) -> Any:
    """A client of a new :class:`distributed.LocalCluster` of ``workers`` processes (one
    thread each), listening on 127.0.0.1 only (scheduler, nanny and worker ports; the
    scheduler's HTTP endpoints on a free loopback port; the dashboard needs bokeh, not
    installed), Dask's own logs at ERROR.

    Dask defaults changed for these workers (:data:`WORKER_CONFIG`): glibc's
    ``MALLOC_TRIM_THRESHOLD_`` is not set (Dask sets it to hand memory back to the OS early; it
    also turns off glibc's adaptive mmap threshold, and the batched runner's large temporaries
    then page-fault afresh every step: up to 1.3 M faults and 25 % more CPU per chunk,
    measured); the statistical profiler (for the dashboard) is off and the event-loop tick,
    memory and system monitors run every 1, 1 and 5 s instead of 20 ms, 100 ms and 0.5 s
    (each wake-up takes the GIL from the chunk; about 7 % less CPU per chunk, measured). The
    workers ignore SIGINT: Ctrl-C interrupts this process only, which closes the cluster; one
    pressed while the cluster starts (1-3 s) is lost. ``client.close()`` leaves the cluster
    running: close both (:func:`close_client`).
    """
    import logging

    import dask
    from distributed import Client, LocalCluster

    # SIGINT ignored while the cluster starts: the worker processes spawned now inherit that
    # (Python then installs no handler of its own), so a Ctrl-C, which the terminal sends to
    # the whole process group, interrupts this process only, which closes the cluster.
    # (Blocking SIGINT instead would not lose a Ctrl-C of these 1-3 s, but the threads that
    # spawn the workers do not inherit the mask.)
    main = threading.current_thread() is threading.main_thread()
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        with dask.config.set(WORKER_CONFIG):
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1,
                                   processes=True, host=LOOPBACK,
                                   dashboard_address=f"{LOOPBACK}:0",
                                   silence_logs=logging.ERROR)
    finally:
        if main:
            signal.signal(signal.SIGINT, handler)
    client = Client(cluster, set_as_default=False)
    return client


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


def chunk_runs(n: int, chunks: int) -> list[np.ndarray]:
    """Run indices 0..n-1 in ``chunks`` contiguous, nearly equal parts (none empty)."""
    return [c for c in np.array_split(np.arange(n), max(1, min(int(chunks), n))) if c.size]


def run_on_cluster(client: Any, scenario: dict[str, Any], setup: Setup, cfg: MCConfig,
                   var: Variants, batched: bool, preset: str | None = None,
                   chunks: int | None = None,
                   progress: ChunkProgress | None = None) -> dict[str, np.ndarray]:
    """The runs of ``var`` in chunks on the cluster of ``client``; per-run metric arrays
    ``(N,)`` in run order, equal to one in-process batch (or loop).

    Args:
        batched: step each chunk with the scheme's batched runner (else one run at a time).
        chunks: number of chunks (default: the cluster's worker threads).
        progress: called with the fraction of the work done, from the worker events and
            (exactly) on each completed chunk.

    Raises:
        ClusterError: a task failed (its exception type and message).
    """
    from distributed import as_completed

    n_chunks = chunks or max(1, sum(client.nthreads().values()))
    parts = chunk_runs(var.n, n_chunks)
    topic = f"formation-mc-{uuid.uuid4().hex}"
    meter = _Meter([len(p) / var.n for p in parts], progress)
    if progress is not None:
        client.subscribe_topic(topic, meter.event)
    futures = {client.submit(run_chunk, scenario, setup, cfg, var.subset(sel), batched, preset,
                             (topic, j), pure=False, key=f"formation-mc-chunk-{j}-{topic}"): j
               for j, sel in enumerate(parts)}
    results: dict[int, dict[str, np.ndarray]] = {}
    try:
        for fut in as_completed(futures, loop=client.loop):
            j = futures[fut]
            if fut.status != "finished":
                err = fut.exception()
                raise ClusterError(f"Monte-Carlo chunk {j} failed on the cluster: "
                                   f"{type(err).__name__}: {_one_line(err)}")
            results[j] = fut.result()
            meter.done(j)
    finally:
        if progress is not None:
            client.unsubscribe_topic(topic)
        client.cancel(list(futures))
    return {k: np.concatenate([results[j][k] for j in range(len(parts))])
            for k in results[0]}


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

"""Benchmark of the Monte-Carlo evaluation: N runs of the V-shape, in process vs on Dask.

Batched: the scheme's batched runner (for the V-shape one NNAdaptiveBatch of N x 3 rows, all
runs of a chunk stepped together), with the default randomization of
:class:`~sim_world.monte_carlo.MCConfig` (so the leader is re-simulated per run), timed

* in process (``formation-mc --workers 0``: one batch of N runs), and
* on a Dask LocalCluster of W worker processes (``formation-mc --workers W``: W chunks of N / W
  runs); the time includes starting and closing the cluster (as formation-mc does), the
  time of the runs alone is printed beside it.

The engines are timed interleaved (A B C A B C ...; other processes load the machine), medians
printed with the CPU time used (this process and the workers: the cost per run, less
sensitive to the load than the wall time), and every engine's metrics are checked equal to the
first's. Looped: the *same* runs one
by one through ``run_offline`` (:func:`run_looped`); only the first ``--loop-runs`` are run and
the time is extrapolated linearly to N (said so in the output), and their metrics are compared
with the batched ones.

    .venv/bin/python scripts/bench_mc.py [-n 1000] [--t-end 10] [--workers 0 1 2] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_world import monte_carlo as mc
from sim_world.monte_carlo import cluster, runner, study
from sim_world.scenario import build_setup, load_scenario


def cpu_seconds() -> float:
    """CPU time (user + system) of this process and its ended children, s."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def own_cpu() -> float:
    """CPU time (user + system) of the calling process, s (run on each worker)."""
    t = resource.getrusage(resource.RUSAGE_SELF)
    return t.ru_utime + t.ru_stime


def timed(scenario: dict, setup, cfg: mc.MCConfig,
          workers: int) -> tuple[float, float, float, dict]:
    """(total s, runs-only s, CPU s, per-run metrics) of one batched evaluation on ``workers``
    (0: in process). CPU: this process and the workers' own (forked from the forkserver, they
    are not this process's children: each reports its CPU time before the cluster closes)."""
    c0 = cpu_seconds()
    t0 = time.perf_counter()
    client = cluster.local_cluster(workers) if workers > 0 else None
    worker_cpu = 0.0
    try:
        t1 = time.perf_counter()
        res = study.monte_carlo(scenario, setup, cfg, client=client)
        t2 = time.perf_counter()
        if client is not None:
            worker_cpu = sum(client.run(own_cpu).values())
    finally:
        if client is not None:
            cluster.close_client(client)
    return time.perf_counter() - t0, t2 - t1, cpu_seconds() - c0 + worker_cpu, res["per_run"]


def _label(workers: int) -> str:
    return "in process" if workers == 0 else f"LocalCluster, {workers} worker(s)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=1000, help="runs (default 1000)")
    ap.add_argument("--t-end", type=float, help="override the scenario's t_end (s)")
    ap.add_argument("--loop-runs", type=int, default=20,
                    help="looped runs measured (default 20; 0: skip)")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2],
                    help="engines to time: 0 = in process, W = LocalCluster of W workers "
                    "(default 0 1 2)")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--scenario", default="v_shape")
    args = ap.parse_args(argv)

    scenario = load_scenario(args.scenario)
    if args.t_end is not None:
        scenario["t_end"] = float(args.t_end)
    setup = build_setup(scenario)
    cfg = mc.MCConfig(runs=args.n)
    var = mc.sample_variants(cfg, len(setup.follower_names))
    print(f"scenario {args.scenario}: {setup.n_steps + 1} steps of {setup.dt} s, "
          f"{len(setup.follower_names)} followers, N = {args.n} runs, default randomization "
          f"{cfg.as_dict()}")
    print(f"machine: {os.cpu_count()} cores, load average at start "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")

    totals: dict[int, list[float]] = {w: [] for w in args.workers}
    runs_only: dict[int, list[float]] = {w: [] for w in args.workers}
    cpus: dict[int, list[float]] = {w: [] for w in args.workers}
    first = None
    for r in range(args.repeat):
        for w in args.workers:
            total, only, cpu, per_run = timed(scenario, setup, cfg, w)
            totals[w].append(total)
            runs_only[w].append(only)
            cpus[w].append(cpu)
            first = first or per_run
            same = all(np.array_equal(first[k], per_run[k], equal_nan=True)
                       for k in mc.METRICS)
            print(f"round {r + 1}, {_label(w)}: {args.n / total:.1f} runs/s ({total:.1f} s; "
                  f"runs alone {only:.1f} s; CPU {cpu:.1f} s)"
                  f"{'' if same else '  METRICS DIFFER'}"
                  f"  (load {os.getloadavg()[0]:.2f})", flush=True)
    base = statistics.median(totals[args.workers[0]])
    for w in args.workers:
        med = statistics.median(totals[w])
        cpu = statistics.median(cpus[w])
        print(f"median {_label(w)}: {args.n / med:.1f} runs/s ({med:.1f} s, runs alone "
              f"{statistics.median(runs_only[w]):.1f} s; CPU {cpu:.1f} s = "
              f"{args.n / cpu:.1f} runs per CPU-s); rate x{base / med:.2f} of "
              f"{_label(args.workers[0])}")

    m = min(args.loop_runs, args.n)
    if m > 0:
        t0 = time.perf_counter()
        loop = runner.run_looped(scenario, setup, cfg, var.subset(np.arange(m)))
        per_run = (time.perf_counter() - t0) / m
        print(f"looped (run_offline one by one): {m} runs measured = {per_run:.2f} s/run -> "
              f"EXTRAPOLATED {args.n} runs: {per_run * args.n:.0f} s = {1 / per_run:.2f} runs/s")
        worst = 0.0
        for key in mc.METRICS:
            a, b = first[key][:m], loop["per_run"][key]
            both = np.isfinite(a) & np.isfinite(b)
            if not np.array_equal(np.isfinite(a), np.isfinite(b)):
                worst = np.inf
            elif both.any():
                worst = max(worst, float(np.max(np.abs(a[both] - b[both]) / (1 + np.abs(b[both])))))
        print(f"batched vs looped metrics on the {m} common runs: max relative difference "
              f"{worst:.1e}")
    fail = mc.failure_counts(first)
    print(f"failures in the {args.n} runs: {fail['failed']} ({100 * fail['rate']:.1f} %)")
    for key, s in mc.distributions(first).items():
        print(f"  {key:<18} median {s['median']:.4g}  p95 {s['p95']:.4g}  worst {s['worst']:.4g}"
              f"  n/a {s['n_nan']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

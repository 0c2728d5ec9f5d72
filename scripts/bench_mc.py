"""Benchmark of the Monte-Carlo evaluation: 1000 runs of the 25 s V-shape, batched vs looped.

Batched: :func:`sim_world.monte_carlo.run_batched` (the scheme's batched runner; for the V-shape
one NNAdaptiveBatch of 3000 rows, all runs stepped together), with the default randomization of
:class:`~sim_world.monte_carlo.MCConfig`
(so the leader is re-simulated per run). Looped: the *same* runs one by one through
``run_offline`` (:func:`run_looped`); only the first ``--loop-runs`` are run and the time is
extrapolated linearly to N (said so in the output), and their metrics are compared with the
batched ones.

    .venv/bin/python scripts/bench_mc.py [-n 1000] [--loop-runs 20] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_world import monte_carlo as mc
from sim_world.scenario import build_setup, load_scenario


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=1000, help="runs (default 1000)")
    ap.add_argument("--loop-runs", type=int, default=20, help="looped runs measured (default 20)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                    help="process counts of the batched path to time (default 1 2)")
    ap.add_argument("--scenario", default="v_shape")
    args = ap.parse_args(argv)

    scenario = load_scenario(args.scenario)
    setup = build_setup(scenario)
    cfg = mc.MCConfig(runs=args.n)
    var = mc.sample_variants(cfg, len(setup.follower_names))
    print(f"scenario {args.scenario}: {setup.n_steps + 1} steps of {setup.dt} s, "
          f"{len(setup.follower_names)} followers, N = {args.n} runs, default randomization "
          f"{cfg.as_dict()}")
    print(f"machine: {os.cpu_count()} cores, load average at start "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")

    batched = {}
    for w in args.workers:
        t0 = time.perf_counter()
        res = mc.run_batched_parallel(setup, cfg, var, workers=w)
        dt = time.perf_counter() - t0
        batched[w] = (dt, res)
        print(f"batched, {w} process(es): {args.n} runs in {dt:.1f} s = {args.n / dt:.1f} runs/s"
              f"  (load now {os.getloadavg()[0]:.2f})", flush=True)

    m = min(args.loop_runs, args.n)
    t0 = time.perf_counter()
    loop = mc.run_looped(scenario, setup, cfg, var.subset(np.arange(m)))
    dt_loop = time.perf_counter() - t0
    per_run = dt_loop / m
    print(f"looped (run_offline one by one): {m} runs measured in {dt_loop:.1f} s = "
          f"{per_run:.2f} s/run -> EXTRAPOLATED {args.n} runs: {per_run * args.n:.0f} s = "
          f"{1 / per_run:.2f} runs/s")
    best_w, (best_dt, res) = min(batched.items(), key=lambda kv: kv[1][0])
    print(f"speed-up batched ({best_w} proc.) vs looped: {per_run * args.n / best_dt:.0f}x; "
          f"target 1000 runs < 60 s: {'met' if best_dt * 1000 / args.n < 60 else 'NOT met'} "
          f"({best_dt * 1000 / args.n:.1f} s per 1000 runs)")
    worst = 0.0
    for key in mc.METRICS:
        a, b = res["per_run"][key][:m], loop["per_run"][key]
        both = np.isfinite(a) & np.isfinite(b)
        if not np.array_equal(np.isfinite(a), np.isfinite(b)):
            worst = np.inf
        elif both.any():
            worst = max(worst, float(np.max(np.abs(a[both] - b[both]) / (1 + np.abs(b[both])))))
    print(f"batched vs looped metrics on the {m} common runs: max relative difference {worst:.1e}")
    fail = mc.failure_summary(res["per_run"])
    print(f"failures in the {args.n} runs: {fail['failed']} ({100 * fail['rate']:.1f} %)")
    for key, s in mc.distributions(res["per_run"]).items():
        print(f"  {key:<18} median {s['median']:.4g}  p95 {s['p95']:.4g}  worst {s['worst']:.4g}"
              f"  n/a {s['n_nan']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

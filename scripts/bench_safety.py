#!/usr/bin/env python3
"""Benchmark of the collision-avoidance safety filter on random starts of hexagon_safe.

N seeded random starts (drawn as the scaled hexagon scenarios draw them, with a minimum initial
separation), run as one batch with the filter and once without; prints the distribution of the
minimum pair distance, the convergence time t(max error < 0.1 m) and its ratio filtered /
unfiltered per run, and the filter/solver time per step.

    python scripts/bench_safety.py [--runs 100] [--preset rigid_C] [--t-end 35] [--seed 1]
                                   [--min-separation 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_world.scenario import load_scenario
from sim_world.schemes.virtual_leader.builder import build_setup
from sim_world.schemes.virtual_leader.studies import random_start_states, simulate_random_starts


def _row(name: str, x: np.ndarray) -> str:
    x = np.asarray(x, float)
    fin = x[np.isfinite(x)]
    if not len(fin):
        return f"{name:<34} {'-':>9} {'-':>9} {'-':>9} {'-':>9}"
    return (f"{name:<34} {fin.min():9.3f} {np.median(fin):9.3f} {np.percentile(fin, 95):9.3f} "
            f"{fin.max():9.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--scenario", default="hexagon_safe")
    ap.add_argument("--preset", default="rigid_C")
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--t-end", type=float, default=35.0, help="simulated time per run (s)")
    ap.add_argument("--min-separation", type=float, default=5.0,
                    help="minimum initial distance between two vehicles (m)")
    ap.add_argument("--json", type=Path, help="write the per-run figures here")
    args = ap.parse_args(argv)

    setup = build_setup(load_scenario(args.scenario), args.preset)
    n_steps = int(round(args.t_end / setup.dt))
    x0 = random_start_states(args.runs, len(setup.follower_names), seed=args.seed,
                             min_separation=args.min_separation)
    off = simulate_random_starts(setup, x0, n_steps=n_steps, safety=False)
    on = simulate_random_starts(setup, x0, n_steps=n_steps, safety=True)
    ratio = on["t_settle"] / off["t_settle"]
    tim = on["timing"]
    print(f"{args.scenario}/{args.preset}: {args.runs} random starts (seed {args.seed}, min "
          f"initial separation {args.min_separation} m), {args.t_end} s each, "
          f"d_s = {setup.controller_params(setup.follower_names[0])['safety.distance']} m")
    print(f"{'':<34} {'min':>9} {'median':>9} {'p95':>9} {'max':>9}")
    print(_row("min pair distance, no filter (m)", off["min_pair_run"]))
    print(_row("min pair distance, filter (m)", on["min_pair_run"]))
    print(_row("t(<0.1 m), no filter (s)", off["t_settle"]))
    print(_row("t(<0.1 m), filter (s)", on["t_settle"]))
    print(_row("convergence time ratio", ratio))
    print(_row("filter active, share of veh.-steps", on["safety_active"].mean(0)))
    for d in (1.0, 2.0, 2.5):
        print(f"runs with a pair < {d} m: no filter {int((off['min_pair_run'] < d).sum())}, "
              f"filter {int((on['min_pair_run'] < d).sum())}")
    print(f"not settled: no filter {int(np.isnan(off['t_settle']).sum())}, filter "
          f"{int(np.isnan(on['t_settle']).sum())}; worst-case t ratio (max/max) "
          f"{np.nanmax(on['t_settle']) / np.nanmax(off['t_settle']):.3f}")
    vs = args.runs * len(setup.follower_names)
    print(f"filter: {tim['filter_s_per_step'] * 1e3:.3f} ms per batch step of {vs} vehicles "
          f"({tim['filter_s_per_step'] / vs * 1e6:.2f} us per vehicle-step); QP (Clarabel) "
          f"solves {tim['qp_solves']} ({tim['qp_s_per_solve'] * 1e6:.0f} us each, failures "
          f"{tim['qp_failures']}), closed form otherwise")
    print(f"wall: no filter {float(off['wall']):.1f} s, filter {float(on['wall']):.1f} s")
    if args.json:
        args.json.write_text(json.dumps({
            "min_pair_off": off["min_pair_run"].tolist(),
            "min_pair_on": on["min_pair_run"].tolist(),
            "t_settle_off": off["t_settle"].tolist(), "t_settle_on": on["t_settle"].tolist(),
            "timing": tim}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Offline timing of the virtual-leader scheme for N = 6, 24, 96 followers (scaling study).

Usage: python scripts/bench_virtual_leader.py [--t-end 60] [--sizes 6,24,96] [--per-vehicle]
       [--write-scenarios]

Prints, per N: wall time of the batched offline run (one batched controller step for all
followers per time step), time per step, per vehicle-step, and the convergence figures.
``--per-vehicle`` also times N separate controllers (what N ROS followers would run).
``--write-scenarios`` (re)writes sim_world/schemes/virtual_leader/scenarios/
hexagon_scaled_<N>.yaml for N != 6 (at 20 Hz; the timings printed here are at the generator's
100 Hz).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sim_world.scenario import build_setup
from sim_world.schemes.virtual_leader.studies import scaled_hexagon_scenario, simulate, spec_figures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=60.0, help="horizon (s)")
    ap.add_argument("--sizes", default="6,24,96", help="comma-separated follower counts")
    ap.add_argument("--per-vehicle", action="store_true", help="also time N single controllers")
    ap.add_argument("--write-scenarios", action="store_true", help="write the scaled YAML files")
    args = ap.parse_args(argv)
    print(f"{'N':>4} {'mode':>11} {'wall s':>8} {'ms/step':>8} {'us/veh-step':>11} "
          f"{'t<0.1m':>7} {'t<0.01m':>7} {'rate':>6} {'min pair m':>10} {'final e m':>9}")
    for n in (int(s) for s in args.sizes.split(",")):
        scen = ("hexagon" if n == 6 else scaled_hexagon_scenario(n))
        if n != 6 and args.write_scenarios:    # shipped at 20 Hz (real time over DDS, README)
            path = (ROOT / "sim_world" / "schemes" / "virtual_leader" / "scenarios"
                    / f"hexagon_scaled_{n}.yaml")
            shipped = scaled_hexagon_scenario(n, dt=0.05)
            shipped["description"] += (
                "; 20 Hz control (omega_n = 0.5 rad/s needs no more: offline, 100 Hz and 20 Hz "
                "reach 0.1 m at 18.82 / 18.85 s), so that the 24-vehicle formation runs in real "
                "time over DDS")
            path.write_text(yaml.safe_dump(shipped, sort_keys=False, width=100))
        setup = build_setup(scen, None, {"t_end": args.t_end})
        for batched in ([True, False] if args.per_vehicle else [True]):
            res = simulate(setup, batched=batched)
            s = spec_figures(res)
            k = setup.n_steps
            print(f"{n:>4} {'batched' if batched else 'per-vehicle':>11} {s['wall']:8.2f} "
                  f"{1e3 * s['wall'] / k:8.3f} {1e6 * s['wall'] / (k * n):11.1f} "
                  f"{s['t_0.1m']:7.2f} {s['t_0.01m']:7.2f} {s['rate']:6.3f} "
                  f"{s['min_pair']:10.3f} {s['final_error']:9.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

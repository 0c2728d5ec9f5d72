#!/usr/bin/env python3
"""Worst-follower position error of several recorded runs on one log-scale plot, with the
window figures of each (from the raw poses in the bags, as formation-eval computes them).

Usage:
    python scripts/compare_errors.py BAG [BAG ...] --out FILE.png [--label NAME ...]
        [--window T0 ...]

Each bag is a rosbag2 directory or a bare .mcap of any formation run; the label defaults to the
controller the statuses name (e.g. ``nn_adaptive/precise``). Prints, per run, the first time
below 0.1 m (t >= 0) and the max of the worst-follower |e| after each ``--window`` start
(default 10, 15, 21 s).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from formation_ctrl.evaluation import EvaluationError, evaluate, first_time_below


def worst_error(bag: str) -> tuple[str, np.ndarray, np.ndarray]:
    """(controller name, t (s), worst-follower |e_p| (m)) of a bag on its common stamps."""
    ev = evaluate(bag)
    fes = list(ev.followers.values())
    stamps = fes[0].stamps
    for fe in fes[1:]:
        stamps = np.intersect1d(stamps, fe.stamps, assume_unique=True)
    err = np.stack([fe.geometry["e_norm"][np.searchsorted(fe.stamps, stamps)] for fe in fes])
    name = fes[0].metrics.get("controller") or Path(bag).name
    return name, ev.run.time(stamps), err.max(axis=0)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bags", nargs="+", help="bag directories or .mcap files")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--label", action="append", default=[], help="legend label per bag")
    p.add_argument("--window", action="append", type=float, default=[],
                   help="print the max |e| for t > T (s); repeatable (default 10, 15, 21)")
    args = p.parse_args()
    windows = args.window or [10.0, 15.0, 21.0]
    try:
        runs = [worst_error(b) for b in args.bags]
    except EvaluationError as err:
        print(f"compare_errors: {err}", file=sys.stderr)
        return 2
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i, (name, t, worst) in enumerate(runs):
        label = args.label[i] if i < len(args.label) else name
        ax.semilogy(t, np.maximum(worst, 1e-6), lw=1.0, label=label)
        sel = t >= 0
        parts = [f"first < 0.1 m {first_time_below(t[sel], worst[sel], 0.1):.2f} s"]
        parts += [f"max t > {w:g} s {worst[t > w].max():.4g} m" for w in windows]
        print(f"{label}: " + ", ".join(parts))
    for level in (0.1, 0.01, 0.001):
        ax.axhline(level, color="0.6", lw=0.6, ls=":")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("worst-follower position error |e_p| (m)")
    ax.set_title("Position error relative to the commanded slot (raw poses of the bags)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"figure: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

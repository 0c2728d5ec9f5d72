#!/usr/bin/env python3
"""Benchmark: evaluation throughput vs a plain rosbags AnyReader loop over the same bag.

Usage: ``python scripts/bench_eval.py [BAG] [--repeat N]``. Without BAG a 25 s, four-vehicle
bag (leader + 3 followers, dt = 0.01 s, ~37.5k messages) is written to a temporary directory
(the V-shape offline simulation with ``--sim``, else the synthetic run of
``test/support/synthetic.py``). Prints, in one run:

* AnyReader raw loop (messages only) and AnyReader + deserialize of every message (msg/s);
* :func:`formation_ctrl.bag.read_bag` (mcap stream reader, raw CDR);
* :func:`formation_ctrl.evaluation.evaluate` + table (msg/s and seconds);
* the whole ``formation-eval BAG --no-plots --no-json`` command in a fresh process (s).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from formation_ctrl import bag as bagmod
from formation_ctrl.evaluation import evaluate, format_table

from support.synthetic import synthetic_run


def make_bag(directory: Path, sim: bool) -> Path:
    """A 25 s four-vehicle bag in ``directory``."""
    if sim:
        from sim_world.offline import run_offline
        from sim_world.scenario import build_setup
        setup = build_setup("v_shape")
        return bagmod.write_offline_bag(setup, run_offline(setup), directory / "v_shape")
    setup, result = synthetic_run(duration=25.0, dt=0.01, n_followers=3)
    return bagmod.write_offline_bag(setup, result, directory / "synthetic")


def best(fn, repeat: int) -> tuple[float, object]:
    """Best wall time (s) of ``repeat`` calls, and the last result."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def anyreader_loop(bag: Path, deserialize: bool) -> int:
    from rosbags.highlevel import AnyReader
    n = 0
    with AnyReader([bag], default_typestore=bagmod.typestore()) as reader:
        for conn, _, raw in reader.messages():
            if deserialize:
                reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bag", nargs="?", help="rosbag2 directory (default: write a 25 s bag)")
    p.add_argument("--repeat", type=int, default=3, help="repetitions, best time (default 3)")
    p.add_argument("--sim", action="store_true", help="generate the bag with the V-shape "
                   "offline simulation instead of the synthetic run")
    args = p.parse_args(argv)
    bagmod.typestore()
    with tempfile.TemporaryDirectory() as tmp:
        if args.bag:
            bag = Path(args.bag)
        else:
            t0 = time.perf_counter()
            bag = make_bag(Path(tmp), args.sim)
            print(f"wrote {bag.name}: {time.perf_counter() - t0:.2f} s")
        n = bagmod.read_bag(bag).n_messages
        print(f"bag {bag}: {n} messages")
        rows = []
        if bag.is_dir() and (bag / "metadata.yaml").is_file():
            t, _ = best(lambda: anyreader_loop(bag, False), args.repeat)
            rows.append(("rosbags AnyReader loop (raw)", t))
            t, _ = best(lambda: anyreader_loop(bag, True), args.repeat)
            rows.append(("rosbags AnyReader loop + deserialize", t))
        t, _ = best(lambda: bagmod.read_bag(bag), args.repeat)
        rows.append(("bag.read_bag (mcap stream reader)", t))
        t, text = best(lambda: format_table(evaluate(bag)), args.repeat)
        rows.append(("evaluate + table (decode + all metrics)", t))
        for name, secs in rows:
            print(f"  {name:<42} {secs:7.3f} s  {n / secs:>10,.0f} msg/s")
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "formation_ctrl.cli.evaluate", str(bag),
                               "--no-plots", "--no-json"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parents[1])
        wall = time.perf_counter() - t0
        print(f"  {'formation-eval --no-plots (fresh process)':<42} {wall:7.3f} s  "
              f"(exit {proc.returncode}; table printed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

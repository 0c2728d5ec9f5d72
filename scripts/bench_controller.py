#!/usr/bin/env python3
"""Benchmark of the NN adaptive controller (not a test): CPU time per step of follower f1 on
its run's poses and the real-time factor of offline V-shape runs, then the spec §15 metrics
of each preset.
Usage: python scripts/bench_controller.py [preset ...]"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from formation_ctrl.schemes.nn_leader_follower import SCHEME
from formation_ctrl.schemes.nn_leader_follower.controller import NNAdaptiveBatch
from sim_world.offline import run_offline
from sim_world.scenario import load_scenario
from sim_world.schemes.nn_leader_follower.builder import build_setup
from sim_world.schemes.nn_leader_follower.studies import spec_row


def step_time(preset: str, sc: dict, n: int = 3000) -> tuple[float, float, float]:
    """µs of CPU per step: wrapper (poses in, twist out) of f1 fed the poses of the preset's
    own offline run (the leader moving, the estimator at work), its status(), and the batch
    core per row on a still pose."""
    setup = build_setup(sc, preset)
    run = run_offline(setup, fast=True)
    poses, t = run["poses"], run["t"]
    ctrl = setup.make_controller("f1")
    tw = np.array([25.0, 0, 0, 0, 0, 0])
    kw = {"leader_twist": tw} if SCHEME.needs({"preset": preset}).leader_twist else {}
    m = min(n, len(t))
    t0 = time.process_time()
    for k in range(m):
        ctrl.step(float(t[k]), poses[k, 0:1], poses[k, 1], **kw)
    t1 = time.process_time()
    for _ in range(m):
        ctrl.status()
    t2 = time.process_time()
    b = NNAdaptiveBatch({"preset": preset}, batch=3)
    L, O = np.zeros((3, 3)), np.tile([-14.0, 0.5, 0.0], (3, 1))
    nu = np.tile([25.0, 0, 0], (3, 1))
    t3 = time.process_time()
    for k in range(n):
        b.step(0.01 * k, L, O, nu)
    t4 = time.process_time()
    return (t1 - t0) / m * 1e6, (t2 - t1) / m * 1e6, (t4 - t3) / n / 3 * 1e6


def main() -> None:
    presets = sys.argv[1:] or ["literal", "engineered", "precise", "true_delta", "no_nn"]
    sc = load_scenario("v_shape")
    print(f"{'preset':12s} {'step us':>8s} {'status us':>9s} {'batch3 us/row':>13s} "
          f"{'run s':>6s} {'RTF':>6s} {'fast s':>6s} {'RTF':>6s}")
    for preset in presets:
        ws, st, bs = step_time(preset, sc)
        setup = build_setup(sc, preset)
        sim_time = setup.n_steps * setup.dt
        run_offline(setup, fast=True)  # warm the leader cache
        t0 = time.perf_counter()
        run_offline(setup)
        t1 = time.perf_counter()
        run_offline(setup, fast=True)
        t2 = time.perf_counter()
        print(f"{preset:12s} {ws:8.1f} {st:9.1f} {bs:13.1f} {t1 - t0:6.2f} "
              f"{sim_time / (t1 - t0):6.1f} {t2 - t1:6.2f} {sim_time / (t2 - t1):6.1f}")
    print("RTF = simulated seconds per wall second (25.5 s, 3 followers, dt = 0.01 s)")
    keys = ["first<0.1", "first<0.01", "settle<0.1", "settle<0.01", "max_10", "max_ss",
            "ss_distance", "ss_bearing", "max_post", "speed_min", "speed_max", "rms_delta1",
            "rms_delta2"]
    print("\nV-shape metrics (spec §15 columns; times s, errors m / rad, RMS m/s / rad/s)")
    print(f"{'preset':12s} " + " ".join(f"{k:>11s}" for k in keys))
    for preset in presets:
        run = run_offline(build_setup(sc, preset), fast=True)
        m = spec_row(run)
        m["max_10"] = spec_row(run, t_ss=10.0)["max_ss"]   # t > 10 s
        print(f"{preset:12s} " + " ".join(f"{m[k]:11.4g}" for k in keys))


if __name__ == "__main__":
    main()

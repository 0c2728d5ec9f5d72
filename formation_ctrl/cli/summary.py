"""The short summary formation-run prints after a run, read back from the bag."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from formation_ctrl.commands import COMMAND_SUFFIXES


def summarise_bag(bag_path: Path, setup) -> int:
    """Print final/worst formation error per follower, misses and the bag path; 0 if complete."""
    from rosbags.highlevel import AnyReader

    from formation_ctrl.bagio import typestore
    counts: dict[str, int] = {}
    errors: dict[str, list[tuple[int, float]]] = {f: [] for f in setup.follower_names}
    summary = {}
    with AnyReader([bag_path], default_typestore=typestore()) as reader:
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic.endswith("/status"):
                msg = reader.deserialize(raw, conn.msgtype)
                errors.setdefault(msg.vehicle, []).append(
                    (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.position_error))
            elif conn.topic == "/formation/summary":
                summary = yaml.safe_load(reader.deserialize(raw, conn.msgtype).data)
    per_step = {t: c for t, c in counts.items() if not t.startswith("/formation/")}
    incomplete = {t: c for t, c in per_step.items() if c != setup.n_steps}
    if summary.get("mode") == "realtime":   # a real-time follower may skip a pose: not a defect
        incomplete = {t: c for t, c in incomplete.items() if not t.endswith(("/status",) + COMMAND_SUFFIXES)}
    print(f"run {bag_path.name}: {setup.scenario['name']} ({setup.scenario['scheme']}), "
          f"{setup.n_steps} steps of {setup.dt} s, mode {summary.get('mode', '?')}, "
          f"x{summary.get('real_time_factor', float('nan')):.1f} real time")
    print(f"{'follower':>8} {'final err (m)':>14} {'worst err (m)':>14} {'worst t>15 s':>13} {'misses':>7}")
    for f in setup.follower_names:
        series = sorted(errors.get(f, []))
        e = np.array([v for _, v in series]) if series else np.array([np.nan])
        t = setup.t_start + np.array([k for k, _ in series]) * 1e-9 if series else np.array([0.0])
        late = e[t > 15.0] if np.any(t > 15.0) else np.array([np.nan])
        misses = summary.get("misses", {}).get(f, "?")
        print(f"{f:>8} {e[-1]:14.4f} {np.nanmax(e):14.4f} {np.nanmax(late):13.4f} {misses:>7}")
    for f, periods in (summary.get("lost") or {}).items():
        spans = ", ".join(f"steps {a}-{b if b >= 0 else 'end'}" for a, b in periods)
        print(f"follower {f} was lost: {spans}")
    lat = summary.get("latency") or {}
    if lat:
        print(f"pose->command latency: median {lat['median_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms")
    print(f"bag: {bag_path}")
    if not summary:
        print("bag incomplete: no /formation/summary (the world did not finish)")
        return 1
    if incomplete:
        print("bag incomplete: " + ", ".join(f"{t} {c}/{setup.n_steps}" for t, c in incomplete.items()))
        return 1
    return 0

#!/usr/bin/env python3
"""Print the table of vehicle classes x regimes x schemes: each class scenario behind a
synthetic recording (sim_world.leader_recordings: the class's noise, jittered stamps, lowest
pose rate) of each regime, run offline (a lockstep DDS run gives the same numbers): p95 slot
error while the leader moves (>= 20 % of the class's top speed), minimum pair separation,
health trips, and the formation-run exit it corresponds to (0: no trip).

    .venv/bin/python scripts/class_regimes.py [--regimes start_from_rest,creep] [--scenarios ...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from formation_ctrl.vehicle_class import load_vehicle_class
from sim_world.leader_recordings import REGIMES, RecordingSpecError, make_recording, write_recording
from sim_world.offline import run_offline
from sim_world.recorded_leader import recording_overrides
from sim_world.scenario import build_setup, load_scenario

SCENARIOS = ("v_shape_diff_drive", "consensus_line_diff_drive", "v_shape_car", "line_boat")


def measure(scenario: str, regime: str, folder: Path, overrides: dict | None = None
            ) -> dict | None:
    """The figures of one scenario behind one regime of its class (None: the class cannot);
    ``overrides``: controller parameters over the scenario's."""
    sc = load_scenario(scenario)
    if overrides:
        ctrl = dict(sc.get("controller") or {})
        ctrl["overrides"] = {**(ctrl.get("overrides") or {}), **overrides}
        sc = {**sc, "controller": ctrl}
    cls = load_vehicle_class(sc["vehicle_class"])
    try:
        rec = make_recording(cls, regime, seed=1)
    except RecordingSpecError:
        return None
    bag = folder / f"{cls.name}_{regime}"
    if not bag.exists():                 # two scenarios of one class share its recordings
        write_recording(rec, bag)
    setup = build_setup(sc, None, recording_overrides(sc, bag, "/odom",
                                                      extrapolate=cls.max_extrapolation))
    out = run_offline(setup)
    t, err = out["t"], out["status.position_error"]
    moving = (np.abs(out["leader_velocity"][:, 0]) >= 0.2 * cls.max_speed) & (t >= 0)
    xy = out["planar"][:, :, :2]
    n = xy.shape[1]
    pair = min(np.min(np.hypot(*(xy[:, a] - xy[:, b]).T)) for a in range(n) for b in range(a))
    lead = out["vehicle_names"].index(setup.reference_names[0])
    far = max(np.max(np.hypot(*(xy[:, j] - xy[:, lead]).T)) for j in range(n) if j != lead)
    trips = int(np.max(out["status.fault_trips"][-1]))
    return {"p95": float(np.percentile(err[moving], 95)) if moving.any() else float("nan"),
            "min_pair": float(pair), "farthest": float(far), "trips": trips,
            "exit": 1 if trips else 0}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--regimes", default=",".join(r for r in REGIMES if r != "drive"))
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--set", action="append", default=[], metavar="NAME=YAML",
                        help="a controller parameter over the scenarios' (repeatable), e.g. "
                             "--set slot.kind=path")
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set {item!r}: expected NAME=VALUE")
        overrides[name] = yaml.safe_load(value)
    print("| scenario | regime | p95 moving (m) | min pair (m) | farthest from leader (m) | "
          "trips | exit |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for scenario in args.scenarios.split(","):
            for regime in args.regimes.split(","):
                m = measure(scenario, regime, Path(tmp), overrides)
                if m is None:
                    continue
                print(f"| {scenario} | {regime} | {m['p95']:.3f} | {m['min_pair']:.3f} | "
                      f"{m['farthest']:.2f} | {m['trips']} | {m['exit']} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

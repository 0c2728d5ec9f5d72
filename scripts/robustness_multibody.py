#!/usr/bin/env python3
"""Re-measure the robustness table of spec MULTIBODY_CONSTRAINT_FORMATION §9.3.

The underactuated multibody law runs on the nominal leader manoeuvre (scenario
``v_shape_multibody``), with perturbed follower plants (nonlinear tyres, ±20 % cornering
stiffness, steering lag), missing or estimated leader acceleration, and the steady-state
steering map. The table is printed as markdown, and the spec's prototype figures are shown for
comparison.

As in the spec, the plant perturbations use the leader's true velocity and acceleration
(``--feedforward truth``, the default). ``--feedforward estimate`` repeats them with the
follower's own Kalman estimate from the leader's pose stream.

Usage:
    python scripts/robustness_multibody.py [--feedforward truth|estimate] [--t-end 25]
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_world.offline import run_offline
from sim_world.scenario import build_setup, load_scenario
from sim_world.schemes.multibody.studies import spec_figures as summarize

NONLINEAR = {"tyre": "tanh"}
# label, plant changes, controller changes, variant, spec figures (t01, steady max/RMS, e(25))
ROWS = [
    ("nominal (linear plant)", {}, {}, "underactuated", "5.28 s, 1.8 mm / 0.31 mm, 1.2e-9 m"),
    ("plant with nonlinear tyres (atan slip, tanh saturation mu = 1, sin delta coupling)",
     NONLINEAR, {}, "underactuated", "12.5 s, 0.39 m / 0.10 m, 1.9 mm"),
    ("plant C_f -20 %, C_r +20 %", {"cf_scale": 0.8, "cr_scale": 1.2}, {}, "underactuated",
     "21.4 s, 0.27 m / 0.12 m, 8.6 mm"),
    ("plant C_f +20 %, C_r -20 %", {"cf_scale": 1.2, "cr_scale": 0.8}, {}, "underactuated",
     "5.2 s, 0.085 m / 0.036 m, 4.0 mm"),
    ("steering actuator lag 0.05 s", {"steer_lag": 0.05}, {}, "underactuated",
     "5.3 s, 0.020 m / 0.011 m, 2.3 mm"),
    ("steering actuator lag 0.15 s", {"steer_lag": 0.15}, {}, "underactuated",
     "6.2 s, 0.061 m / 0.034 m, 7.0 mm"),
    ("plant with Pacejka tyres (NN spec §11 magic formula; not in the spec table)",
     {"tyre": "pacejka"}, {}, "underactuated", "–"),
    ("leader acceleration **not** sent (omega_B = 1)", {}, {"leader_feedforward": "truth_no_accel"},
     "underactuated", "never, 4.2 m / 2.0 m, 1.21 m"),
    ("same, omega_B = 2", {}, {"leader_feedforward": "truth_no_accel", "gains": {"kp": 4.0, "kd": 4.0}},
     "underactuated", "never, 1.0 m / 0.49 m, 0.37 m"),
    ("leader velocity/acceleration estimated by the follower (constant-jerk Kalman filter on the "
     "pose stream; spec: dirty derivative T_d = 0.1 s)", {}, {"leader_feedforward": "estimate"},
     "underactuated", "13.0 s, 0.13 m / 0.072 m, 0.031 m"),
    ("same estimate, nonlinear-tyre plant", NONLINEAR, {"leader_feedforward": "estimate"},
     "underactuated", "–"),
    ("fully actuated, leader acceleration not sent", {}, {"leader_feedforward": "truth_no_accel"},
     "fully_actuated", "never, 4.2 m, 1.21 m"),
    ("steady-state LPV steering map (§6.4), linear plant", {}, {"lateral_law": "steady_state"},
     "underactuated", "22.4 s, 0.22 m / 0.11 m, 0.018 m"),
    ("steady-state LPV map, nonlinear plant", NONLINEAR, {"lateral_law": "steady_state"},
     "underactuated", "18.2 s, 0.17 m / 0.10 m, 0.018 m"),
]
PLANT_ROWS = {1, 2, 3, 4, 5, 6, 12, 13}


def _merge(base: dict, extra: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in extra.items():
        out[k] = _merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def measure(plant: dict, controller: dict, variant: str, feedforward: str, t_end: float) -> dict:
    """Summary figures (see :func:`sim_world.schemes.multibody.builder.summarize`) of one run."""
    data = load_scenario("v_shape_multibody")
    data["t_end"] = t_end
    data["plant"] = _merge(data.get("plant", {}), plant)
    ctrl = _merge(data["controller"], {"variant": variant, "leader_feedforward": feedforward})
    data["controller"] = _merge(ctrl, controller)
    data.pop("default_preset", None)
    setup = build_setup(data)
    return summarize(setup, run_offline(setup))


def _fmt_t(t: float) -> str:
    return "never" if not math.isfinite(t) else f"{t:.2f} s"


def _fmt_len(x: float) -> str:
    if not math.isfinite(x):
        return "nan"
    if x >= 0.1:
        return f"{x:.2f} m"
    if x >= 1e-3:
        return f"{x * 1e3:.1f} mm"
    return f"{x:.1e} m"


def verdict(m: dict) -> str:
    """stable (converges), bounded (biased) or diverged."""
    if not math.isfinite(m["peak_error"]) or m["peak_error"] > 50.0:
        return "diverged"
    if m["error_end"] < 0.05 and math.isfinite(m["t_01"]):
        return "stable"
    return "bounded, biased"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--feedforward", choices=("truth", "estimate"), default="truth",
                    help="leader feedforward of the plant-perturbation rows (default: truth, as the spec)")
    ap.add_argument("--t-end", type=float, default=25.0, help="horizon (s), default 25")
    args = ap.parse_args(argv)
    print(f"Robustness of the multibody law (scenario v_shape_multibody, horizon {args.t_end:g} s, "
          f"plant rows with leader feedforward = {args.feedforward}). Steady = t >= 10 s.\n")
    print("| perturbation | t(<0.1 m) | steady max / RMS | error at end | delta range [rad] "
          "| max slip [rad] | verdict | spec §9.3 (t, steady max / RMS, e(25 s)) |")
    print("|---|---|---|---|---|---|---|---|")
    t0 = time.time()
    for i, (label, plant, ctrl, variant, spec) in enumerate(ROWS):
        ff = args.feedforward if (i in PLANT_ROWS or i == 0) else "truth"
        m = measure(plant, ctrl if "leader_feedforward" in ctrl else {**ctrl, "leader_feedforward": ff},
                    variant, ff, args.t_end)
        drange = ("–" if variant == "fully_actuated"
                  else f"{m['delta_min']:.3f} … {m['delta_max']:.3f}")
        print(f"| {label} | {_fmt_t(m['t_01'])} | {_fmt_len(m['steady_max'])} / "
              f"{_fmt_len(m['steady_rms'])} | {_fmt_len(m['error_end'])} | {drange} | "
              f"{m['slip_max']:.3f} | {verdict(m)} | {spec} |", flush=True)
    print(f"\n({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

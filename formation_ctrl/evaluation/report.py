"""The report of a recorded run: :func:`evaluate` builds it, :func:`format_table` prints it,
:func:`write_json` writes it.

The report is a JSON-able mapping (run, windows, followers' metrics, formation, recorded
summary, checks). Values that do not exist are None: never settled, no command, an empty window.
Rendering: None prints as "-" in the table and as null in JSON; a non-finite float prints as
"nan" in the table and as null in JSON (JSON has no NaN or inf).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from formation_ctrl.evaluation.follower import (
    FollowerEval,
    default_windows,
    evaluate_follower,
    min_separation,
)
from formation_ctrl.evaluation.gates import apply_thresholds, check_thresholds, worst_of
from formation_ctrl.evaluation.load import EvaluationError, RunData, load_run
from formation_ctrl.plain import plain


@dataclass
class Evaluation:
    """Result of :func:`evaluate`: the JSON-able ``report`` and the aligned series."""

    run: RunData
    report: dict[str, Any]
    followers: dict[str, FollowerEval]


def parse_window(text: str) -> tuple[str, tuple[float | None, float | None]]:
    """``NAME=T0:T1`` (either bound may be empty) -> (name, (t0, t1))."""
    m = re.fullmatch(r"\s*([A-Za-z_][\w-]*)\s*=\s*([-+\d.eE]*)\s*:\s*([-+\d.eE]*)\s*", text)
    if not m:
        raise EvaluationError(f"window {text!r}: expected NAME=T0:T1 (seconds, either may be "
                              "empty)")
    try:
        a = float(m.group(2)) if m.group(2) else None
        b = float(m.group(3)) if m.group(3) else None
    except ValueError as err:
        raise EvaluationError(f"window {text!r}: {err}") from err
    return m.group(1), (a, b)


def evaluate(path: str | Path, thresholds: Mapping[str, Any] | None = None,
             windows: Mapping[str, tuple[float | None, float | None]] | None = None
             ) -> Evaluation:
    """Evaluate a bag: every metric of the report (module docstring), optionally checked
    against thresholds.

    Args:
        path: rosbag2 directory or ``.mcap`` file.
        thresholds: names of :data:`GATES` -> limits, and ``window`` (default ``steady``).
        windows: extra/overriding windows ``{name: (t0 | None, t1 | None)}`` (s, scenario time).

    Raises:
        EvaluationError: the bag cannot be evaluated (message says why).
    """
    return evaluate_run(load_run(path), thresholds, windows)


def evaluate_run(run: RunData, thresholds: Mapping[str, Any] | None = None,
                 windows: Mapping[str, tuple[float | None, float | None]] | None = None
                 ) -> Evaluation:
    """:func:`evaluate` of a run already decoded (from a bag, or a simulation's series built
    into a :class:`~formation_ctrl.evaluation.load.RunData` without one)."""
    t_all = np.concatenate([run.time(run.poses[f].stamp_ns) for f in run.followers])
    t_first, t_end = float(t_all.min()), float(t_all.max())
    t0 = max(0.0, t_first) if t_end > 0 else t_first
    wins = default_windows(run, t0, t_end)
    for name, (a, b) in (windows or {}).items():
        wins[name] = (t0 if a is None else a, t_end if b is None else b)
    evals = {f: evaluate_follower(run, f, wins, t0) for f in run.followers}
    summary = run.summary or {}
    misses = summary.get("misses") if isinstance(summary.get("misses"), dict) else {}
    for f, e in evals.items():
        e.metrics["commands"]["summary_misses"] = misses.get(f)
    report: dict[str, Any] = {
        "bag": str(run.path),
        "problems": run.problems,
        "run": {"run_id": run.info.get("run_id"), "scheme": run.scheme,
                "preset": run.info.get("preset"), "mode": run.info.get("mode"),
                "dt": run.dt, "t_start": run.t_start, "t_first": t_first, "t_end": t_end,
                "n_steps": run.info.get("n_steps"),
                "n_messages": run.bag.n_messages if run.bag is not None else None,
                "world_vehicles": run.world_vehicles, "followers": run.followers,
                "references": sorted({r for f in run.followers for r in run.references[f]}),
                "scenario": (run.info.get("scenario") or {}).get("name")
                if isinstance(run.info.get("scenario"), dict) else None},
        "windows": {k: list(v) for k, v in wins.items()},
        "followers": {f: e.metrics for f, e in evals.items()},
        "formation": {"min_separation": min_separation(run)},
        "summary": summary or None,
    }
    worst = {}
    for name in wins:
        vals = [e.metrics["windows"][name]["max_position_error"] for e in evals.values()]
        worst[name] = worst_of(vals)
    report["formation"]["worst_max_position_error"] = worst
    if thresholds:
        apply_thresholds(report, check_thresholds(thresholds))
    return Evaluation(run, report, evals)


def format_value(v: Any, spec: str = ".3g") -> str:
    """``v`` formatted with ``spec`` for a table: "-" for None, "nan" for a non-finite float."""
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return format(v, spec)


def format_table(ev: Evaluation, window: str = "steady") -> str:
    """Readable terminal table of an evaluation."""
    r = ev.report
    run = r["run"]
    lines = [f"bag {r['bag']}",
             f"run {run['run_id'] or '?'}  scheme {run['scheme']}  preset {run['preset'] or '-'}"
             f"  mode {run['mode'] or '?'}  dt {run['dt']:g} s  t {run['t_first']:.2f}.."
             f"{run['t_end']:.2f} s  {run['n_messages']} messages",
             f"followers {', '.join(run['followers'])}  references "
             f"{', '.join(run['references'])}"]
    for p in r["problems"]:
        lines.append(f"warning: {p}")
    wa, wb = r["windows"][window]
    head = (f"{'follower':<9}{'spec':>16} {'max|e|':>8} {'rms|e|':>8} {'max|ed|':>8} "
            f"{'max|eφ|':>8} {'first.1':>7} {'settle.1':>8} {'first.01':>8} {'settle.01':>9} "
            f"{'final|e|':>9} {'sat':>5} {'miss':>5} {'late':>5} {'lat.med':>7}")
    lines += ["", f"window '{window}' = [{wa:.2f}, {wb:.2f}] s; errors in m / rad, times in s,"
              " latency in ms", head, "-" * len(head)]
    for f, m in r["followers"].items():
        w = m["windows"][window]
        c1, c2 = m["convergence"]["0.1"], m["convergence"]["0.01"]
        sat = m["saturation"]
        nsat = None if sat is None else sum(sat[k] for k in ("speed_saturated",
                                                              "yaw_rate_saturated",
                                                              "steering_saturated"))
        cmd = m["commands"]
        spec = m["spec_final"]
        spec_s = (f"d={spec['distance']:.2f} φ={spec['bearing']:+.3f}")
        lat = (cmd.get("latency_ms") or {}).get("median")
        lines.append(
            f"{f:<9}{spec_s:>16} {format_value(w['max_position_error']):>8} "
            f"{format_value(w['rms_position_error']):>8} "
            f"{format_value(w['max_distance_error']):>8} "
            f"{format_value(w['max_bearing_error']):>8} {format_value(c1['first'], '.2f'):>7} "
            f"{format_value(c1['settle'], '.2f'):>8} {format_value(c2['first'], '.2f'):>8} "
            f"{format_value(c2['settle'], '.2f'):>9} "
            f"{format_value(m['final']['position_error']):>9} "
            f"{format_value(nsat, 'd'):>5} {format_value(cmd['missed'], 'd'):>5} "
            f"{format_value(cmd['late'], 'd'):>5} {format_value(lat, '.2f'):>7}")
    lines.append("")
    for f, m in r["followers"].items():
        e = m.get("estimate")
        if e and e.get("windows"):
            rms = e["windows"][window]["rms"]
            lines.append(f"{f}: leader-term estimate error RMS ({window}, truth from "
                         f"{e['truth_source']}): " + ", ".join(format_value(v) for v in rms))
        eff = m.get("effort")
        if eff and "steering_max_abs" in eff:
            lines.append(f"{f}: command a {eff['accel_min']:.2f}..{eff['accel_max']:.2f} m/s², "
                         f"max|δ| {format_value(eff['steering_max_abs'])} rad, max|δ'| "
                         f"{format_value(eff['steering_rate_max_abs'])} rad/s")
        elif eff and "moment_max_abs" in eff:
            lines.append(f"{f}: command max|X| {format_value(eff['force_x_max_abs'])} N, max|Y| "
                         f"{format_value(eff['force_y_max_abs'])} N, max|N| "
                         f"{format_value(eff['moment_max_abs'])} N m")
        elif eff:
            lines.append(f"{f}: command u {eff['speed_min']:.2f}..{eff['speed_max']:.2f} m/s, "
                         f"max|r| {format_value(eff['yaw_rate_max_abs'])} rad/s, accel RMS "
                         f"{format_value(eff['accel_rms'])} m/s²")
    sep = r["formation"]["min_separation"]
    if sep:
        lines.append(f"minimum separation {sep['distance']:.3f} m ({sep['pair'][0]}–"
                     f"{sep['pair'][1]} at t = {sep['t']:.2f} s)")
    if r["run"].get("mode") == "lockstep":
        lines.append("lockstep run: command timing (late) is informational, it cannot change "
                     "the result")
    if r.get("summary"):
        s = r["summary"]
        lines.append("recorded summary: " + ", ".join(
            f"{k}={v}" for k, v in s.items() if not isinstance(v, (dict, list)))[:300])
        for key in ("misses", "latency"):
            if isinstance(s.get(key), dict):
                lines.append(f"recorded {key}: " + ", ".join(
                    f"{k}={format_value(v, '.4g') if isinstance(v, float) else v}"
                    for k, v in s[key].items()))
    if "checks" in r:
        lines.append("")
        for c in r["checks"]:
            lines.append(f"{'PASS' if c['passed'] else 'FAIL'}  {c['name']} = "
                         f"{format_value(c['value'], '.4g')} {c['op']} {c['limit']:g}  "
                         f"(window {c['window']})")
        lines.append("PASSED" if r["passed"] else "FAILED")
    return "\n".join(lines)


def jsonable(obj: Any) -> Any:
    """``obj`` as JSON data: numpy as Python, non-finite floats as None."""
    return plain(obj, finite=True)


def write_json(ev: Evaluation, path: str | Path) -> Path:
    """Write the report (every figure; NaN as null) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(jsonable(ev.report), indent=1))
    return path


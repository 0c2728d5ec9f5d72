"""The benchmark report: ``report.json`` (everything) and ``report.md`` (the leaderboards).

``report.md`` has one leaderboard per suite section: cases as rows, entrants (scheme or
scheme:preset) as columns; each cell shows the key metric (max slot error |e_p| in the case
window, m, the mean over seeds) and PASS / FAIL against the case's gates (FAIL: a seed failed
one; ``error``: the run raised, reason below the table); the best passing cell of a row is in
bold. A second table per section gives the IAE, RMS, p95, settle times, separation, effort,
violations and trips of each cell; the costs (CPU per vehicle-step) are in their own table
because they are timings, not results: everything else is the same for the same command.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

from formation_ctrl.evaluation.report import format_value
from formation_ctrl.plain import plain

KEY_METRIC = "max"
DETAIL = (("iae", "IAE (m s)", ".3g"), ("rms", "RMS (m)", ".3g"), ("p95", "p95 (m)", ".3g"),
          ("settle_0.1", "settle 0.1 m (s)", ".2f"), ("settle_0.01", "settle 0.01 m (s)", ".2f"),
          ("min_separation", "min sep (m)", ".3g"), ("separation_violations", "sep viol", ".0f"),
          ("effort", "effort (m/s²)", ".3g"), ("limit_violations", "limit viol", ".0f"),
          ("trips", "trips", ".0f"), ("missed", "missed", ".0f"))


def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` beside ``path`` and rename it into place."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def write_json(report: Mapping[str, Any], path: Path) -> Path:
    """``report.json`` (NaN and inf as null)."""
    return write_atomic(path, json.dumps(plain(report), indent=1, allow_nan=False,
                                         default=str) + "\n")


def _value(cell: Mapping[str, Any], metric: str) -> Any:
    return ((cell.get("metrics") or {}).get(metric) or {}).get("mean")


def _best(cells: list[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    ok = [c for c in cells if c.get("passed") and _value(c, KEY_METRIC) is not None]
    return min(ok, key=lambda c: _value(c, KEY_METRIC)) if ok else None


def _cell_text(cell: Mapping[str, Any] | None, best: bool) -> str:
    if cell is None:
        return ""
    if cell.get("error"):
        return "error"
    text = f"{format_value(_value(cell, KEY_METRIC))} {'PASS' if cell['passed'] else 'FAIL'}"
    return f"**{text}**" if best else text


def leaderboard(report: Mapping[str, Any], section: str) -> list[str]:
    """The markdown lines of one section's leaderboard (module docstring)."""
    cells = [c for c in report["cells"] if c["section"] == section]
    cases = [c for c in report["cases"] if c["section"] == section]
    entrants = list(dict.fromkeys(c["entrant"] for c in cells))
    lines = ["| case | " + " | ".join(f"`{e}`" for e in entrants) + " |",
             "|---|" + "---|" * len(entrants)]
    for case in cases:
        row = {c["entrant"]: c for c in cells if c["case"] == case["name"]}
        best = _best(list(row.values()))
        if not row:                      # no scheme runs it: the reason is listed below
            lines.append(f"| {case['name']} | " + " | ".join("not run" for _ in entrants)
                         + " |")
            continue
        lines.append(f"| {case['name']} | " + " | ".join(
            _cell_text(row.get(e), row.get(e) is best) for e in entrants) + " |")
    return lines


def details(report: Mapping[str, Any], section: str) -> list[str]:
    """The markdown lines of a section's detail table (every metric, means over seeds)."""
    lines = ["| case | entrant | " + " | ".join(h for _, h, _ in DETAIL) + " |",
             "|---|---|" + "---|" * len(DETAIL)]
    for c in report["cells"]:
        if c["section"] != section or c.get("error"):
            continue
        lines.append(f"| {c['case']} | `{c['entrant']}` | " + " | ".join(
            format_value(_value(c, m), spec) for m, _, spec in DETAIL) + " |")
    return lines


def markdown(report: Mapping[str, Any]) -> str:
    """``report.md`` (module docstring)."""
    s = report["suite"]
    out = [f"# formation-bench: suite `{s['name']}` (version {s['version']})", "",
           s.get("description") or "", "",
           f"Command: `{report['command']}`; {report['seeds']} seed(s) per cell; "
           f"formation_ctrl {report['versions'].get('formation_ctrl')}, commit "
           f"{report['versions'].get('commit')}.", "",
           "Each cell: the max slot error |e_p| (m) of the worst follower in the case window "
           "(mean over seeds) and PASS/FAIL against the case's gates; **bold**: the best "
           "passing cell of the row.", ""]
    for sec in report["sections"]:
        out += [f"## {sec['name']}", "", sec.get("description") or "", ""]
        out += leaderboard(report, sec["name"]) + [""]
        failed = [c for c in report["cells"] if c["section"] == sec["name"] and c.get("error")]
        for c in failed:
            out.append(f"* `{c['entrant']}` on {c['case']}: {c['error']}")
        for case in report["cases"]:
            if case["section"] == sec["name"] and case["name"] in report["unrun"]:
                out.append(f"* {case['name']}: not run: {'; '.join(report['unrun'][case['name']])}")
        if failed or any(c["section"] == sec["name"] and c["name"] in report["unrun"]
                         for c in report["cases"]):
            out.append("")
        out += details(report, sec["name"]) + [""]
    out += ["## Cost", "", "CPU per vehicle-step (µs, mean over seeds; a timing: it varies "
            "with the machine and its load).", "", "| case | entrant | CPU (µs) |", "|---|---|---|"]
    out += [f"| {c['case']} | `{c['entrant']}` | {format_value(_value(c, 'cpu_us'), '.0f')} |"
            for c in report["cells"] if not c.get("error")]
    t = report["timing"]
    out += ["", f"{t['runs']} runs in {t['wall_s']:.1f} s ({t['runs_per_s']:.2f} runs/s) on "
            f"{t['where']}.", ""]
    if report.get("dds"):
        out += ["## Lockstep DDS confirmation", "", "| case | entrant | offline max (m) | "
                "DDS max (m) | result |", "|---|---|---|---|---|"]
        out += [f"| {d['case']} | `{d['entrant']}` | {format_value(d.get('offline'), '.6g')} | "
                f"{format_value(d.get('dds'), '.6g')} | {d['result']} |" for d in report["dds"]]
        out.append("")
    return "\n".join(out)

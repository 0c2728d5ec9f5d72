"""``formation-bench --compare OLD.json``: what got better or worse beyond the seed spread.

A metric of a cell (same case and entrant in both reports) changed when its mean moved by more
than the noise: the larger seed spread (max - min over the seeds) of the two reports, plus
1e-9 m and 1e-6 of the old value (round-off). A *gate regression* is a cell whose gates passed
in OLD and fail now with the failing gate's value moved beyond that noise, or a cell that
finished in OLD and fails with an error now; it makes ``--compare`` exit 1 (a CI guard for
controller changes).
"""

from __future__ import annotations

from typing import Any, Mapping

LOWER_IS_BETTER = ("iae", "rms", "p95", "max", "settle_0.1", "settle_0.01",
                   "separation_violations", "effort", "limit_violations", "trips", "missed")
HIGHER_IS_BETTER = ("min_separation",)


def _noise(old: Mapping[str, Any], new: Mapping[str, Any]) -> float:
    spread = max(old.get("spread") or 0.0, new.get("spread") or 0.0)
    return spread + 1e-9 + 1e-6 * abs(old.get("mean") or 0.0)


def compare(old: Mapping[str, Any], new: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """``(lines of changes, lines of gate regressions)`` from two reports (module docstring)."""
    before = {(c["case"], c["entrant"]): c for c in old.get("cells", [])}
    lines, regressions = [], []
    for cell in new.get("cells", []):
        key = (cell["case"], cell["entrant"])
        prev = before.get(key)
        name = f"{cell['case']} / {cell['entrant']}"
        if prev is None:
            lines.append(f"new: {name}")
            continue
        if cell.get("error"):
            if not prev.get("error"):
                regressions.append(f"REGRESSION {name}: now fails: {cell['error']}")
            continue
        if prev.get("error"):
            lines.append(f"better: {name}: runs now (was: {prev['error']})")
            continue
        for m in LOWER_IS_BETTER + HIGHER_IS_BETTER:
            a, b = prev["metrics"].get(m) or {}, cell["metrics"].get(m) or {}
            if a.get("mean") is None or b.get("mean") is None:
                if (a.get("mean") is None) != (b.get("mean") is None):
                    lines.append(f"changed: {name}: {m} {a.get('mean')} -> {b.get('mean')}")
                continue
            delta = b["mean"] - a["mean"]
            if abs(delta) <= _noise(a, b):
                continue
            worse = delta > 0 if m in LOWER_IS_BETTER else delta < 0
            lines.append(f"{'worse' if worse else 'better'}: {name}: {m} {a['mean']:.6g} -> "
                         f"{b['mean']:.6g} (noise {_noise(a, b):.2g})")
        if prev.get("passed") and not cell.get("passed"):
            for g, gate in (cell.get("gates") or {}).items():
                pg = (prev.get("gates") or {}).get(g)
                if gate.get("passed") or pg is None:
                    continue
                worst = "max" if gate["op"] == "<=" else "min"     # over the seeds
                if gate.get(worst) is None or pg.get(worst) is None:
                    regressions.append(f"REGRESSION {name}: gate {g} has no value now")
                elif abs(gate[worst] - pg[worst]) > _noise(pg, gate):
                    regressions.append(f"REGRESSION {name}: gate {g} {pg[worst]:.6g} -> "
                                       f"{gate[worst]:.6g} (limit {gate['op']} "
                                       f"{gate['limit']:g})")
    gone = set(before) - {(c["case"], c["entrant"]) for c in new.get("cells", [])}
    lines += [f"not in the new report: {c} / {e}" for c, e in sorted(gone)]
    return lines, regressions

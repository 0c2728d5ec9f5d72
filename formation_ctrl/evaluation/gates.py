"""Pass/fail gates of an evaluation: the threshold names, their validation and the checks.

:data:`GATES` names every threshold (``formation-eval --max-error X`` etc., or a YAML file of
the same names plus ``window: NAME``). :func:`apply_thresholds` compares the worst follower's
value in the gate window (default ``steady``) with each limit; a missing value (e.g. never
settled: None) fails its check; :func:`verdict` turns the result (and ``--strict``: any read
problem of the bag) into the exit status of ``formation-eval``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from formation_ctrl.evaluation.load import EvaluationError

GATES: dict[str, tuple[str, str]] = {
    # name -> (comparison, meaning)
    "max_error": ("<=", "worst follower's max |e_p| in the gate window (m)"),
    "rms_error": ("<=", "worst follower's RMS |e_p| in the gate window (m)"),
    "max_distance_error": ("<=", "worst max |d_c - d| in the gate window (m)"),
    "max_bearing_error": ("<=", "worst max |wrap(phi_c - phi)| in the gate window (rad)"),
    "max_settle_time": ("<=", "worst settle time below 0.1 m (s); never settled fails"),
    "min_separation": (">=", "minimum distance between any two vehicles (m)"),
    "max_missed": ("<=", "missed commands, any follower"),
    "max_late": ("<=", "late commands, any follower"),
    "max_saturated": ("<=", "speed/yaw-rate/steering saturated steps, any follower"),
    "max_estimate_rms": ("<=", "worst RMS of leader-term estimate error in the gate window"),
}


def load_thresholds(path: str | Path) -> dict[str, Any]:
    """Thresholds from a YAML file: a mapping of :data:`GATES` names (plus ``window``), at the
    top level or under ``thresholds:``.

    Raises:
        EvaluationError: unreadable file or unknown names.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise EvaluationError(f"{path}: cannot read thresholds: {err}") from err
    if isinstance(data, dict) and isinstance(data.get("thresholds"), dict):
        data = data["thresholds"]
    if not isinstance(data, dict):
        raise EvaluationError(f"{path}: thresholds must be a YAML mapping")
    return check_thresholds(data, str(path))


def check_thresholds(data: Mapping[str, Any], where: str = "thresholds") -> dict[str, Any]:
    """Validate a thresholds mapping (names of :data:`GATES`, numbers; ``window`` a name)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key == "window":
            out[key] = str(value)
            continue
        if key not in GATES:
            raise EvaluationError(f"{where}: unknown threshold {key!r}; known: "
                                  f"{', '.join(['window', *GATES])}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
                value):
            raise EvaluationError(f"{where}: threshold {key!r} must be a finite number")
        out[key] = float(value)
    return out


def worst_of(values: Iterable[Any], smallest: bool = False) -> Any:
    """Largest (``smallest``: smallest) of ``values``; None if any is None or there is none."""
    vals = list(values)
    if any(v is None for v in vals):
        return None
    if not vals:
        return None
    return min(vals) if smallest else max(vals)


def gate_values(report: Mapping[str, Any], window: str) -> dict[str, Any]:
    """The value of every gate in :data:`GATES` from a report."""
    fol = report["followers"].values()

    def win(key: str) -> Any:
        return worst_of(f["windows"].get(window, {}).get(key) for f in fol)

    def est_rms(f: Mapping[str, Any]) -> Any:
        e = f.get("estimate") or {}
        w = (e.get("windows") or {}).get(window)
        return None if not w else worst_of(w["rms"])

    sep = report["formation"].get("min_separation")
    return {
        "max_error": win("max_position_error"), "rms_error": win("rms_position_error"),
        "max_distance_error": win("max_distance_error"),
        "max_bearing_error": win("max_bearing_error"),
        "max_settle_time": worst_of(f["convergence"]["0.1"]["settle"] for f in fol),
        "min_separation": sep["distance"] if sep else None,
        "max_missed": worst_of(f["commands"]["missed"] for f in fol),
        "max_late": worst_of(f["commands"]["late"] for f in fol),
        "max_saturated": worst_of(sum((f["saturation"] or {}).get(k, 0) for k in (
            "speed_saturated", "yaw_rate_saturated", "steering_saturated")) for f in fol),
        "max_estimate_rms": worst_of(est_rms(f) for f in fol
                                   if (f.get("estimate") or {}).get("windows")),
    }


def apply_thresholds(report: dict[str, Any], thresholds: Mapping[str, Any]) -> bool:
    """Add ``checks`` and ``passed`` to ``report``; a missing value fails its check."""
    window = str(thresholds.get("window", "steady"))
    if window not in report["windows"]:
        raise EvaluationError(f"threshold window {window!r} is not one of "
                              f"{', '.join(report['windows'])}")
    values = gate_values(report, window)
    checks = []
    for key, limit in thresholds.items():
        if key == "window":
            continue
        op = GATES[key][0]
        v = values[key]
        ok = v is not None and (v <= limit if op == "<=" else v >= limit)
        checks.append({"name": key, "value": v, "op": op, "limit": limit, "passed": bool(ok),
                       "window": window})
    report["checks"] = checks
    report["passed"] = all(c["passed"] for c in checks)
    return report["passed"]


def verdict(report: Mapping[str, Any], strict: bool = False) -> tuple[int, str | None]:
    """Exit status of an evaluated report and the reason printed for ``--strict``.

    ``(1, reason)`` when ``strict`` and the bag had read problems (truncation, bad chunks);
    else ``(0, None)`` if every threshold passed (or none was given), ``(1, None)`` if one failed.
    """
    if strict and report["problems"]:
        return 1, "FAILED (--strict): the bag had read problems"
    return (0 if report.get("passed", True) else 1), None

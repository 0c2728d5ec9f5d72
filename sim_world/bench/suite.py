"""Benchmark suites: a YAML file of sections of cases (``suites/standard.yaml`` is the reference).

A suite (all times in s, scenario time; distances in m; angles in rad)::

    name: standard            # and version: 1, description: ...
    seeds: 2                  # runs per cell (scheme x preset x case); seed i draws run i
    randomize: {position_std: 0.3, heading_std: 0.02}   # per-seed initial-pose draws
    separation: 1.0           # a pair of vehicles closer than this is a violation (m)
    sections:
      - name: seeds
        description: the seeds' scenarios, undisturbed
        cases:
          - task: v_shape             # a task schemes declare (sim_world.bench.declaration)
            name: v_shape             # default: task[/disturbance kind][/regime]
            t_end: 25.0               # overrides the scenario's
            window: [15.0, null]      # metrics window (t0, t1]; default the last 40 %
            gates: {max_error: 0.2}   # formation-eval gate names (formation_ctrl.evaluation.gates)
            limits: {speed: 40.0, acceleration: 6.0, yaw_rate: 1.0}   # command limit counts
            disturbance: {kind: pose_noise, position_std: 0.02, yaw_std: 0.002}
            leader_recording: {vehicle_class: diff_drive, regime: drive, rate: 10.0}
            randomize: {initial_pose: {position_std: 0.03}}   # this case's, not the suite's
      - name: own
        auto: {t_end: 10.0}          # one undisturbed case per declared task no case names
                                     # (true, or the fields of those cases)

``randomize`` takes Monte-Carlo configuration names (:class:`~sim_world.monte_carlo.config.
MCConfig`; a scheme applies those it supports, the others are noted). Disturbances
(:data:`~sim_world.bench.declaration.DISTURBANCES`): ``pose_noise`` {position_std, yaw_std},
``delay`` {steps}, ``link`` {down_steps, up_steps, loss}, ``leader_lost`` {t, duration},
``follower_restart`` {follower, t, duration}, ``slot_change`` {follower, t, scale},
``late_join`` {follower, t}; ``follower`` is an index (0 first, -1 last) or a name.
Every problem is a :class:`SuiteError` naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from formation_ctrl.evaluation.gates import check_thresholds
from formation_ctrl.evaluation.load import EvaluationError
from sim_world.bench.declaration import DISTURBANCES

SUITE_DIR = Path(__file__).parent / "suites"
LIMIT_NAMES = ("speed", "acceleration", "yaw_rate")
DISTURBANCE_FIELDS: dict[str, dict[str, Any]] = {      # kind -> field -> default
    "none": {},
    "pose_noise": {"position_std": 0.02, "yaw_std": 0.002},
    "delay": {"steps": 1},
    "link": {"down_steps": 5, "up_steps": 5, "loss": 0.1},
    "leader_lost": {"t": 5.0, "duration": 2.0},
    "follower_restart": {"follower": 0, "t": 5.0, "duration": 0.5},
    "slot_change": {"follower": 0, "t": 5.0, "scale": 1.2},
    "late_join": {"follower": -1, "t": 3.0},
}
RECORDING_FIELDS = {"vehicle_class": None, "regime": None, "rate": None, "seed": 0,
                    "duration": None, "gaps": []}
CASE_FIELDS = ("name", "task", "t_end", "window", "gates", "limits", "disturbance",
               "leader_recording", "separation", "randomize", "description")
TOP_FIELDS = ("name", "version", "description", "seeds", "randomize", "separation", "sections")


class SuiteError(ValueError):
    """A suite cannot be used; one line naming the file and the field."""


@dataclass(frozen=True)
class Case:
    """One row of a section: a task under one disturbance (and leader)."""

    name: str
    task: str
    section: str
    t_end: float | None = None
    window: tuple[float | None, float | None] | None = None
    gates: dict[str, Any] = field(default_factory=dict)
    limits: dict[str, float] = field(default_factory=dict)
    disturbance: dict[str, Any] = field(default_factory=lambda: {"kind": "none"})
    leader_recording: dict[str, Any] | None = None
    separation: float = 0.0
    randomize: dict[str, Any] | None = None     # None: the suite's
    description: str = ""

    @property
    def kind(self) -> str:
        """The disturbance kind."""
        return str(self.disturbance["kind"])

    def as_dict(self) -> dict[str, Any]:
        """Plain data (report.json)."""
        return {"name": self.name, "task": self.task, "section": self.section,
                "t_end": self.t_end, "window": list(self.window) if self.window else None,
                "gates": self.gates, "limits": self.limits, "disturbance": self.disturbance,
                "leader_recording": self.leader_recording, "separation": self.separation,
                "randomize": self.randomize, "description": self.description}


@dataclass
class Section:
    """A leaderboard of the report: its cases, or ``auto`` (filled from the declarations)."""

    name: str
    description: str
    cases: list[Case]
    auto: Case | None = None          # the template of the generated cases (task left blank)


@dataclass
class Suite:
    """A loaded suite (module docstring)."""

    name: str
    version: Any
    description: str
    path: Path
    seeds: int
    randomize: dict[str, Any]
    sections: list[Section]

    def cases(self) -> list[Case]:
        """Every case, in section order."""
        return [c for s in self.sections for c in s.cases]


def suite_names() -> list[str]:
    """Names of the shipped suites."""
    return sorted(p.stem for p in SUITE_DIR.glob("*.yaml"))


def resolve_suite(name_or_path: str | Path) -> Path:
    """A shipped suite's file by name, or a path to a suite file."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise SuiteError(f"{path}: no such suite file")
        return path
    shipped = SUITE_DIR / f"{name_or_path}.yaml"
    if not shipped.is_file():
        raise SuiteError(f"unknown suite {str(name_or_path)!r}; shipped: "
                         f"{', '.join(suite_names())} (or a path to a .yaml file)")
    return shipped


def _err(path: Path, where: str, problem: str) -> SuiteError:
    return SuiteError(f"{path}: field '{where}': {problem}")


def _number(path: Path, where: str, value: Any, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _err(path, where, f"expected a finite number, got {value!r}")
    if positive and not value > 0:
        raise _err(path, where, f"must be > 0, got {value!r}")
    return float(value)


def _mapping(path: Path, where: str, value: Any, known: Any = None) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _err(path, where, f"expected a mapping, got {type(value).__name__}")
    if known is not None:
        unknown = sorted(set(map(str, value)) - set(known))
        if unknown:
            raise _err(path, where, f"unknown key(s) {', '.join(unknown)}; known: "
                       f"{', '.join(known)}")
    return dict(value)


def _disturbance(path: Path, where: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {"kind": "none"}
    if isinstance(value, str):
        value = {"kind": value}
    data = _mapping(path, where, value)
    kind = data.pop("kind", None)
    if kind not in DISTURBANCES:
        raise _err(path, f"{where}.kind", f"{kind!r} is not one of {', '.join(DISTURBANCES)}")
    fields = DISTURBANCE_FIELDS[kind]
    _mapping(path, where, data, fields)
    out: dict[str, Any] = {"kind": kind}
    for key, default in fields.items():
        v = data.get(key, default)
        if key == "follower":
            if isinstance(v, bool) or not isinstance(v, (int, str)):
                raise _err(path, f"{where}.{key}", f"expected an index or a name, got {v!r}")
        elif key in ("steps", "down_steps", "up_steps"):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise _err(path, f"{where}.{key}", f"expected an integer >= 0, got {v!r}")
        else:
            v = _number(path, f"{where}.{key}", v)
            if key == "loss" and not 0.0 <= v < 1.0:
                raise _err(path, f"{where}.{key}", f"must be in [0, 1), got {v!r}")
            if key in ("duration", "scale") and not v > 0:
                raise _err(path, f"{where}.{key}", f"must be > 0, got {v!r}")
        out[key] = v
    return out


def _case(path: Path, where: str, value: Any, section: str, separation: float) -> Case:
    data = _mapping(path, where, value, CASE_FIELDS)
    task = data.get("task")
    if not isinstance(task, str) or not task:
        raise _err(path, f"{where}.task", f"expected a task name, got {task!r}")
    dist = _disturbance(path, f"{where}.disturbance", data.get("disturbance"))
    rec = data.get("leader_recording")
    if rec is not None:
        rec = {**RECORDING_FIELDS, **_mapping(path, f"{where}.leader_recording", rec,
                                              RECORDING_FIELDS)}
        for key in ("vehicle_class", "regime"):
            if not isinstance(rec[key], str):
                raise _err(path, f"{where}.leader_recording.{key}", "expected a name")
    default_name = "/".join([task] + ([dist["kind"]] if dist["kind"] != "none" else [])
                            + ([rec["regime"]] if rec else []))
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise _err(path, f"{where}.name", f"expected a string, got {name!r}")
    window = data.get("window")
    if window is not None:
        if not isinstance(window, list) or len(window) != 2:
            raise _err(path, f"{where}.window", "expected [t0, t1] (either may be null)")
        window = tuple(None if v is None else _number(path, f"{where}.window", v)
                       for v in window)
    try:
        gates = check_thresholds(_mapping(path, f"{where}.gates", data.get("gates")),
                                 f"{path}: field '{where}.gates'")
    except EvaluationError as err:
        raise SuiteError(str(err)) from None
    limits = {k: _number(path, f"{where}.limits.{k}", v, positive=True) for k, v in _mapping(
        path, f"{where}.limits", data.get("limits"), LIMIT_NAMES).items()}
    t_end = data.get("t_end")
    randomize = data.get("randomize")
    return Case(name=name, task=task, section=section,
                t_end=None if t_end is None else _number(path, f"{where}.t_end", t_end, True),
                window=window, gates=gates, limits=limits, disturbance=dist,
                leader_recording=rec,
                separation=_number(path, f"{where}.separation",
                                   data.get("separation", separation)),
                randomize=None if randomize is None else dict(
                    _mapping(path, f"{where}.randomize", randomize)),
                description=str(data.get("description", "")))


def load_suite(name_or_path: str | Path) -> Suite:
    """Load and validate a suite (shipped name or path).

    Raises:
        SuiteError: unknown suite, unreadable file, or a bad field (named).
    """
    path = resolve_suite(name_or_path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise SuiteError(f"{path}: cannot read the suite: {' '.join(str(err).split())}") from None
    data = _mapping(path, "(top level)", data, TOP_FIELDS)
    seeds = data.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 1000:
        raise _err(path, "seeds", f"expected an integer in 1..1000, got {seeds!r}")
    separation = _number(path, "separation", data.get("separation", 0.0))
    sections_raw = data.get("sections")
    if not isinstance(sections_raw, list) or not sections_raw:
        raise _err(path, "sections", "expected a non-empty list of sections")
    sections, names = [], set()
    for i, sec in enumerate(sections_raw):
        where = f"sections[{i}]"
        sec = _mapping(path, where, sec, ("name", "description", "cases", "auto"))
        sname = sec.get("name")
        if not isinstance(sname, str) or not sname:
            raise _err(path, f"{where}.name", "expected a section name")
        cases_raw = sec.get("cases") or []
        if not isinstance(cases_raw, list):
            raise _err(path, f"{where}.cases", "expected a list of cases")
        cases = [_case(path, f"{where}.cases[{j}]", c, sname, separation)
                 for j, c in enumerate(cases_raw)]
        for c in cases:
            if c.name in names:
                raise _err(path, f"{where}.cases", f"two cases are named {c.name!r}")
            names.add(c.name)
        auto = sec.get("auto")
        if auto is True:
            auto = {}
        template = None if auto in (None, False) else _case(
            path, f"{where}.auto", {**_mapping(path, f"{where}.auto", auto), "task": "-",
                                    "name": "-"}, sname, separation)
        sections.append(Section(sname, str(sec.get("description", "")), cases, template))
    return Suite(str(data.get("name", path.stem)), data.get("version", 1),
                 str(data.get("description", "")), path, seeds,
                 _mapping(path, "randomize", data.get("randomize")), sections)


def auto_cases(suite: Suite, tasks: Mapping[str, list[str]]) -> None:
    """Fill the ``auto`` sections: one undisturbed case per declared task (``tasks``: task ->
    schemes) that no case of the suite names, in task order."""
    named = {c.task for c in suite.cases()}
    for sec in suite.sections:
        if sec.auto is not None:
            sec.cases = [dataclasses.replace(sec.auto, name=t, task=t) for t in sorted(tasks)
                         if t not in named]
            named |= {c.task for c in sec.cases}


def select_cases(suite: Suite, names: list[str]) -> None:
    """Keep only the cases named (``--case``; a name or a section name).

    Raises:
        SuiteError: a name that is neither.
    """
    known = {c.name for c in suite.cases()} | {s.name for s in suite.sections}
    bad = [n for n in names if n not in known]
    if bad:
        raise SuiteError(f"unknown case {', '.join(map(repr, bad))} in suite {suite.name}; "
                         f"cases: {', '.join(c.name for c in suite.cases())}")
    for sec in suite.sections:
        sec.cases = [c for c in sec.cases if c.name in names or sec.name in names]

"""Scenario files: find, parse and validate them, and build a run :class:`~sim_world.scheme.Setup`.

A scenario is a YAML file (``sim_world/scenarios/<name>.yaml`` or any path) with the top-level
keys below and the sections of its scheme. One file drives the offline simulator, the DDS run and
the evaluation, and it is recorded verbatim in every bag.

Errors name the file, the line and the field (``ScenarioError``); never a traceback.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from formation_ctrl.schemes import get_scheme, scheme_names, schemes

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
# top-level field -> (type, check, meaning)
_TOP_LEVEL = {
    "name": (str, None, "scenario name"),
    "scheme": (str, lambda v: v in schemes(), lambda: "one of " + ", ".join(scheme_names())),
    "dt": ((int, float), lambda v: 1e-5 <= v <= 1.0, "control/world step in s, in [1e-5, 1]"),
    "t_start": ((int, float), lambda v: math.isfinite(v), "start time in s (finite)"),
    "t_end": ((int, float), lambda v: math.isfinite(v), "end time in s (finite, > t_start)"),
}


class ScenarioError(ValueError):
    """A scenario cannot be found, parsed or validated; the message names file, line and field."""


def field_error(field: str, problem: str) -> ScenarioError:
    """A ScenarioError about ``field`` (dotted path); :func:`build_setup` adds file and line."""
    return ScenarioError(f"field '{field}': {problem}")


def finite_number(value: Any, field: str) -> float:
    """``value`` as a float, or a :func:`field_error` if it is not a finite number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise field_error(field, f"expected a finite number, got {value!r}")
    return float(value)


@dataclass
class ScenarioSource:
    """A parsed scenario with where each field came from."""

    data: dict[str, Any]
    path: Path
    lines: dict[str, int]  # dotted field path ("followers.0.spec.distance") -> 1-based line

    def error(self, field: str, problem: str) -> ScenarioError:
        """A :class:`ScenarioError` pointing at ``field`` (or its closest parent that has a line)."""
        probe = field
        while probe and probe not in self.lines:
            probe = probe.rpartition(".")[0]
        where = f"{self.path}:{self.lines[probe]}" if probe else str(self.path)
        return ScenarioError(f"{where}: field '{field}': {problem}")


def scenario_dirs() -> list[Path]:
    """Folders of shipped scenarios: the package's, then each scheme's own (``scenario_dir``)."""
    return [SCENARIO_DIR] + [s.scenario_dir for s in schemes().values() if s.scenario_dir]


def _shipped() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for folder in reversed(scenario_dirs()):          # the package's own win on a name clash
        found.update({p.stem: p for p in folder.glob("*.yaml")})
    return found


def scenario_names() -> list[str]:
    """Names of the scenarios shipped with the package and with every scheme."""
    return sorted(_shipped())


def resolve_path(name_or_path: str | Path) -> Path:
    """Path of a scenario given by shipped name (``v_shape``) or by file path."""
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        if not candidate.is_file():
            raise ScenarioError(f"{candidate}: no such scenario file")
        return candidate
    shipped = _shipped().get(str(name_or_path))
    if shipped is None:
        raise ScenarioError(f"unknown scenario '{name_or_path}'; known: "
                            f"{', '.join(scenario_names())} (or give a path to a .yaml file)")
    return shipped


def _collect_lines(node: yaml.Node, prefix: str, lines: dict[str, int]) -> None:
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            path = f"{prefix}.{key_node.value}" if prefix else str(key_node.value)
            lines[path] = key_node.start_mark.line + 1
            _collect_lines(value_node, path, lines)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            path = f"{prefix}.{i}" if prefix else str(i)
            lines[path] = item.start_mark.line + 1
            _collect_lines(item, path, lines)


def parse_scenario(text: str, path: Path) -> ScenarioSource:
    """Parse scenario YAML text and check the top-level fields."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise ScenarioError(f"{where}: not valid YAML: {getattr(err, 'problem', err)}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: a scenario must be a YAML mapping of fields")
    lines: dict[str, int] = {}
    _collect_lines(node, "", lines)
    source = ScenarioSource(data, path, lines)
    for field, (kind, check, meaning) in _TOP_LEVEL.items():
        if field not in data:
            raise source.error(field, f"missing ({meaning})")
        value = data[field]
        if not isinstance(value, kind) or isinstance(value, bool) or (check and not check(value)):
            meaning = meaning() if callable(meaning) else meaning
            raise source.error(field, f"invalid value {value!r} ({meaning})")
    if data["t_end"] <= data["t_start"]:
        raise source.error("t_end", f"must be greater than t_start = {data['t_start']}")
    return source


def load_source(name_or_path: str | Path) -> ScenarioSource:
    """Find and parse a scenario (see :func:`resolve_path`)."""
    path = resolve_path(name_or_path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read: {err.strerror}") from None
    return parse_scenario(text, path)


def load_scenario(name_or_path: str | Path) -> dict[str, Any]:
    """The validated scenario mapping (a plain dict, safe to record as YAML)."""
    return load_source(name_or_path).data


_FIELD_IN_MESSAGE = re.compile(r"'([A-Za-z_][\w.]*)'")


def build_setup(scenario: str | Path | dict[str, Any] | ScenarioSource,
                preset: str | None = None, overrides: dict[str, Any] | None = None):
    """The :class:`~sim_world.scheme.Setup` of a scenario, by name, path, mapping or source.

    Args:
        scenario: shipped name, file path, parsed mapping or :class:`ScenarioSource`.
        preset: controller preset of the scheme (None: the scenario's default).
        overrides: top-level fields replaced before building (e.g. ``{"t_end": 5.0}``).

    Raises:
        ScenarioError: naming the file, line and field of the problem.
    """
    if isinstance(scenario, ScenarioSource):
        source = scenario
    elif isinstance(scenario, dict):
        source = parse_scenario(yaml.safe_dump(scenario, sort_keys=False), Path("<scenario>"))
    else:
        source = load_source(scenario)
    data = copy.deepcopy(source.data)
    if overrides:
        data.update(overrides)
        source = parse_scenario(yaml.safe_dump(data, sort_keys=False), source.path)
    scheme = get_scheme(data["scheme"])
    try:
        return scheme.build_setup(data, preset)
    except ScenarioError as err:
        if str(err).startswith(str(source.path)):
            raise
        match = _FIELD_IN_MESSAGE.search(str(err))
        problem = str(err).split(": ", 1)[1] if str(err).startswith("field '") else str(err)
        raise source.error(match.group(1) if match else data["scheme"], problem) from None
    except (ValueError, KeyError, TypeError, IndexError) as err:
        text = str(err.args[0]) if err.args else type(err).__name__
        if isinstance(err, KeyError):
            text = f"'{text}' missing"
        match = _FIELD_IN_MESSAGE.search(text)
        raise source.error(match.group(1) if match else data["scheme"], text) from None

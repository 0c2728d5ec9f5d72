"""Scenario files: find, parse and validate them, and build a run :class:`~sim_world.setup.Setup`.

A scenario is a YAML file (shipped beside its scheme's world side,
``sim_world/schemes/<scheme>/scenarios/<name>.yaml``, or any path) with the top-level keys below
and the sections of its scheme. One file drives the offline simulator, the DDS run and the
evaluation, and it is recorded verbatim in every bag.

Errors name the file, the line and the field (``ScenarioError``); never a traceback. A world
builder that fails any other way has a bug: :class:`WorldBuilderError` (an internal error, not
bad input).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from formation_ctrl.plain import SAFE_LOADER
from sim_world.pose_faults import parse_faults
from sim_world.scenario_fields import ScenarioError, field_error, finite_number, mapping  # noqa: F401
from sim_world.schemes import get_world, simulated_scheme_names, worlds
from sim_world.setup import Setup

# Limits checked before anything is built (a scenario is a page of YAML):
MAX_SCENARIO_BYTES = 1 << 20      # file size
MAX_YAML_NODES = 100_000          # YAML nodes after alias expansion (an alias bomb grows 9^k)
MAX_YAML_DEPTH = 64               # nesting depth of mappings and lists
MAX_STEPS = 2_000_000             # (t_end - t_start) / dt: 5.5 h at 10 ms
# Top-level keys every scenario may have besides its scheme's sections (Scheme.scenario_sections)
GENERIC_KEYS = ("name", "scheme", "description", "dt", "t_start", "t_end", "thresholds",
                "faults", "vehicle_class")
# A vehicle name is one ROS name token: it becomes a namespace (/<name>/pose)
VEHICLE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
# top-level field -> (type, check, meaning)
_TOP_LEVEL = {
    "name": (str, None, "scenario name"),
    "scheme": (str, lambda v: v in worlds(), lambda: "one of " + ", ".join(
        simulated_scheme_names())),
    "dt": ((int, float), lambda v: 1e-5 <= v <= 1.0, "control/world step in s, in [1e-5, 1]"),
    "t_start": ((int, float), lambda v: math.isfinite(v), "start time in s (finite)"),
    "t_end": ((int, float), lambda v: math.isfinite(v), "end time in s (finite, > t_start)"),
}


class WorldBuilderError(RuntimeError):
    """A scheme's world builder failed with something else than a :class:`ScenarioError`: a
    bug of the builder (exit 1, "internal error"), not bad input; the message names the scheme
    and the cause."""


@dataclass
class ScenarioSource:
    """A parsed scenario with where each field came from."""

    data: dict[str, Any]
    path: Path
    lines: dict[str, int]  # dotted field path ("followers.0.spec.distance") -> 1-based line
    overridden: frozenset[str] = frozenset()   # top-level fields replaced (build_setup)

    def error(self, field: str, problem: str) -> ScenarioError:
        """A :class:`ScenarioError` pointing at ``field`` (or its closest parent that has a line;
        an overridden field names the override instead of a line of the file)."""
        if field.split(".")[0] in self.overridden:
            return ScenarioError(f"{self.path}: field '{field}' (overridden): {problem}")
        probe = field
        while probe and probe not in self.lines:
            probe = probe.rpartition(".")[0]
        where = f"{self.path}:{self.lines[probe]}" if probe else str(self.path)
        return ScenarioError(f"{where}: field '{field}': {problem}")


def scenario_dirs() -> list[Path]:
    """Folders of shipped scenarios: each world side's own (``scenario_dir``), in registry
    order."""
    return [w.scenario_dir for w in worlds().values() if w.scenario_dir]


def _shipped() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for folder in reversed(scenario_dirs()):          # the first scheme wins on a name clash
        found.update({p.stem: p for p in folder.glob("*.yaml")})
    return found


def scenario_names() -> list[str]:
    """Names of the scenarios shipped with every scheme."""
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


def _check_expansion(node: yaml.Node, path: Path) -> None:
    """Refuse YAML whose nesting is deeper than MAX_YAML_DEPTH or that expands (aliases
    followed) to more than MAX_YAML_NODES nodes, before any Python object is built."""
    sizes: dict[int, int] = {}

    def size(n: yaml.Node, depth: int) -> int:
        if depth > MAX_YAML_DEPTH:
            raise ScenarioError(f"{path}:{n.start_mark.line + 1}: nested deeper than "
                                f"{MAX_YAML_DEPTH} levels")
        if id(n) not in sizes:
            children = ([c for pair in n.value for c in pair] if isinstance(n, yaml.MappingNode)
                        else n.value if isinstance(n, yaml.SequenceNode) else [])
            sizes[id(n)] = min(1 + sum(size(c, depth + 1) for c in children), MAX_YAML_NODES + 1)
        return sizes[id(n)]

    if size(node, 0) > MAX_YAML_NODES:
        raise ScenarioError(f"{path}: expands to more than {MAX_YAML_NODES} YAML nodes "
                            "(aliases followed); a scenario is far smaller")


# libyaml's loader (~8x faster than PyYAML's own) where PyYAML was built with it; its nodes,
# marks and data are PyYAML's (the same resolver and constructor)
_LIBYAML = SAFE_LOADER if SAFE_LOADER is not yaml.SafeLoader else None


def _nesting_within_limit(text: str, loader: type) -> bool:
    """True if no mapping or list of ``text`` is nested deeper than MAX_YAML_DEPTH (from the
    parser's events: no recursion)."""
    depth = 0
    for event in yaml.parse(text, Loader=loader):
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            if depth > MAX_YAML_DEPTH:
                return False
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1
    return True


def _compose_and_load(text: str, path: Path, loader: type) -> tuple[yaml.Node | None, Any]:
    """The node tree (size-checked, :func:`_check_expansion`) and the data of ``text``."""
    node = yaml.compose(text, Loader=loader)
    if node is not None:
        _check_expansion(node, path)
    return node, yaml.load(text, Loader=loader)


def _parse_yaml(text: str, path: Path) -> tuple[yaml.Node | None, Any]:
    """:func:`_compose_and_load` with libyaml's loader; a text it cannot take, or nested too
    deep for its recursive composer, goes to PyYAML's own (whose messages the errors quote)."""
    if _LIBYAML is not None:
        try:
            if _nesting_within_limit(text, _LIBYAML):
                return _compose_and_load(text, path, _LIBYAML)
        except ScenarioError:
            raise
        except Exception:        # any failure: PyYAML's loader below gives the error
            pass
    return _compose_and_load(text, path, yaml.SafeLoader)


def parse_scenario(text: str, path: Path) -> ScenarioSource:
    """Parse scenario YAML text and check the size limits and the top-level fields."""
    if len(text) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{path}: larger than {MAX_SCENARIO_BYTES} bytes; not a scenario")
    try:
        node, data = _parse_yaml(text, path)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise ScenarioError(f"{where}: not valid YAML: {getattr(err, 'problem', err)}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: nested deeper than {MAX_YAML_DEPTH} levels") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: a scenario must be a YAML mapping of fields")
    lines: dict[str, int] = {}
    _collect_lines(node, "", lines)
    source = ScenarioSource(data, path, lines)
    check_top_level(source, data)
    return source


def check_top_level(source: ScenarioSource, data: dict[str, Any],
                    overridden: frozenset[str] = frozenset()) -> None:
    """The generic top-level fields (:data:`_TOP_LEVEL`) and the time range of ``data``;
    errors about an ``overridden`` field name the override instead of a line of the file."""
    def error(field: str, problem: str) -> ScenarioError:
        if field in overridden:
            return ScenarioError(f"{source.path}: field '{field}' (overridden): {problem}")
        return source.error(field, problem)

    for field, (kind, check, meaning) in _TOP_LEVEL.items():
        if field not in data:
            raise error(field, f"missing ({meaning})")
        value = data[field]
        if not isinstance(value, kind) or isinstance(value, bool) or (check and not check(value)):
            meaning = meaning() if callable(meaning) else meaning
            raise error(field, f"invalid value {value!r} ({meaning})")
    if data["t_end"] <= data["t_start"]:
        raise error("t_end", f"must be greater than t_start = {data['t_start']}")
    steps = (data["t_end"] - data["t_start"]) / data["dt"]
    if steps > MAX_STEPS:
        raise error("t_end", f"{steps:.3g} steps of dt = {data['dt']} s; at most {MAX_STEPS} "
                    "steps per run")


def load_source(name_or_path: str | Path) -> ScenarioSource:
    """Find and parse a scenario (see :func:`resolve_path`)."""
    path = resolve_path(name_or_path)
    try:
        if path.stat().st_size > MAX_SCENARIO_BYTES:
            raise ScenarioError(f"{path}: larger than {MAX_SCENARIO_BYTES} bytes; not a scenario")
        raw = path.read_bytes()
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read: {err.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw[:err.start].count(b"\n") + 1
        raise ScenarioError(f"{path}:{line}: not UTF-8 text (byte 0x{raw[err.start]:02x})"
                            ) from None
    return parse_scenario(text, path)


def load_scenario(name_or_path: str | Path) -> dict[str, Any]:
    """The validated scenario mapping (a plain dict, safe to record as YAML)."""
    return load_source(name_or_path).data


_FIELD_IN_MESSAGE = re.compile(r"'([A-Za-z_][\w.]*)'")
_FIELD_AT_START = re.compile(r"^([A-Za-z_][\w]*(?:\.[\w]+)*): ")


def _field_named(message: str, source: ScenarioSource, fallback: str) -> str:
    """The scenario field an error message is about: ``field 'a.b'``, a leading ``a.b: ``, or
    the first quoted name that is a field of the file; else ``fallback``."""
    if message.startswith("field '"):
        return message[7:message.index("'", 7)]
    start = _FIELD_AT_START.match(message)
    if start and start.group(1).split(".")[0] in source.data:
        return start.group(1)
    for name in _FIELD_IN_MESSAGE.findall(message):
        if name in source.lines:
            return name
    return fallback


def build_setup(scenario: str | Path | dict[str, Any] | ScenarioSource,
                preset: str | None = None, overrides: dict[str, Any] | None = None) -> Setup:
    """The :class:`~sim_world.setup.Setup` of a scenario, by name, path, mapping or source.

    Args:
        scenario: shipped name, file path, parsed mapping or :class:`ScenarioSource`.
        preset: controller preset of the scheme (None: the scenario's default).
        overrides: top-level fields replaced before building (e.g. ``{"t_end": 5.0}``).

    Raises:
        ScenarioError: naming the file, line and field of the problem.
        WorldBuilderError: the scheme's world builder failed otherwise (its bug).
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
        check_top_level(source, data, frozenset(overrides))
        source = dataclasses.replace(source, overridden=frozenset(overrides))
    world = get_world(data["scheme"])
    _check_keys(source, data, world.scenario_sections)
    try:
        setup = world.build_setup(data, preset)
    except ScenarioError as err:
        if str(err).startswith(str(source.path)):
            raise
        problem = str(err).split(": ", 1)[1] if str(err).startswith("field '") else str(err)
        raise source.error(_field_named(str(err), source, data["scheme"]), problem) from None
    except Exception as err:
        cause = " ".join(str(err).split()) or "(no message)"
        raise WorldBuilderError(f"internal error in scheme {data['scheme']}'s world builder: "
                                f"{type(err).__name__}: {cause}") from err
    if setup.scheme.name != world.name:
        raise WorldBuilderError(f"internal error in scheme {data['scheme']}'s world builder: "
                                f"its Setup names scheme {setup.scheme.name!r}")
    _check_names(source, data, setup)
    try:
        parse_faults(data.get("faults"), list(setup.world_vehicles))
    except ValueError as err:
        field, _, problem = str(err).partition(": ")
        raise source.error(field[7:-1], problem) from None
    return setup


def _check_keys(source: ScenarioSource, data: dict[str, Any],
                sections: tuple[str, ...] | None) -> None:
    """Refuse top-level keys that neither every scenario nor the scheme knows (a typo such as
    ``t_ned`` would otherwise be ignored silently), suggesting the closest valid key."""
    if sections is None:                       # the scheme does not declare its sections
        return
    valid = list(GENERIC_KEYS) + list(sections)
    for key in data:
        if key not in valid:
            close = difflib.get_close_matches(str(key), valid, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else f"; valid: {', '.join(valid)}"
            raise source.error(str(key), f"unknown field{hint}")


def _field_holding(data: Any, value: str, prefix: str = "") -> str | None:
    """Dotted path of the first field of ``data`` whose value is ``value``."""
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(
        data, list) else ()
    for key, item in items:
        path = f"{prefix}.{key}" if prefix else str(key)
        if item == value and isinstance(item, str):
            return path
        found = _field_holding(item, value, path)
        if found:
            return found
    return None


def _check_names(source: ScenarioSource, data: dict[str, Any], setup: Any) -> None:
    """Every vehicle name must be a ROS name token (it becomes the namespace /<name>/)."""
    for name in [*setup.world_vehicles, *setup.reference_names]:
        if not isinstance(name, str) or not VEHICLE_NAME.match(name):
            field = _field_holding(data, name) or "followers"
            raise source.error(field, f"vehicle name {name!r} is not a ROS name (a letter, "
                               "then letters, digits or '_')")

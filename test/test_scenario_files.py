"""Hostile scenario files: every problem is one ``file:line: field 'x': problem`` error, found
before anything large is built; never a traceback, a hang or a MemoryError."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest

from sim_world.scenario import MAX_STEPS, ScenarioError, build_setup, load_scenario, resolve_path

V_SHAPE = resolve_path("v_shape").read_text()
F1 = "- {name: f1, initial: {x: -14.0, y: 0.0, heading: at_leader}}"


def write(tmp_path: Path, text: str | bytes, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def error_of(path: Path, **kwargs) -> str:
    with pytest.raises(ScenarioError) as err:
        build_setup(path, **kwargs)
    return str(err.value)


def line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


@pytest.mark.parametrize("replacement, field", [
    ("- {name: f1, initial: 5}", "followers.0.initial"),
    (F1[:-1] + ", spec: 5}", "followers.0.spec"),
    (F1[:-1] + ", spec: null}", "followers.0.spec"),
])
def test_wrong_types_name_the_field_and_line(tmp_path, replacement, field):
    text = V_SHAPE.replace(F1, replacement)
    message = error_of(write(tmp_path, text))
    assert message.startswith(f"{tmp_path / 's.yaml'}:{line_of(text, replacement)}: field '{field}'")
    assert "expected a mapping" in message


def test_a_latin1_byte_is_named_with_its_line(tmp_path):
    raw = V_SHAPE.encode().replace(b"Three", b"Thr\xe9e")
    message = error_of(write(tmp_path, raw))
    assert message == f"{tmp_path / 's.yaml'}:5: not UTF-8 text (byte 0xe9)"


def test_deep_nesting_is_refused(tmp_path):
    message = error_of(write(tmp_path, "a: " + "[" * 20000 + "]" * 20000 + "\n"))
    assert "nested deeper than" in message


def test_an_alias_bomb_is_refused_before_it_expands(tmp_path):
    rows = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for prev, name in zip("abcdefg", "bcdefgh"):
        rows.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    message = error_of(write(tmp_path, "\n".join(rows) + "\n"))     # 9^8 = 43 million strings
    assert "expands to more than" in message


def test_an_absurd_end_time_is_refused_before_anything_is_allocated(tmp_path):
    text = V_SHAPE.replace("t_end: 25.0 ", "t_end: 1.0e+9")
    message = error_of(write(tmp_path, text))
    assert f":{line_of(text, 't_end:')}: field 't_end'" in message
    assert str(MAX_STEPS) in message


def test_an_override_keeps_the_lines_and_the_field(tmp_path):
    """With --t-end given, a negative d1 is still pinned on formation.d1 at its own line."""
    text = V_SHAPE.replace("d1: 10.0", "d1: -10.0")
    message = error_of(write(tmp_path, text), overrides={"t_end": 3.0})
    assert message.startswith(f"{tmp_path / 's.yaml'}:{line_of(text, 'd1: -10.0')}: "
                              "field 'formation.d1'")
    bad_override = error_of(write(tmp_path, V_SHAPE), overrides={"t_end": -5.0})
    assert "field 't_end' (overridden)" in bad_override
    # refused by the scheme's builder (t_end = 0 <= max(t_start, 0)): the override, no line
    by_builder = error_of(write(tmp_path, V_SHAPE), overrides={"t_end": 0.0})
    assert by_builder == (f"{tmp_path / 's.yaml'}: field 't_end' (overridden): must be > "
                          "max(t_start, 0)")


@pytest.mark.parametrize("name", ["f/2", "f 2", "''", "2f"])
def test_vehicle_names_must_be_ros_names(tmp_path, name):
    text = V_SHAPE.replace("name: f2,", f"name: {name},")
    message = error_of(write(tmp_path, text))
    assert f":{line_of(text, f'name: {name},')}: field 'followers.1.name'" in message
    assert "is not a ROS name" in message


def test_an_unknown_top_level_key_is_refused_with_the_closest_valid_one(tmp_path):
    text = V_SHAPE.replace("t_end: 25.0", "t_end: 25.0\nt_ned: 3")
    message = error_of(write(tmp_path, text))
    assert re.search(r":13: field 't_ned': unknown field; did you mean 't_end'\?$", message)


def test_a_file_too_large_is_not_parsed(tmp_path):
    message = error_of(write(tmp_path, V_SHAPE + "#" * (2 << 20) + "\n"))
    assert "larger than" in message


def _paths(data, prefix=()):
    items = data.items() if isinstance(data, dict) else enumerate(data[:1]) if isinstance(
        data, list) else ()
    for key, value in items:
        yield prefix + (key,)
        yield from _paths(value, prefix + (key,))


@pytest.mark.parametrize("scenario", ["v_shape", "hexagon_safe", "v_shape_multibody"])
def test_any_field_replaced_by_junk_gives_a_scenario_error(scenario):
    """Every field of a shipped scenario replaced by a number, null, a string or a list: the
    build either succeeds or raises a ScenarioError naming a field of the scenario, never
    another exception."""
    base = load_scenario(scenario)
    base["t_end"] = base["t_start"] + 0.5 if base["t_start"] >= 0 else 0.5
    generic = {"name", "scheme", "description", "dt", "t_start", "t_end"}
    for path in _paths(base):
        if path[0] in generic:
            continue
        for junk in (5, None, "x", []):
            data = copy.deepcopy(base)
            node = data
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = junk
            try:
                build_setup(data)
            except ScenarioError as err:
                field = re.search(r"field '([^']+)'", str(err))
                assert field and field.group(1).split(".")[0] in data, (path, junk, str(err))

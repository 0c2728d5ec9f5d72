"""The errors and field readers of a scenario's sections (what every world builder uses).

A problem with a field is a :class:`ScenarioError` naming the field (dotted path);
:func:`sim_world.scenario.build_setup` adds the file and line. Never a traceback.
"""

from __future__ import annotations

import math
from typing import Any


class ScenarioError(ValueError):
    """A scenario cannot be found, parsed or validated; the message names file, line and field."""


def field_error(field: str, problem: str) -> ScenarioError:
    """A ScenarioError about ``field`` (dotted path); :func:`sim_world.scenario.build_setup`
    adds file and line."""
    return ScenarioError(f"field '{field}': {problem}")


def finite_number(value: Any, field: str) -> float:
    """``value`` as a float, or a :func:`field_error` if it is not a finite number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise field_error(field, f"expected a finite number, got {value!r}")
    return float(value)


def mapping(value: Any, field: str, default: Any = None) -> dict[str, Any]:
    """``value`` as a mapping (``default`` when it is None and a default is given), or a
    :func:`field_error` naming ``field``."""
    if value is None and default is not None:
        return default
    if not isinstance(value, dict):
        raise field_error(field, f"expected a mapping of fields, got {value!r}")
    return value

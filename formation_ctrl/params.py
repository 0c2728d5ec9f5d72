"""Parameter descriptors shared by the ROS-free controllers and the ROS nodes.

Each controller module lists its parameters as :class:`ParamSpec`. The follower node declares
them as ROS parameters (with descriptors and ranges); offline code validates plain dicts with
:func:`validate_params`. One list, two users, so the two cannot drift apart. Whether a
parameter may change while the follower runs is its ``runtime`` attribute, and
:func:`check_update` is the one check of a change (every scheme's ``update_params``, the
follower node).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

MAX_VEHICLE_SPEED = 200.0   # m/s: no vehicle of this project moves faster; speed limits stay
#   below it and a follower's input guard rejects pose jumps faster than it (one bound, so a
#   follower never commands a speed at which it would reject its own poses)


class ParameterError(ValueError):
    """A parameter value is missing, of the wrong type or out of its allowed range."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default (its type is the parameter's type), range and meaning."""

    name: str
    default: Any
    description: str
    min: float | None = None          # inclusive lower bound (numbers, and each element of lists)
    max: float | None = None          # inclusive upper bound
    choices: Sequence[str] | None = None
    length: int | None = None         # required list length
    runtime: bool = False             # may change while the follower runs (a parameter update)

    def check(self, value: Any) -> Any:
        """Return ``value`` coerced to this parameter's type, or raise :class:`ParameterError`."""
        expected = type(self.default)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if expected is list:
            if not isinstance(value, (list, tuple)):
                raise ParameterError(f"parameter '{self.name}': expected a list, got {value!r}")
            value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                     for v in value]
            if self.length is not None and len(value) != self.length:
                raise ParameterError(f"parameter '{self.name}': expected {self.length} values, "
                                     f"got {len(value)}")
            for v in value:
                self._check_number(v)
            return list(value)
        if not isinstance(value, expected) or (expected is not bool and isinstance(value, bool)):
            raise ParameterError(f"parameter '{self.name}': expected {expected.__name__}, "
                                 f"got {type(value).__name__} {value!r}")
        if self.choices is not None and value not in self.choices:
            raise ParameterError(f"parameter '{self.name}': {value!r} is not one of "
                                 f"{', '.join(self.choices)}")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            self._check_number(value)
        return value

    def _check_number(self, v: Any) -> None:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ParameterError(f"parameter '{self.name}': {v!r} is not a finite number")
        if (self.min is not None and v < self.min) or (self.max is not None and v > self.max):
            raise ParameterError(f"parameter '{self.name}': {v!r} is outside the allowed range "
                                 f"[{self.min}, {self.max}]")

    def range_text(self) -> str:
        """Human-readable allowed values, for descriptors and error messages."""
        if self.choices is not None:
            return "one of " + ", ".join(self.choices)
        if self.min is None and self.max is None:
            return "any"
        return f"[{self.min}, {self.max}]"


def validate_params(specs: Iterable[ParamSpec], values: Mapping[str, Any]) -> dict[str, Any]:
    """Defaults overlaid with ``values``, each checked; unknown names are an error.

    Raises:
        ParameterError: naming the first offending parameter and its allowed range.
    """
    specs = list(specs)
    known = {s.name: s for s in specs}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(known))}")
    return {s.name: s.check(values.get(s.name, s.default)) for s in specs}


def runtime_names(specs: Iterable[ParamSpec]) -> frozenset[str]:
    """Names of the parameters that may change while running."""
    return frozenset(s.name for s in specs if s.runtime)


def check_update(specs: Iterable[ParamSpec], current: Mapping[str, Any],
                 changed: Mapping[str, Any]) -> None:
    """Refuse a runtime update that names an unknown parameter or changes one that is not
    ``runtime`` (setting such a parameter to its current value is no change and passes). The
    values themselves are checked by :func:`validate_params` afterwards.

    Raises:
        ParameterError: naming the offending parameters (and the runtime ones).
    """
    specs = list(specs)
    known = {s.name: s for s in specs}
    unknown = sorted(set(changed) - set(known))
    if unknown:
        raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}")
    fixed = sorted(k for k, v in changed.items()
                   if not known[k].runtime and v != current.get(k, known[k].default))
    if fixed:
        runtime = sorted(runtime_names(specs))
        raise ParameterError(f"parameter(s) {', '.join(fixed)} cannot be changed at runtime "
                             "(restart the follower)"
                             + (f"; runtime: {', '.join(runtime)}" if runtime else ""))

"""Monte-Carlo configuration: the randomization and metric settings, parsed and validated.

The YAML layout (every field optional; see :meth:`MCConfig.as_dict`)::

    runs, seed,
    initial_pose: {position_std, heading_std}, maneuver: {acceleration_scale, steering_scale},
    sensor_noise: {position_std, yaw_std}, delay: {steps},
    model: {yaw_rate_lag, cornering_stiffness_scale},
    metrics: {settle_threshold, t_steady, fail_error}

The distributions are documented in :mod:`sim_world.monte_carlo`. ``sensor_noise`` and
``delay`` apply to every scheme; the other randomizations need the scheme's Monte-Carlo hooks
(:mod:`sim_world.monte_carlo.hooks`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml

# randomization kind -> the MCConfig fields that set it (YAML: "<kind>.<key>", see _FIELDS)
RANDOMIZATION_FIELDS: dict[str, tuple[str, ...]] = {
    "initial_pose": ("position_std", "heading_std"),
    "maneuver": ("acceleration_scale", "steering_scale"),
    "sensor_noise": ("noise_position_std", "noise_yaw_std"),
    "delay": ("delay_steps",),
    "model": ("yaw_rate_lag", "cornering_stiffness_scale"),
}
# the value of each randomization field that leaves the nominal scenario unchanged
_NOMINAL: dict[str, Any] = {"position_std": 0.0, "heading_std": 0.0,
                            "acceleration_scale": (1.0, 1.0), "steering_scale": (1.0, 1.0),
                            "noise_position_std": 0.0, "noise_yaw_std": 0.0,
                            "delay_steps": (0, 0), "yaw_rate_lag": (0.0, 0.0),
                            "cornering_stiffness_scale": (1.0, 1.0)}


class MCConfigError(ValueError):
    """Invalid Monte-Carlo configuration; the message names the source and the field."""


@dataclass
class MCConfig:
    """Randomization and metric settings (see the module docstring for the distributions)."""

    runs: int = 100
    seed: int = 0
    position_std: float = 0.5                 # m, initial follower x/y
    heading_std: float = 0.02                 # rad, initial follower yaw
    acceleration_scale: tuple[float, float] = (0.8, 1.2)
    steering_scale: tuple[float, float] = (0.8, 1.2)
    noise_position_std: float = 0.01          # m
    noise_yaw_std: float = 0.002              # rad
    delay_steps: tuple[int, int] = (0, 1)     # steps of dt
    yaw_rate_lag: tuple[float, float] = (0.0, 0.01)            # s
    cornering_stiffness_scale: tuple[float, float] = (0.9, 1.1)
    settle_threshold: float = 0.1             # m
    t_steady: float | None = None             # s; None: last 40 % of [max(t_start, 0), t_end]
    fail_error: float = 5.0                   # m
    explicit: frozenset = field(default_factory=frozenset)     # fields set by the user

    def active_fields(self) -> set[str]:
        """The randomization fields (attribute names) set to a non-degenerate value."""
        return {f for f, nominal in _NOMINAL.items() if _value(getattr(self, f)) != nominal}

    def randomized(self) -> dict[str, bool]:
        """Which randomizations (kinds of :data:`RANDOMIZATION_FIELDS`) are active."""
        active = self.active_fields()
        return {kind: any(f in active for f in fields)
                for kind, fields in RANDOMIZATION_FIELDS.items()}

    def as_dict(self) -> dict[str, Any]:
        """The YAML/JSON layout of this configuration."""
        return {"runs": self.runs, "seed": self.seed,
                "initial_pose": {"position_std": self.position_std,
                                 "heading_std": self.heading_std},
                "maneuver": {"acceleration_scale": list(self.acceleration_scale),
                             "steering_scale": list(self.steering_scale)},
                "sensor_noise": {"position_std": self.noise_position_std,
                                 "yaw_std": self.noise_yaw_std},
                "delay": {"steps": list(self.delay_steps)},
                "model": {"yaw_rate_lag": list(self.yaw_rate_lag),
                          "cornering_stiffness_scale": list(self.cornering_stiffness_scale)},
                "metrics": {"settle_threshold": self.settle_threshold,
                            "t_steady": self.t_steady, "fail_error": self.fail_error}}


# YAML path -> (MCConfig field, kind, check, meaning)
_FIELDS: dict[str, tuple[str, str, Callable[[Any], bool], str]] = {
    "runs": ("runs", "int", lambda v: v >= 1, "number of runs, >= 1"),
    "seed": ("seed", "int", lambda v: v >= 0, "non-negative integer"),
    "initial_pose.position_std": ("position_std", "float", lambda v: v >= 0, "m, >= 0"),
    "initial_pose.heading_std": ("heading_std", "float", lambda v: v >= 0, "rad, >= 0"),
    "maneuver.acceleration_scale": ("acceleration_scale", "range",
                                    lambda v: 0 <= v[0] <= v[1], "[lo, hi], 0 <= lo <= hi"),
    "maneuver.steering_scale": ("steering_scale", "range", lambda v: 0 <= v[0] <= v[1],
                                "[lo, hi], 0 <= lo <= hi"),
    "sensor_noise.position_std": ("noise_position_std", "float", lambda v: v >= 0, "m, >= 0"),
    "sensor_noise.yaw_std": ("noise_yaw_std", "float", lambda v: v >= 0, "rad, >= 0"),
    "delay.steps": ("delay_steps", "irange", lambda v: 0 <= v[0] <= v[1] <= 1000,
                    "[lo, hi] integer steps, 0 <= lo <= hi <= 1000"),
    "model.yaw_rate_lag": ("yaw_rate_lag", "range", lambda v: 0 <= v[0] <= v[1] <= 10,
                           "[lo, hi] s, 0 <= lo <= hi <= 10"),
    "model.cornering_stiffness_scale": ("cornering_stiffness_scale", "range",
                                        lambda v: 0 < v[0] <= v[1], "[lo, hi], 0 < lo <= hi"),
    "metrics.settle_threshold": ("settle_threshold", "float", lambda v: v > 0, "m, > 0"),
    "metrics.t_steady": ("t_steady", "optfloat", lambda v: True, "s, or null for the last "
                         "40 % of the run"),
    "metrics.fail_error": ("fail_error", "float", lambda v: v > 0, "m, > 0"),
}


def _convert(value: Any, kind: str) -> Any:
    num = (int, float)
    if kind == "optfloat":
        return None if value is None else _convert(value, "float")
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError
        return int(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, num) or not math.isfinite(value):
            raise TypeError
        return float(value)
    if isinstance(value, num) and not isinstance(value, bool):
        value = [value, value]  # a single number: fixed value
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, num) or not math.isfinite(v)
                   for v in value)):
        raise TypeError
    if kind == "irange":
        if any(float(v) != int(v) for v in value):
            raise TypeError
        return (int(value[0]), int(value[1]))
    return (float(value[0]), float(value[1]))


def config_from_dict(data: Mapping[str, Any] | None, source: str = "<config>",
                     base: MCConfig | None = None) -> MCConfig:
    """An :class:`MCConfig` from the YAML layout of :meth:`MCConfig.as_dict` (missing fields
    keep ``base``'s values, default :class:`MCConfig`).

    Raises:
        MCConfigError: ``"<source>: field 'a.b': problem"``.
    """
    cfg = dataclasses.replace(base or MCConfig())
    if data is None:
        return cfg
    if not isinstance(data, Mapping):
        raise MCConfigError(f"{source}: expected a mapping of sections")
    sections = {p.split(".")[0] for p in _FIELDS if "." in p}
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if key in sections:
            if not isinstance(value, Mapping):
                raise MCConfigError(f"{source}: field '{key}': expected a mapping")
            for sub, v in value.items():
                flat[f"{key}.{sub}"] = v
        else:
            flat[str(key)] = value
    explicit = set(cfg.explicit)
    for path, value in flat.items():
        if path not in _FIELDS:
            raise MCConfigError(f"{source}: field '{path}': unknown; known: {', '.join(_FIELDS)}")
        attr, kind, check, meaning = _FIELDS[path]
        try:
            conv = _convert(value, kind)
            ok = check(conv)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise MCConfigError(f"{source}: field '{path}': invalid value {value!r} ({meaning})")
        setattr(cfg, attr, conv)
        explicit.add(attr)
    cfg.explicit = frozenset(explicit)
    return cfg


def load_config(path: str | Path, base: MCConfig | None = None) -> MCConfig:
    """Read a YAML configuration file (see :func:`config_from_dict`)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as err:
        raise MCConfigError(f"{p}: cannot read: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{p}:{mark.line + 1}" if mark is not None else str(p)
        raise MCConfigError(f"{where}: not valid YAML: {getattr(err, 'problem', err)}") from None
    return config_from_dict(data, str(p), base)


def zero_config(runs: int = 1, seed: int = 0) -> MCConfig:
    """A configuration without any randomization (every run = the nominal scenario)."""
    return MCConfig(runs=runs, seed=seed, **_NOMINAL)


def _value(v: Any) -> Any:
    return tuple(v) if isinstance(v, (list, tuple)) else v


def yaml_path(attr: str) -> str:
    """The YAML path (``"section.key"``) of an :class:`MCConfig` field."""
    return next(path for path, spec in _FIELDS.items() if spec[0] == attr)

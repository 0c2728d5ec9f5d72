"""Measurement faults of the poses the world publishes (ROS-free): a scenario's ``faults`` list.

For robustness studies: a world vehicle's published pose (``/<v>/pose``, what the followers
see; the odometry stays the truth the evaluation uses) is corrupted over a time window, as a
failing localisation or link would (virtual leaders, published by their own node, have none)::

    faults:
      - {vehicle: leader, start: 3.0, end: 4.0, pose: nan}            # NaN pose for 1 s
      - {vehicle: leader, start: 3.0, end: 4.0, offset: [150, 0, 0]}  # a 150 m jump (map, m)

``start``/``end`` are scenario times (s), the window is ``start <= t < end``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

FAULT_KEYS = ("vehicle", "start", "end", "pose", "offset")


@dataclass(frozen=True)
class PoseFault:
    """One corrupted window of one vehicle's published pose."""

    vehicle: str
    start: float            # s
    end: float              # s
    nan: bool               # the whole pose NaN
    offset: np.ndarray      # (3,) m added to the position (map) otherwise


def parse_faults(entries: Any, vehicles: Sequence[str]) -> list[PoseFault]:
    """The ``faults`` list of a scenario (None: none).

    Raises:
        ValueError: ``field 'faults.<i>.<key>': problem`` (the scenario loader adds file and line).
    """
    if entries is None:
        return []
    if not isinstance(entries, list):
        raise ValueError("field 'faults': expected a list of {vehicle, start, end, pose: nan | "
                         "offset: [x, y, z]}")
    out = []
    for i, entry in enumerate(entries):
        where = f"faults.{i}"
        if not isinstance(entry, dict):
            raise ValueError(f"field '{where}': expected a mapping, got {entry!r}")
        unknown = sorted(set(entry) - set(FAULT_KEYS))
        if unknown:
            raise ValueError(f"field '{where}.{unknown[0]}': unknown field; valid: "
                             f"{', '.join(FAULT_KEYS)}")
        if entry.get("vehicle") not in vehicles:
            raise ValueError(f"field '{where}.vehicle': {entry.get('vehicle')!r} is not one of "
                             f"{', '.join(vehicles)}")
        times = []
        for key in ("start", "end"):
            value = entry.get(key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not \
                    math.isfinite(value):
                raise ValueError(f"field '{where}.{key}': expected a finite time in s, got "
                                 f"{value!r}")
            times.append(float(value))
        if times[1] <= times[0]:
            raise ValueError(f"field '{where}.end': {times[1]:g} s is not after start "
                             f"{times[0]:g} s")
        if ("pose" in entry) == ("offset" in entry):
            raise ValueError(f"field '{where}': give either 'pose: nan' or 'offset: [x, y, z]'")
        if "pose" in entry and str(entry["pose"]).lower() != "nan":
            raise ValueError(f"field '{where}.pose': only 'nan' is known, got {entry['pose']!r}")
        offset = np.zeros(3)
        if "offset" in entry:
            value = entry["offset"]
            if not (isinstance(value, list) and len(value) == 3 and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    for v in value)):
                raise ValueError(f"field '{where}.offset': expected [x, y, z] in m, got {value!r}")
            offset = np.array(value, dtype=float)
        out.append(PoseFault(entry["vehicle"], times[0], times[1], "pose" in entry, offset))
    return out


def apply_faults(faults: Sequence[PoseFault], t: float, names: Sequence[str],
                 poses: np.ndarray) -> np.ndarray:
    """``poses`` ``(n, 7)`` of ``names`` as published at scenario time ``t`` (s): a copy with
    the faults active at ``t`` applied (the same array when none is)."""
    active = [f for f in faults if f.start <= t < f.end and f.vehicle in names]
    if not active:
        return poses
    out = np.array(poses, dtype=float)
    for f in active:
        row = list(names).index(f.vehicle)
        if f.nan:
            out[row] = np.nan
        else:
            out[row, :3] += f.offset
    return out

"""Numpy values as plain Python data, for YAML (run info, parameter files) and JSON (reports)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def plain(obj: Any, finite: bool = False) -> Any:
    """``obj`` with numpy arrays and scalars as lists and Python numbers, dict keys as strings;
    with ``finite``, non-finite floats become None (JSON has no NaN / inf)."""
    if isinstance(obj, dict):
        return {str(k): plain(v, finite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v, finite) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist(), finite)
    if isinstance(obj, np.generic):
        return plain(obj.item(), finite)
    if finite and isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj

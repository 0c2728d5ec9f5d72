"""Numpy values as plain Python data, for YAML (run info, parameter files) and JSON (reports);
the YAML loader and dumper of the package."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import yaml

# libyaml's parser and emitter where PyYAML was built with them: the same data as
# yaml.safe_load / safe_dump (the same resolver, constructor and representer), about ten times
# faster (run_info, metadata.yaml, scenarios, the 96-follower run's parameter files)
SAFE_LOADER = yaml.CSafeLoader if yaml.__with_libyaml__ else yaml.SafeLoader
SAFE_DUMPER = yaml.CSafeDumper if yaml.__with_libyaml__ else yaml.SafeDumper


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

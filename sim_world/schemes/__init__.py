"""Registry of formation schemes: scheme name -> module implementing ``build_setup``.

Modules are imported lazily (:func:`scheme_module`), so a scheme whose module is not there yet
does not break the others.
"""

from __future__ import annotations

import importlib
from types import ModuleType

SCHEMES: dict[str, str] = {
    "nn_leader_follower": "sim_world.schemes.nn_leader_follower",
    "virtual_leader": "sim_world.schemes.virtual_leader",
    "multibody": "sim_world.schemes.multibody",
}


def scheme_module(name: str) -> ModuleType:
    """The module of scheme ``name`` (imported on first use).

    Raises:
        KeyError: unknown scheme name.
    """
    if name not in SCHEMES:
        raise KeyError(f"unknown scheme {name!r}; known: {', '.join(SCHEMES)}")
    return importlib.import_module(SCHEMES[name])

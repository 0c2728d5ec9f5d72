"""The simulator's registry: each formation scheme's vehicle side
(:func:`formation_ctrl.schemes.schemes`) paired with its world side of the same name
(:class:`~sim_world.world_side.WorldSide`).

World sides: every folder of this package (``sim_world/schemes/<name>/``, whose ``__init__``
defines ``WORLD``), plus the ones other installed packages declare in the ``sim_world.schemes``
entry-point group (``<name> = your_package.your_world_side:WORLD``, beside their
``formation_ctrl.schemes`` entry point). A scheme is one folder on each side; nothing else in the
project lists schemes.
"""

from __future__ import annotations

from functools import lru_cache

from formation_ctrl.schemes import SchemeError, declared, get_scheme, schemes
from sim_world.world_side import WorldSide

ENTRY_POINT_GROUP = "sim_world.schemes"
__all__ = ["ENTRY_POINT_GROUP", "SchemeError", "get_world", "simulated_scheme_names", "worlds"]


@lru_cache(maxsize=1)
def worlds() -> dict[str, WorldSide]:
    """Every world side by scheme name: this package's folders first, then entry points.

    Raises:
        SchemeError: two world sides share a name, a WORLD is not a WorldSide, or a world side
            has no scheme of its name.
    """
    out: dict[str, WorldSide] = {}
    for world in declared(__name__, __path__, "WORLD", ENTRY_POINT_GROUP, WorldSide):
        if world.name in out:
            raise SchemeError(f"two world sides are named {world.name!r}")
        if world.name not in schemes():
            raise SchemeError(f"world side {world.name!r} has no scheme of that name; "
                              f"schemes: {', '.join(schemes())}")
        out[world.name] = world
    return out


def simulated_scheme_names() -> list[str]:
    """Names of the schemes the simulator can run (those with a world side)."""
    return list(worlds())


def get_world(name: str) -> WorldSide:
    """The world side of scheme ``name``.

    Raises:
        SchemeError: no such scheme, or the scheme has no world side (it runs on vehicles but
            cannot be simulated).
    """
    get_scheme(name)
    known = worlds()
    if name not in known:
        raise SchemeError(f"scheme {name!r} has no world side (sim_world.schemes): it cannot "
                          f"be simulated; simulated schemes: {', '.join(known)}")
    return known[name]

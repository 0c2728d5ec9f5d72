"""The registry of formation schemes (vehicle side): every folder of this package, plus the
schemes other installed packages declare in the ``formation_ctrl.schemes`` entry-point group.

Adding a scheme means adding one folder ``formation_ctrl/schemes/<name>/`` whose ``__init__``
defines ``SCHEME`` (a :class:`~formation_ctrl.schemes.contract.Scheme`), or, from another
package, an entry point ``<name> = your_package.your_scheme:SCHEME`` in that group (and its
world side, if it can be simulated: :mod:`sim_world.schemes`). Nothing else in the project
lists schemes.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from functools import lru_cache
from importlib.metadata import entry_points
from typing import Any, Iterable

from formation_ctrl.schemes.contract import InputNeeds, Scheme

ENTRY_POINT_GROUP = "formation_ctrl.schemes"
__all__ = ["ENTRY_POINT_GROUP", "InputNeeds", "Scheme", "SchemeError", "declared", "get_scheme",
           "scheme_names", "schemes"]


class SchemeError(KeyError):
    """An unknown scheme name, or a scheme package that does not fulfil the contract."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


@lru_cache(maxsize=4)
def _entry_points(search_path: tuple[str, ...]):
    """Every entry point installed on ``search_path`` (``sys.path``, where importlib.metadata
    finds distributions: a changed path reads them again), read once: each read scans every
    installed distribution's metadata, and both registries select their group from it."""
    return entry_points()


def declared(package: str, path: Iterable[str], attribute: str, group: str,
             kind: type) -> list[Any]:
    """What the folders of a registry and the installed packages declare: ``attribute`` of
    every sub-package of ``package`` (at ``path``, by name), then every entry point of
    ``group`` (by name). The one discovery of both registries (this one, and the simulator's
    :mod:`sim_world.schemes`).

    Raises:
        SchemeError: a declaration that is not a ``kind``.
    """
    found = []
    for info in sorted(pkgutil.iter_modules(list(path)), key=lambda i: i.name):
        if info.ispkg:
            module = importlib.import_module(f"{package}.{info.name}")
            found.append((vars(module).get(attribute), module.__name__))
    found += [(ep.load(), f"entry point {ep.name} = {ep.value}")
              for ep in sorted(_entry_points(tuple(sys.path)).select(group=group), key=lambda e: e.name)]
    for obj, origin in found:
        if not isinstance(obj, kind):
            raise SchemeError(f"{origin}: {attribute} is not a {kind.__module__}."
                              f"{kind.__qualname__}")
    return [obj for obj, _ in found]


@lru_cache(maxsize=1)
def schemes() -> dict[str, Scheme]:
    """Every scheme by name: this package's folders first, then installed entry points.

    Raises:
        SchemeError: two schemes share a name, or a SCHEME is not a Scheme.
    """
    out: dict[str, Scheme] = {}
    for scheme in declared(__name__, __path__, "SCHEME", ENTRY_POINT_GROUP, Scheme):
        if scheme.name in out:
            raise SchemeError(f"two schemes are named {scheme.name!r}")
        out[scheme.name] = scheme
    return out


def scheme_names() -> list[str]:
    """Names of every known scheme."""
    return list(schemes())


def get_scheme(name: str) -> Scheme:
    """The scheme called ``name``.

    Raises:
        SchemeError: no such scheme (the message lists the known ones).
    """
    known = schemes()
    if name not in known:
        raise SchemeError(f"unknown scheme {name!r}; known: {', '.join(known)}")
    return known[name]

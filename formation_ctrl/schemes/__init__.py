"""The registry of formation schemes: every folder of this package, plus the schemes other
installed packages declare in the ``formation_ctrl.schemes`` entry-point group.

Adding a scheme means adding one folder ``formation_ctrl/schemes/<name>/`` whose ``__init__``
defines ``SCHEME`` (a :class:`~formation_ctrl.schemes.contract.Scheme`), or, from another
package, an entry point ``<name> = your_package.your_scheme:SCHEME`` in that group. Nothing
else in the project lists schemes.
"""

from __future__ import annotations

import importlib
import pkgutil
from functools import lru_cache
from importlib.metadata import entry_points

from formation_ctrl.schemes.contract import InputNeeds, Scheme

ENTRY_POINT_GROUP = "formation_ctrl.schemes"
__all__ = ["ENTRY_POINT_GROUP", "InputNeeds", "Scheme", "SchemeError", "get_scheme",
           "scheme_names", "schemes"]


class SchemeError(KeyError):
    """An unknown scheme name, or a scheme package that does not fulfil the contract."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def _checked(obj: object, origin: str) -> Scheme:
    if not isinstance(obj, Scheme):
        raise SchemeError(f"{origin}: SCHEME is not a formation_ctrl.schemes.Scheme")
    return obj


def _builtin() -> list[Scheme]:
    found = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
        if info.ispkg:
            module = importlib.import_module(f"{__name__}.{info.name}")
            found.append(_checked(getattr(module, "SCHEME", None), module.__name__))
    return found


def _installed() -> list[Scheme]:
    return [_checked(ep.load(), f"entry point {ep.name} = {ep.value}")
            for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name)]


@lru_cache(maxsize=1)
def schemes() -> dict[str, Scheme]:
    """Every scheme by name: this package's folders first, then installed entry points.

    Raises:
        SchemeError: two schemes share a name, or a SCHEME is not a Scheme.
    """
    out: dict[str, Scheme] = {}
    for scheme in _builtin() + _installed():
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

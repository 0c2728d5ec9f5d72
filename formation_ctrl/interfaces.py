"""The ``msg_defs`` interface definitions, read from their ``.msg`` text (the one definition).

Where the ``.msg`` files are (:func:`msg_dir`), the field lists of FollowerStatus and
FormationSpec and the FormationSpec kind constants (:data:`SPEC_KINDS`), parsed with the rosbags
message parser (the same parser that registers them in the typestore,
:mod:`formation_ctrl.bag.types`), so ``msg_defs/msg`` is the only copy.
"""

from __future__ import annotations

import os
import sys
from functools import lru_cache
from pathlib import Path

STATUS_TYPE = "msg_defs/msg/FollowerStatus"
SPEC_TYPE = "msg_defs/msg/FormationSpec"


class InterfaceError(RuntimeError):
    """The ``msg_defs`` definitions cannot be found or hold a field type not supported here."""


def _msg_dir_candidates() -> list[Path]:
    here = Path(__file__).resolve().parent
    out = []
    if os.environ.get("FORMATION_MSG_DIR"):
        out.append(Path(os.environ["FORMATION_MSG_DIR"]))
    out.append(here.parent / "msg_defs" / "msg")                       # source tree
    out.append(Path(sys.prefix) / "share" / "msg_defs" / "msg")        # venv install
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            out.append(Path(prefix) / "share" / "msg_defs" / "msg")
    return out


def msg_dir() -> Path:
    """Directory holding ``FollowerStatus.msg`` and ``FormationSpec.msg``.

    Searched in order: ``$FORMATION_MSG_DIR``, the source tree beside the package,
    ``<sys.prefix>/share/msg_defs/msg``, then every ``$AMENT_PREFIX_PATH`` entry.
    """
    for cand in _msg_dir_candidates():
        if (cand / "FollowerStatus.msg").is_file():
            return cand
    raise InterfaceError("cannot find msg_defs/msg/FollowerStatus.msg; searched: "
                   + ", ".join(str(c) for c in _msg_dir_candidates()))


_BASE_KINDS = {"string": "str", "float64": "float", "float32": "float", "bool": "bool"}


def _field_kind(node: tuple) -> str:
    """Kind of a parsed field: str, float, bool, int, floats (float sequence) or a type name."""
    from rosbags.typesys.base import Nodetype

    kind, detail = node
    if kind == Nodetype.BASE:
        base = detail[0]
        return _BASE_KINDS.get(base, "int" if "int" in base else base)
    if kind == Nodetype.NAME:
        return detail
    if kind == Nodetype.SEQUENCE and detail[0] == (Nodetype.BASE, ("float64", 0)):
        return "floats"
    raise InterfaceError(f"unsupported field type {node!r} in a msg_defs message")


@lru_cache(maxsize=None)
def parsed_definition(msgtype: str) -> tuple[list, list]:
    """``(constants, fields)`` of a ``msg_defs`` message as the rosbags parser returns them."""
    from rosbags.typesys import get_types_from_msg

    stem = msgtype.rsplit("/", 1)[-1]
    return get_types_from_msg((msg_dir() / f"{stem}.msg").read_text(), msgtype)[msgtype]


def message_fields(msgtype: str) -> dict[str, str]:
    """``{field: kind}`` of a ``msg_defs`` message without its header, in definition order.

    Kinds: ``str``, ``float``, ``bool``, ``int``, ``floats`` (float64[]) or a message type name.
    """
    return {name: _field_kind(node) for name, node in parsed_definition(msgtype)[1] if name != "header"}


def message_constants(msgtype: str) -> dict[str, int]:
    """``{NAME: value}`` of the constants of a ``msg_defs`` message."""
    return {name: value for name, _, value in parsed_definition(msgtype)[0]}


def _of_kind(fields: dict[str, str], kind: str) -> tuple[str, ...]:
    return tuple(name for name, k in fields.items() if k == kind)


STATUS_FIELDS = message_fields(STATUS_TYPE)
SPEC_FIELDS = message_fields(SPEC_TYPE)
SPEC_KINDS = message_constants(SPEC_TYPE)          # {"DISTANCE_BEARING": 0, ...}
STATUS_STRINGS = _of_kind(STATUS_FIELDS, "str")    # vehicle, controller
STATUS_SPECS = _of_kind(STATUS_FIELDS, SPEC_TYPE)  # commanded, desired, measured
STATUS_ARRAYS = _of_kind(STATUS_FIELDS, "floats")  # formation_error, leader_term_*
STATUS_FLOATS = _of_kind(STATUS_FIELDS, "float")
STATUS_BOOLS = _of_kind(STATUS_FIELDS, "bool")
STATUS_INTS = _of_kind(STATUS_FIELDS, "int")       # missed_inputs

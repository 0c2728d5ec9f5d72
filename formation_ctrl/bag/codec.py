"""Fixed-layout little-endian CDR: fast encoders and a bulk numpy decoder.

The encoders write ``PoseStamped``, ``TwistStamped`` (and the header-plus-float64 command
types), ``Odometry``, ``Clock`` and ``String`` byte-identical to rosbags/rclpy serialization
(tested); the writer uses them because building a rosbags message object per sample costs more
than the whole bag, and the DDS hot path (world, follower) publishes their bytes raw because
building and converting an rclpy message costs several times more (``Odometry``: ~110 against
~15 us per publish, 2-core machine). :func:`encode_message` / :func:`encode_status` write any
message of numbers, strings, float64 sequences and nested such messages (``FollowerStatus``)
along its definition. :func:`decode_header_doubles` / :func:`decode_command` decode one raw
message taken from a subscription.

:func:`decode_stamped` decodes many messages of a ``Header [string] float64[...]`` layout at once
with numpy. It is kept instead of rosbags' ``deserialize_cdr`` per message because it is much
faster: ``scripts/bench_bag_read.py`` (10 000 messages, 2-core machine under load) measured
3.4-3.6 M against 0.14-0.15 M msg/s for PoseStamped (x22), 4.2-4.3 M against 0.14-0.18 M for
TwistStamped (x24) and 0.8-1.3 M against 0.05-0.07 M for Odometry (x12), the library numbers
including the message -> array conversion the evaluation needs. The test suite checks that it
returns exactly what rosbags decodes. Everything else (statuses, strings) is decoded by the
library (:meth:`formation_ctrl.bag.TopicInfo.decode_all`).
"""

from __future__ import annotations

import struct
from functools import lru_cache
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.bag.types import STATUS_TYPE, BagError, typestore
from formation_ctrl.commands import DRIVE_FIELDS, drive_command, drive_fields
from formation_ctrl.interfaces import parsed_definition
from formation_ctrl.stamps import NS_PER_S, split_ns

CDR_LE = b"\x00\x01\x00\x00"
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_HEAD = struct.Struct("<iII")      # stamp sec, nanosec, frame_id length


def _cdr_string(text: str, pos: int) -> tuple[bytes, int]:
    """CDR bytes of a string starting at payload offset ``pos`` (4-aligned), and the new pos."""
    raw = text.encode() + b"\x00"
    pad = (-pos) % 4
    return b"\x00" * pad + _U32.pack(len(raw)) + raw, pos + pad + 4 + len(raw)


@lru_cache(maxsize=256)
def _after_stamp(frame_id: str, child_frame_id: str | None = None) -> bytes:
    """The bytes between a header stamp and the first float64 of a fixed-layout message:
    frame_id, [child_frame_id], padding to 8 (cached per frame pair)."""
    head, pos = _cdr_string(frame_id, 8)
    if child_frame_id is not None:
        child, pos = _cdr_string(child_frame_id, pos)
        head += child
    return head + _pad8(pos)


def _stamp(ns: int) -> bytes:
    sec, nsec = split_ns(ns)
    return _STAMP.pack(sec, nsec)


def _pad8(pos: int) -> bytes:
    return b"\x00" * ((-pos) % 8)


def _f64_bytes(values: np.ndarray, n: int) -> bytes:
    """``n`` little-endian float64 (raises ValueError if ``values`` has another size)."""
    return np.asarray(values, dtype="<f8").reshape(n).tobytes()


def encode_pose_stamped(pose: np.ndarray, ns: int, frame_id: str = "map") -> bytes:
    """CDR of a PoseStamped (byte-identical to rosbags/rclpy serialization)."""
    return CDR_LE + _stamp(ns) + _after_stamp(frame_id) + _f64_bytes(pose, 7)


def encode_header_doubles(values: np.ndarray, ns: int, frame_id: str) -> bytes:
    """CDR of a message made of a std_msgs/Header and float64 fields only."""
    values = np.asarray(values, dtype="<f8").ravel()
    return CDR_LE + _stamp(ns) + _after_stamp(frame_id) + values.tobytes()


def encode_twist_stamped(twist: np.ndarray, ns: int, frame_id: str = "base_link") -> bytes:
    """CDR of a TwistStamped."""
    return CDR_LE + _stamp(ns) + _after_stamp(frame_id) + _f64_bytes(twist, 6)


def encode_command(kind: str, command: np.ndarray, ns: int, frame_id: str,
                   speed: float = 0.0) -> bytes:
    """CDR of the command message of ``kind`` (see :mod:`formation_ctrl.commands` packing);
    ``speed`` (m/s): the informational expected speed of a ``drive`` command."""
    if kind == "drive":
        fields = drive_fields(np.asarray(command, float).reshape(6))
        fields[2] = speed
        return encode_header_doubles(fields, ns, frame_id)
    return encode_twist_stamped(command, ns, frame_id)   # TwistStamped / WrenchStamped


def decode_command(kind: str, raw: bytes) -> tuple[int, np.ndarray]:
    """``(stamp_ns, command (6,))`` of the serialized command message of ``kind`` (the inverse
    of :func:`encode_command`; raises BagError like :func:`decode_header_doubles`)."""
    if kind == "drive":
        ns, _, fields = decode_header_doubles(raw, len(DRIVE_FIELDS))
        return ns, drive_command(fields)
    ns, _, command = decode_header_doubles(raw, 6)
    return ns, command


_ZEROS36 = bytes(36 * 8)


def encode_odometry(pose: np.ndarray, twist: np.ndarray, ns: int, frame_id: str = "map",
                    child_frame_id: str = "base_link") -> bytes:
    """CDR of an Odometry with zero covariances (pose in frame_id, twist in child frame)."""
    return b"".join((CDR_LE, _stamp(ns), _after_stamp(frame_id, child_frame_id),
                     _f64_bytes(pose, 7), _ZEROS36, _f64_bytes(twist, 6), _ZEROS36))


def encode_clock(ns: int) -> bytes:
    """CDR of a rosgraph_msgs/Clock."""
    return CDR_LE + _stamp(ns)


def encode_string(text: str) -> bytes:
    """CDR of a std_msgs/String."""
    return CDR_LE + _cdr_string(text, 0)[0]


def decode_header_doubles(raw: bytes, n_doubles: int, child_frame: bool = False,
                          skip_doubles: int = 0) -> tuple[int, str, np.ndarray]:
    """One little-endian CDR message ``Header [string] float64[...]`` (the per-message form of
    :func:`decode_stamped`, for a live subscription taking raw messages).

    Args:
        raw: the serialized message (with the 4-byte encapsulation header).
        n_doubles: float64 to return after the header (PoseStamped: 7).
        child_frame: a second string follows the header (Odometry).
        skip_doubles: float64 to skip before them.

    Returns:
        ``(stamp_ns, frame_id, values (n_doubles,))``.

    Raises:
        BagError: not little-endian plain CDR (another encapsulation) or truncated.
    """
    try:
        if raw[:2] != CDR_LE[:2]:
            raise BagError("message is not little-endian plain CDR")
        sec, nsec, length = _HEAD.unpack_from(raw, 4)
        end = 16 + length
        frame_id = raw[16:end - 1].decode()
        pos = end - 4                                   # payload offset
        if child_frame:
            pos += (-pos) % 4
            pos += 4 + _U32.unpack_from(raw, 4 + pos)[0]
        off = 4 + pos + (-pos) % 8 + 8 * skip_doubles
        values = np.frombuffer(raw, dtype="<f8", count=n_doubles, offset=off).astype(float)
    except (struct.error, ValueError, UnicodeDecodeError) as err:
        raise BagError(f"truncated or malformed CDR message: {err}") from None
    return sec * NS_PER_S + nsec, frame_id, values


# --------------------------------------------------------------------------------------------
# any message made of numbers, strings, float64 sequences and nested such messages (the
# msg_defs messages): a field plan compiled from the typestore's definition


_PRIMITIVES = {"bool": "?", "byte": "B", "char": "B", "octet": "B", "int8": "b", "uint8": "B",
               "int16": "h", "uint16": "H", "int32": "i", "uint32": "I", "int64": "q",
               "uint64": "Q", "float32": "f", "float64": "d"}


# the standard messages the msg_defs messages embed (their definitions never change): known
# here, so that encoding a status does not load the whole typestore (a quarter of a second)
_STANDARD = {"std_msgs/msg/Header": (("stamp", "builtin_interfaces/msg/Time"),
                                     ("frame_id", "string")),
             "builtin_interfaces/msg/Time": (("sec", "int32"), ("nanosec", "uint32")),
             "geometry_msgs/msg/Vector3": (("x", "float64"), ("y", "float64"), ("z", "float64"))}


def _fielddefs(msgtype: str) -> list:
    """rosbags field definitions ``[(name, (nodetype, detail))]`` of ``msgtype``."""
    from rosbags.typesys.base import Nodetype

    if msgtype in _STANDARD:
        return [(name, (Nodetype.NAME, t) if "/" in t else (Nodetype.BASE, (t, 0)))
                for name, t in _STANDARD[msgtype]]
    if msgtype.startswith("msg_defs/msg/"):
        return parsed_definition(msgtype)[1]           # parsed from the .msg text (already, at import)
    return typestore().fielddefs[msgtype][1]


@lru_cache(maxsize=None)
def _tree(msgtype: str) -> tuple[tuple[str, Any], ...]:
    """The fields of ``msgtype`` in wire order: ``(name, code)``, code a struct code, ``"s"``
    (string), ``"D"`` (float64 sequence) or the tree of a nested message."""
    from rosbags.typesys.base import Nodetype

    out: list[tuple[str, Any]] = []
    for name, (nodetype, detail) in _fielddefs(msgtype):
        if nodetype == Nodetype.BASE and detail[0] == "string":
            out.append((name, "s"))
        elif nodetype == Nodetype.BASE and detail[0] in _PRIMITIVES:
            out.append((name, _PRIMITIVES[detail[0]]))
        elif nodetype == Nodetype.NAME:
            out.append((name, _tree(detail)))
        elif nodetype == Nodetype.SEQUENCE and detail[0] == (Nodetype.BASE, ("float64", 0)):
            out.append((name, "D"))
        else:
            raise BagError(f"{msgtype}: field {name!r} has a type the CDR encoder does not "
                           f"support: {(nodetype, detail)!r}")
    return tuple(out)


def _codes(tree: tuple) -> list[str]:
    """Leaf codes of a tree in wire order (XCDR1 plain: a nested message is just its fields)."""
    return [c for _, code in tree for c in (_codes(code) if isinstance(code, tuple) else [code])]


def _flatten(values: Mapping[str, Any], tree: tuple, out: list) -> list:
    """Append the leaf values of ``values`` along ``tree``; a nested message is a mapping or,
    when made of numbers only (Vector3), a sequence in field order."""
    for name, code in tree:
        value = values[name]
        if not isinstance(code, tuple):
            out.append(value)
        elif isinstance(value, (dict, Mapping)):
            _flatten(value, code, out)
        else:
            if len(value) != len(code):
                raise BagError(f"field {name!r}: {len(code)} values expected, got {len(value)}")
            out.extend(value)
    return out


class _Run:
    """Consecutive primitive leaves: one struct per alignment of the run's start (pos % 8)."""

    def __init__(self, codes: list[str]) -> None:
        self.codes = codes
        self.n = len(codes)
        self._structs: dict[int, struct.Struct] = {}

    def struct_at(self, pos: int) -> struct.Struct:
        mod = pos % 8
        st = self._structs.get(mod)
        if st is None:
            fmt, p = "<", mod
            for code in self.codes:
                size = struct.calcsize(code)
                fmt += "x" * ((-p) % size) + code
                p += (-p) % size + size
            st = self._structs[mod] = struct.Struct(fmt)
        return st


@lru_cache(maxsize=None)
def _plan(msgtype: str) -> tuple[tuple, tuple]:
    """The field tree of ``msgtype`` and its leaves with consecutive primitives grouped into a
    :class:`_Run` (strings and sequences stay single codes)."""
    tree = _tree(msgtype)
    plan: list = []
    run: list[str] = []
    for code in _codes(tree):
        if code in ("s", "D"):
            if run:
                plan.append(_Run(run))
                run = []
            plan.append(code)
        else:
            run.append(code)
    if run:
        plan.append(_Run(run))
    return tree, tuple(plan)


def encode_message(msgtype: str, values: Mapping[str, Any]) -> bytes:
    """CDR (little endian, plain) of a message of numbers, strings, float64 sequences and
    nested such messages; deserializes (rclpy) to the same message, byte-identical to rosbags
    serialization (rclpy leaves its padding bytes uninitialised; here they are 0). Tested.

    Args:
        msgtype: registered type name, e.g. ``msg_defs/msg/FollowerStatus``.
        values: field -> value, nested messages as mappings (or number sequences, e.g. a
            Vector3 as ``[x, y, z]``), ``header`` as ``{"stamp": {"sec", "nanosec"},
            "frame_id"}``; numbers as struct packs them, strings as ``str``.

    Raises:
        KeyError: a field is missing; BagError: a field type is not supported.
    """
    tree, plan = _plan(msgtype)
    leaves = _flatten(values, tree, [])
    parts = [CDR_LE]
    pos = i = 0
    for item in plan:
        if item.__class__ is _Run:
            st = item.struct_at(pos)
            parts.append(st.pack(*leaves[i:i + item.n]))
            pos += st.size
            i += item.n
            continue
        value = leaves[i]
        i += 1
        if item == "s":
            raw, pos = _cdr_string(value, pos)
            parts.append(raw)
            continue
        arr = np.asarray(value, dtype="<f8").ravel()
        pad = (-pos) % 4
        parts.append(b"\x00" * pad + _U32.pack(arr.size))
        pos += pad + 4
        if arr.size:
            parts.append(_pad8(pos) + arr.tobytes())
            pos += (-pos) % 8 + 8 * arr.size
    return b"".join(parts)


def encode_status(fields: Mapping[str, Any], ns: int, frame_id: str = "map") -> bytes:
    """CDR of a ``msg_defs/FollowerStatus`` of normalised fields
    (:func:`formation_ctrl.bag.status_fields`) with stamp ``ns``."""
    sec, nsec = split_ns(ns)
    return encode_message(STATUS_TYPE, {**fields, "header": {
        "stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}})


def _rows(raws: Sequence[bytes]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Group messages by length: list of (indices, (n, size) uint8 array)."""
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=len(raws))
    out = []
    for size in np.unique(lengths):
        idx = np.flatnonzero(lengths == size)
        buf = b"".join(raws[i] for i in idx)
        out.append((idx, np.frombuffer(buf, dtype=np.uint8).reshape(len(idx), int(size))))
    return out


def _u32(rows: np.ndarray, off: int | np.ndarray) -> np.ndarray:
    if np.isscalar(off):
        return np.ascontiguousarray(rows[:, off:off + 4]).view("<u4")[:, 0].astype(np.int64)
    r = np.arange(rows.shape[0])[:, None]
    cols = np.asarray(off)[:, None] + np.arange(4)[None, :]
    return np.ascontiguousarray(rows[r, cols]).view("<u4")[:, 0].astype(np.int64)


def _f64(rows: np.ndarray, off: np.ndarray, n: int) -> np.ndarray:
    """``(m, n)`` float64 read at per-row byte offsets ``off`` (``(m,)``)."""
    out = np.empty((rows.shape[0], n))
    for o in np.unique(off):
        sel = off == o
        out[sel] = np.ascontiguousarray(rows[sel, o:o + 8 * n]).view("<f8")
    return out


def decode_stamped(raws: Sequence[bytes], n_doubles: int, child_frame: bool = False,
                   skip_doubles: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Bulk decode of little-endian CDR messages ``Header [string] float64[...]``.

    12-24 times faster than rosbags' ``deserialize_cdr`` per message plus the array conversion
    (``scripts/bench_bag_read.py``, see the module docstring); gives exactly what rosbags decodes.

    Args:
        raws: serialized messages (with the 4-byte encapsulation header).
        n_doubles: number of float64 to return after the header (7 pose, 6 twist).
        child_frame: a second string follows the header (Odometry's child_frame_id).
        skip_doubles: float64 to skip before them (Odometry twist: 7 + 36).

    Returns:
        ``(stamps_ns (m,) int64, values (m, n_doubles))``.

    Raises:
        BagError: big-endian or truncated messages.
    """
    m = len(raws)
    stamps = np.empty(m, dtype=np.int64)
    values = np.empty((m, n_doubles))
    for idx, rows in _rows(raws):
        if rows.shape[1] < 16 or np.any(rows[:, 1] != 1):
            raise BagError("message is not little-endian CDR or is truncated")
        sec = np.ascontiguousarray(rows[:, 4:8]).view("<i4")[:, 0].astype(np.int64)
        nsec = _u32(rows, 8)
        pos = 8 + 4 + _u32(rows, 12)                  # payload offset after frame_id
        if child_frame:
            pos = pos + (-pos) % 4
            if np.any(pos + 8 > rows.shape[1]):
                raise BagError("truncated message (child_frame_id)")
            pos = pos + 4 + _u32(rows, pos + 4)
        pos = pos + (-pos) % 8 + 8 * skip_doubles
        off = pos + 4
        if np.any(off + 8 * n_doubles > rows.shape[1]):
            raise BagError("truncated message (shorter than its fixed fields)")
        stamps[idx] = sec * NS_PER_S + nsec
        values[idx] = _f64(rows, off, n_doubles)
    return stamps, values

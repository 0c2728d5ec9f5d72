"""Fixed-layout little-endian CDR: fast encoders and a bulk numpy decoder.

The encoders write ``PoseStamped``, ``TwistStamped`` (and the header-plus-float64 command
types), ``Odometry``, ``Clock`` and ``String`` byte-identical to rosbags/rclpy serialization
(tested); the writer uses them because building a rosbags message object per sample costs more
than the whole bag.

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
from typing import Sequence

import numpy as np

from formation_ctrl.bag.messages import split_ns
from formation_ctrl.bag.types import BagError

CDR_LE = b"\x00\x01\x00\x00"


def _cdr_string(text: str, pos: int) -> tuple[bytes, int]:
    """CDR bytes of a string starting at payload offset ``pos`` (4-aligned), and the new pos."""
    raw = text.encode() + b"\x00"
    pad = (-pos) % 4
    return b"\x00" * pad + struct.pack("<I", len(raw)) + raw, pos + pad + 4 + len(raw)


def _cdr_header(ns: int, frame_id: str) -> tuple[bytes, int]:
    sec, nsec = split_ns(ns)
    s, pos = _cdr_string(frame_id, 8)
    return struct.pack("<iI", sec, nsec) + s, pos


def _pad8(pos: int) -> bytes:
    return b"\x00" * ((-pos) % 8)


def encode_pose_stamped(pose: np.ndarray, ns: int, frame_id: str = "map") -> bytes:
    """CDR of a PoseStamped (byte-identical to rosbags/rclpy serialization)."""
    head, pos = _cdr_header(ns, frame_id)
    return CDR_LE + head + _pad8(pos) + struct.pack("<7d", *np.asarray(pose, float).reshape(7))


def encode_header_doubles(values: np.ndarray, ns: int, frame_id: str) -> bytes:
    """CDR of a message made of a std_msgs/Header and float64 fields only."""
    values = np.asarray(values, float).ravel()
    head, pos = _cdr_header(ns, frame_id)
    return CDR_LE + head + _pad8(pos) + struct.pack(f"<{len(values)}d", *values)


def encode_twist_stamped(twist: np.ndarray, ns: int, frame_id: str = "base_link") -> bytes:
    """CDR of a TwistStamped."""
    return encode_header_doubles(np.asarray(twist, float).reshape(6), ns, frame_id)


def encode_command(kind: str, command: np.ndarray, ns: int, frame_id: str) -> bytes:
    """CDR of the command message of ``kind`` (see :mod:`formation_ctrl.commands` packing)."""
    c = np.asarray(command, float).reshape(6)
    if kind == "drive":
        from formation_ctrl.commands import drive_fields     # (commands imports this package)
        return encode_header_doubles(drive_fields(c), ns, frame_id)
    return encode_header_doubles(c, ns, frame_id)   # TwistStamped / WrenchStamped


def encode_odometry(pose: np.ndarray, twist: np.ndarray, ns: int, frame_id: str = "map",
                    child_frame_id: str = "base_link") -> bytes:
    """CDR of an Odometry with zero covariances (pose in frame_id, twist in child frame)."""
    head, pos = _cdr_header(ns, frame_id)
    child, pos = _cdr_string(child_frame_id, pos)
    zeros36 = b"\x00" * (36 * 8)
    return (CDR_LE + head + child + _pad8(pos)
            + struct.pack("<7d", *np.asarray(pose, float).reshape(7)) + zeros36
            + struct.pack("<6d", *np.asarray(twist, float).reshape(6)) + zeros36)


def encode_clock(ns: int) -> bytes:
    """CDR of a rosgraph_msgs/Clock."""
    return CDR_LE + struct.pack("<iI", *split_ns(ns))


def encode_string(text: str) -> bytes:
    """CDR of a std_msgs/String."""
    return CDR_LE + _cdr_string(text, 0)[0]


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
        stamps[idx] = sec * 1_000_000_000 + nsec
        values[idx] = _f64(rows, off, n_doubles)
    return stamps, values

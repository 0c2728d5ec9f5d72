"""Scripted inputs for follower tests: what a careless or hostile sender does to a pose, a
minimal straight-line world, and where a test finds MCAP records."""

from __future__ import annotations

import math
import struct

import numpy as np

BAD_POSES = ("nan", "inf", "zero_quat", "unnormalised", "frame", "jump", "backwards", "repeat",
             "future")


def bad_pose(kind: str, pose: np.ndarray, k: int, dt_ns: int) -> tuple[np.ndarray, int, str]:
    """``(pose, stamp ns, frame_id)`` of step k spoiled in one way (``kind`` of BAD_POSES)."""
    bad, stamp, frame = np.array(pose, float), k * dt_ns, "map"
    if kind == "nan":
        bad[0] = math.nan
    elif kind == "inf":
        bad[1] = math.inf
    elif kind == "zero_quat":
        bad[3:7] = 0.0
    elif kind == "unnormalised":
        bad[3:7] *= 3.0
    elif kind == "jump":
        bad[0] += 100.0
    elif kind == "backwards":
        stamp = (k - 20) * dt_ns
    elif kind == "repeat":
        stamp = (k - 1) * dt_ns
    elif kind == "future":
        stamp = 10**9 * dt_ns
    elif kind == "frame":
        frame = "odom"
    return bad, stamp, frame


def chunk_offsets(buf: bytes) -> list[int]:
    """Byte offsets of the chunk records of an MCAP file's bytes (up to the data end)."""
    pos, out = 8, []
    while pos + 9 <= len(buf):
        op, ln = buf[pos], struct.unpack_from("<Q", buf, pos + 1)[0]
        if op == 0x06:
            out.append(pos)
        if op in (0x0F, 0x02):
            break
        pos += 9 + ln
    return out


DT = 0.01                 # s, the scripted world's step
DT_NS = 10_000_000
LEADER_SPEED = 25.0       # m/s


def straight(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Leader and follower poses at step k: both driving +x, the follower 10 m behind."""
    from formation_ctrl.pose import from_planar
    x = LEADER_SPEED * k * DT
    return from_planar([x, 0.0, 0.0]), from_planar([x - 10.0, 0.0, 0.0])


class MiniWorld:
    """The leader drives straight at 25 m/s; the follower moves with its own commands."""

    def __init__(self) -> None:
        self.own = np.array([-14.0, 0.0, 0.0])

    def leader(self, k: int) -> np.ndarray:
        from formation_ctrl.pose import from_planar
        return from_planar([LEADER_SPEED * k * DT, 0.0, 0.0])

    def own_pose(self) -> np.ndarray:
        from formation_ctrl.pose import from_planar
        return from_planar(self.own)

    def step(self, speed: float, yaw_rate: float) -> None:
        """Move the follower by its command (m/s, rad/s) held over one step."""
        from formation_ctrl.geometry import unicycle_arc
        self.own = np.asarray(unicycle_arc(self.own, speed, yaw_rate, DT), dtype=float)

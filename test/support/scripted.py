"""Scripted inputs for follower tests: what a careless or hostile sender does to a pose, a
minimal straight-line world, a scripted unicycle leader and a kinematic follower behind it,
and where a test finds MCAP records."""

from __future__ import annotations

import math
import struct
from typing import Any, Callable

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


def drive(segments: list[tuple[float, float, float]], start=(0.0, 0.0, 0.0),
          dt: float = 0.02) -> np.ndarray:
    """Planar leader poses ``(m, 3)`` of a unicycle, exact arcs: segments of (duration s, surge
    m/s, yaw rate rad/s) sampled every ``dt`` (s)."""
    x, y, psi = start
    out = [(x, y, psi)]
    for duration, u, r in segments:
        for _ in range(round(duration / dt)):
            if abs(r) < 1e-12:
                x, y = x + u * dt * math.cos(psi), y + u * dt * math.sin(psi)
            else:
                x += u / r * (math.sin(psi + r * dt) - math.sin(psi))
                y -= u / r * (math.cos(psi + r * dt) - math.cos(psi))
            psi += r * dt
            out.append((x, y, psi))
    return np.array(out)


def follow_kinematically(command: Callable[[int, np.ndarray, tuple], tuple[np.ndarray, Any]],
                         leader: np.ndarray, start: tuple[float, float, float], dt: float
                         ) -> tuple[np.ndarray, list]:
    """A unicycle follower from ``start`` [x, y, psi] behind scripted leader poses ``(m, 3)``:
    ``command(k, leader pose, own state) -> (twist (6,), status)`` each step, the surge and yaw
    rate held over ``dt`` (Euler); (own states ``(m, 3)``, statuses)."""
    x, y, psi = start
    own, statuses = [], []
    for k, lead in enumerate(leader):
        cmd, status = command(k, lead, (x, y, psi))
        statuses.append(status)
        own.append((x, y, psi))
        v, w = cmd[0], cmd[5]
        x, y, psi = x + v * dt * math.cos(psi), y + v * dt * math.sin(psi), psi + w * dt
    return np.array(own), statuses

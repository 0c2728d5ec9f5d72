"""Prediction of a stale reference pose to the time it is used (ROS-free).

Over a slow or lossy link the newest leader (or virtual-leader) pose a follower holds is older
than its own pose. Using it as if it were current makes the follower lag by speed x age (several
metres at 25 m/s and 100 ms). :class:`ReferencePredictor` extrapolates the reference from its last
two samples to the own pose's stamp with a constant-speed, constant-turn-rate model (exact arc on
the course angle, so a drifting car's sideslip is respected; constant vertical speed in 3-D).
Stamps come from the same world clock on both streams, so no clock synchronisation is needed.
The horizon is capped (``max_horizon``); beyond it the stale-reference watchdog brakes anyway.
"""

from __future__ import annotations

import math

import numpy as np

from formation_ctrl.pose import quat_to_euler, euler_to_quat


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class ReferencePredictor:
    """Keeps the recent samples of one reference pose stream and gives its pose at a stamp.

    The pose at ``stamp`` is extrapolated from the two newest samples not newer than ``stamp``:
    a follower working through a backlog of its own poses must see the reference as it was then,
    not a newer one (that inconsistency alone would look like a jump of speed x lag).
    """

    def __init__(self, max_horizon: float = 0.5, keep: int = 64) -> None:
        self.max_horizon = max_horizon
        self.keep = keep
        self.samples: list[tuple[int, np.ndarray]] = []   # (stamp ns, pose (7,)), increasing

    def add(self, stamp_ns: int, pose: np.ndarray) -> None:
        """Record an accepted sample (stamps increasing)."""
        self.samples.append((stamp_ns, np.asarray(pose, float)))
        if len(self.samples) > self.keep:
            del self.samples[:-self.keep]

    def predict(self, stamp_ns: int) -> np.ndarray:
        """The reference pose ``(7,)`` at ``stamp_ns``."""
        i = len(self.samples) - 1
        while i > 0 and self.samples[i][0] > stamp_ns:
            i -= 1
        t1, p1 = self.samples[i]
        age = min((stamp_ns - t1) * 1e-9, self.max_horizon)
        if age <= 0.0 or i == 0:
            return p1
        t0, p0 = self.samples[i - 1]
        h = (t1 - t0) * 1e-9
        if h <= 0.0:
            return p1
        chord = p1[:3] - p0[:3]
        e0, e1 = quat_to_euler(p0[3:7]), quat_to_euler(p1[3:7])
        rate = _wrap(e1[2] - e0[2]) / h
        half = 0.5 * rate * h                      # the chord of an arc is shorter than the arc
        arc = half / math.sin(half) if abs(half) > 1e-9 else 1.0
        speed = math.hypot(chord[0], chord[1]) / h * arc
        course = math.atan2(chord[1], chord[0]) + 0.5 * rate * h   # course at t1
        if abs(rate) > 1e-9:
            dx = speed / rate * (math.sin(course + rate * age) - math.sin(course))
            dy = -speed / rate * (math.cos(course + rate * age) - math.cos(course))
        else:
            dx, dy = speed * age * math.cos(course), speed * age * math.sin(course)
        out = p1.copy()
        out[0] += dx
        out[1] += dy
        out[2] += chord[2] / h * age
        out[3:7] = euler_to_quat(e1[0], e1[1], e1[2] + rate * age)
        return out

"""Validation of every pose a follower receives (ROS-free).

A follower must survive what real links and sensors deliver. :class:`PoseGuard` rejects, with a
reason, a pose that is non-finite or absurd, has a zero or badly unnormalised quaternion, the
wrong frame, a stamp going backwards or repeating, a stamp ahead of the receiver's own clock by
more than ``future_tolerance`` (so one spoofed future stamp cannot lock out the genuine stream:
"future" is measured against the receiver's clock, not against the last accepted stamp), or a
jump that no vehicle can make in the elapsed time. A slightly unnormalised quaternion (|q| within
``quat_tolerance`` of 1) is normalised and accepted.
"""

from __future__ import annotations

import math

import numpy as np

from formation_ctrl.params import MAX_VEHICLE_SPEED

MAX_ABS_POSITION = 1e6     # m: anything beyond is absurd for this simulation
MAX_SPEED = MAX_VEHICLE_SPEED   # m/s: a jump faster than this between two stamps is rejected
JUMP_ALLOWANCE = 5.0       # m: slack added to MAX_SPEED * elapsed
REANCHOR_AFTER = 10        # consecutive jump rejections after which the new position is believed


class PoseGuard:
    """Checks one pose stream (one vehicle seen by one follower)."""

    def __init__(self, name: str, frame_id: str = "map", quat_tolerance: float = 0.1,
                 future_tolerance_ns: int = 500_000_000) -> None:
        self.name = name
        self.frame_id = frame_id
        self.quat_tolerance = quat_tolerance
        self.future_tolerance_ns = future_tolerance_ns
        self.last_ns: int | None = None
        self.last_pose: np.ndarray | None = None
        self.rejected = 0
        self.jumps = 0

    def check(self, stamp_ns: int, frame_id: str, pose: np.ndarray,
              now_ns: int | None = None) -> tuple[np.ndarray | None, str | None]:
        """Return ``(pose, None)`` (normalised) if acceptable, else ``(None, reason)``.

        ``now_ns``: the receiver's clock in the stamps' time base (ROS time, ns); None skips
        the future check (an offline replay of trusted stamps)."""
        problem = self._problem(stamp_ns, frame_id, pose)
        if problem is None and now_ns is not None and stamp_ns - now_ns > self.future_tolerance_ns:
            problem = (f"stamp {1e-9 * (stamp_ns - now_ns):.2f} s ahead of the receiver's clock "
                       f"(tolerance {1e-9 * self.future_tolerance_ns:g} s)")
        if problem:
            self.rejected += 1
            return None, problem
        norm = _norm(pose[3:7])
        if abs(norm - 1.0) > 1e-12:   # leave a unit quaternion bit-exact (offline == DDS)
            pose = np.concatenate([pose[:3], pose[3:7] / norm])
        self.last_ns, self.last_pose = stamp_ns, pose
        return pose, None

    def _problem(self, stamp_ns: int, frame_id: str, pose: np.ndarray) -> str | None:
        if frame_id != self.frame_id:
            return f"frame_id '{frame_id}' is not '{self.frame_id}'"
        values = pose.tolist()          # scalar checks: numpy's per-call cost dominates here
        if not all(map(math.isfinite, values)):
            return "non-finite value"
        if max(abs(c) for c in values[:3]) > MAX_ABS_POSITION:
            return f"position beyond {MAX_ABS_POSITION:g} m"
        norm = _norm(values[3:7])
        if norm < 1e-9:
            return "zero quaternion"
        if abs(norm - 1.0) > self.quat_tolerance:
            return f"quaternion norm {norm:.3g} is not 1"
        if self.last_ns is not None:
            if stamp_ns == self.last_ns:
                return "repeated stamp"
            if stamp_ns < self.last_ns:
                return "stamp went backwards"
            elapsed = 1e-9 * (stamp_ns - self.last_ns)
            last = self.last_pose
            jump = math.sqrt((values[0] - last[0]) ** 2 + (values[1] - last[1]) ** 2
                             + (values[2] - last[2]) ** 2)
            if jump > MAX_SPEED * elapsed + JUMP_ALLOWANCE:
                self.jumps += 1
                if self.jumps <= REANCHOR_AFTER:
                    return f"jump of {jump:.1f} m in {elapsed:.3f} s"
        self.jumps = 0
        return None


def _norm(values) -> float:
    """Euclidean norm of a short vector (m or unitless)."""
    return math.sqrt(sum(float(c) * float(c) for c in values))

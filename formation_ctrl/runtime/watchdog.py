"""Stale-reference watchdog of a follower (ROS-free).

A follower whose reference pose (leader, or a virtual leader) is older than ``timeout`` seconds
relative to its own pose stops using the controller and brakes: the commanded surge speed ramps
down at ``brake_decel`` m/s² to 0 (from either side: a reversing vehicle brakes too) and the
turn rate is zeroed (car: drive deceleration, straight
wheels; fully actuated body: no force). Braking starts on the first own pose after the timeout, so
within ``timeout + dt`` of the last good reference (default 0.3 s + one step, inside the 0.5 s
bound). When the reference returns, the controller takes over again and its speed command is
rate-limited to ``resume_accel`` m/s² relative to the braking command until it has caught up, so
the vehicle does not jump.

Zeroing the turn rate while braking keeps a kinematic follower's heading equal to the controller's
internal heading filter, which is not stepped meanwhile, so the controller resumes consistently.
"""

from __future__ import annotations

import numpy as np


class ReferenceWatchdog:
    """Decides, per step, between the controller's command and a braking command."""

    def __init__(self, timeout: float = 0.3, brake_decel: float = 3.0,
                 resume_accel: float = 3.0) -> None:
        self.timeout = timeout
        self.brake_decel = brake_decel
        self.resume_accel = resume_accel
        self.last: np.ndarray | None = None
        self.stale = False
        self.resuming = False

    def is_stale(self, own_ns: int, reference_ns: list[int]) -> bool:
        """True if any reference stamp is more than ``timeout`` older than the own stamp."""
        return any(own_ns - ns > self.timeout * 1e9 for ns in reference_ns)

    def braking(self, kind: str, dt: float) -> np.ndarray:
        """The braking command for one step of ``dt`` s after the last command sent."""
        last = np.zeros(6) if self.last is None else self.last
        cmd = np.zeros(6)
        if kind == "twist":
            step = self.brake_decel * dt            # towards 0 from either side (reverse)
            cmd[0] = max(0.0, last[0] - step) if last[0] >= 0 else min(0.0, last[0] + step)
        elif kind == "drive":
            cmd[0] = -self.brake_decel if self._moving else 0.0
        self.stale = True
        return self._sent(cmd)

    def passthrough(self, kind: str, command: np.ndarray, dt: float) -> np.ndarray:
        """The controller's command, speed-rate-limited right after a stale period."""
        if self.stale:
            self.stale, self.resuming = False, True
        cmd = np.array(command, dtype=float)
        if self.resuming and kind == "twist" and self.last is not None:
            step = self.resume_accel * dt
            limited = min(cmd[0], self.last[0] + step)
            self.resuming = limited < cmd[0]
            cmd[0] = limited
        else:
            self.resuming = False
        return self._sent(cmd)

    _moving = True

    def observe_speed(self, speed: float) -> None:
        """Own surge speed estimate (m/s), so a braking car stops at 0 instead of reversing."""
        self._moving = speed > 0.05

    def _sent(self, cmd: np.ndarray) -> np.ndarray:
        self.last = cmd
        return cmd

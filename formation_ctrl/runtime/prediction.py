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

from formation_ctrl.geometry import unicycle_arc, unicycle_arc_floats, wrap
from formation_ctrl.pose import euler_to_quat, quat_to_euler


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

    def body_twist(self) -> np.ndarray:
        """Body twist ``(6,)`` [u, 0, w, 0, 0, r] of the newest motion (m/s, rad/s; zero with
        fewer than two samples): the constant-turn model the extrapolation uses, as a velocity."""
        out = np.zeros(6)
        motion = _constant_turn(*self.samples[-2:]) if len(self.samples) >= 2 else None
        if motion is not None:
            out[0], out[5], _, out[2] = motion
        return out

    def predict(self, stamp_ns: int) -> np.ndarray:
        """The reference pose ``(7,)`` at ``stamp_ns``."""
        i = len(self.samples) - 1
        while i > 0 and self.samples[i][0] > stamp_ns:
            i -= 1
        t1, p1 = self.samples[i]
        age = min((stamp_ns - t1) * 1e-9, self.max_horizon)
        motion = _constant_turn(self.samples[i - 1], self.samples[i]) if i > 0 else None
        if age <= 0.0 or motion is None:
            return p1
        speed, rate, course, climb = motion
        moved = unicycle_arc(np.array([p1[0], p1[1], course]), speed, rate, age)
        roll, pitch, yaw = quat_to_euler(p1[3:7])
        out = p1.copy()
        out[0], out[1] = moved[0], moved[1]
        out[2] += climb * age
        out[3:7] = euler_to_quat(roll, pitch, yaw + rate * age)
        return out


def _constant_turn(first: tuple[int, np.ndarray], second: tuple[int, np.ndarray]
                   ) -> tuple[float, float, float, float] | None:
    """(speed m/s, turn rate rad/s, course at the second sample rad, climb m/s) of the
    constant-speed, constant-turn motion through two (stamp ns, pose) samples; None if the
    stamps do not increase. The course is the chord's direction turned by half the arc, so a
    drifting car's sideslip is kept; the chord of an arc is shorter than the arc."""
    (t0, p0), (t1, p1) = first, second
    h = (t1 - t0) * 1e-9
    if h <= 0.0:
        return None
    chord = p1[:3] - p0[:3]
    rate = wrap(quat_to_euler(p1[3:7])[2] - quat_to_euler(p0[3:7])[2]) / h
    half = 0.5 * rate * h
    arc = half / math.sin(half) if abs(half) > 1e-9 else 1.0
    speed = math.hypot(chord[0], chord[1]) / h * arc
    return speed, rate, math.atan2(chord[1], chord[0]) + half, chord[2] / h


class OwnMotionPredictor:
    """Smith predictor of the follower's own pose over the control loop's transport delay.

    Across a slow link the own pose a follower measures is ``m`` steps old when it arrives, and
    the command it sends now is applied ``u`` steps later: the loop sees a round trip of
    ``m + u`` steps, and the NN adaptation (which assumes the command acts on the next step)
    diverges beyond a few. The follower knows every command it sent and, per command, the world
    step from which it applies; this class replays them from the measured pose to the step at
    which the new command will act, so the controller works on the pose the vehicle will have
    then (the classic Smith-predictor structure, for the kinematic vehicle model the world uses).

    Model: the body twist ``[vx, vy, vz, wx, wy, wz]`` of the command in force is held over each
    step. The planar part (surge, sway, yaw rate) is integrated with the exact arc
    (:func:`formation_ctrl.geometry.unicycle_arc`, as the kinematic world does); heave adds
    ``vz dt``; roll and pitch are kept (the predictor is for planar and level-flight vehicles).
    Before the first recorded command the vehicle is assumed to move with ``prior`` (the follower
    sets it to its measured motion when it starts: a follower restarted mid-run does not know what
    its predecessor or the world's failsafe commanded). A lost command makes the prediction wrong
    for the steps it covered; the error is
    bounded by the change of consecutive commands and is removed by the next measurement.
    """

    def __init__(self, dt: float, keep: int = 512) -> None:
        self.dt = dt
        self.keep = keep
        self.commands: list[tuple[int, np.ndarray]] = []    # (first step applied, twist (6,))
        self.prior = np.zeros(6)    # twist in force before the first recorded command

    def record(self, apply_step: int, command: np.ndarray) -> None:
        """The command just sent, in force from world step ``apply_step`` on."""
        while self.commands and self.commands[-1][0] >= apply_step:
            self.commands.pop()                      # superseded before it was applied
        self.commands.append((apply_step, np.asarray(command, float).copy()))
        if len(self.commands) > self.keep:
            del self.commands[:-self.keep]

    def in_force(self, step: int) -> np.ndarray:
        """The twist the world applies over step ``step`` (the newest one recorded for it;
        ``prior`` before the first)."""
        for first, command in reversed(self.commands):
            if first <= step:
                return command
        return self.prior

    def predict(self, pose: np.ndarray, from_step: int, to_step: int) -> np.ndarray:
        """Pose ``(7,)`` at step ``to_step`` from the measured ``pose`` of step ``from_step``."""
        out = np.asarray(pose, float).copy()
        if to_step <= from_step:
            return out
        roll, pitch, yaw = quat_to_euler(out[3:7])
        x, y, psi, z = float(out[0]), float(out[1]), float(yaw), float(out[2])
        dt = self.dt
        for step in range(from_step, to_step):
            u, v, w, _, _, r = self.in_force(step).tolist()
            x, y, psi = unicycle_arc_floats(x, y, psi, u, r, dt, v)
            z += w * dt
        out[0], out[1], out[2] = x, y, z
        out[3:7] = euler_to_quat(roll, pitch, psi)
        return out


class LinkClock:
    """World-step arithmetic of delay compensation: which world step a command sent now acts on.

    The real-time world publishes the poses of step k at ``origin + k dt`` (``origin``: the
    system time of step 0, published once on ``/formation/time_origin``) and applies over step k
    the newest command that reached it before ``origin + (k + 1) dt``. A command sent at system
    time ``w`` therefore acts from step ``floor((w + uplink - origin) / dt)``.

    The uplink delay is a parameter, or (``uplink_ns=None``) taken equal to the measured
    downlink delay (links are symmetric unless told otherwise): the smallest of the recent
    ``arrival - origin - stamp`` samples, i.e. the link's own delay without the processing
    jitter on top. Needs host clocks synchronised to well under dt (NTP/PTP between hosts; the
    network-namespace hosts of the tests share the kernel clock).

    A world that fell behind its schedule (it stalled, and now publishes the missed steps one
    after the other to catch up) applies a command at the step it is at, not at the one the
    clock says: a pose that arrived more than one step later than the link's own delay tells
    how far behind it is, and the step is counted from that pose's arrival instead.
    """

    def __init__(self, dt_ns: int, uplink_ns: int | None = None, window: int = 100) -> None:
        self.dt_ns = dt_ns
        self.uplink_ns = uplink_ns
        self.window = window
        self.origin_ns: int | None = None
        self.downlink: list[int] = []
        self.newest: tuple[int, int] = (-1, 0)     # (stamp, arrival wall time) of the newest pose

    def set_origin(self, origin_ns: int) -> None:
        """System time (ns) at which the world published step 0."""
        self.origin_ns = origin_ns

    def arrival(self, stamp_ns: int, wall_ns: int) -> None:
        """A pose of world stamp ``stamp_ns`` arrived at system time ``wall_ns``."""
        if self.origin_ns is None:
            return
        if stamp_ns > self.newest[0]:
            self.newest = (stamp_ns, wall_ns)
        self.downlink.append(max(0, wall_ns - self.origin_ns - stamp_ns))
        if len(self.downlink) > self.window:
            del self.downlink[:-self.window]

    def downlink_ns(self) -> int:
        """Estimated one-way downlink delay (ns); 0 before the first sample."""
        return min(self.downlink) if self.downlink else 0

    def apply_stamp(self, answered_ns: int, wall_ns: int) -> int:
        """Stamp (ns) of the first world step a command sent at ``wall_ns`` acts on; the
        answered pose's own stamp when the origin is unknown (no compensation)."""
        if self.origin_ns is None:
            return answered_ns
        uplink = self.downlink_ns() if self.uplink_ns is None else self.uplink_ns
        step = (wall_ns - self.world_lag_ns(answered_ns) + uplink - self.origin_ns) // self.dt_ns
        return max(answered_ns, step * self.dt_ns)

    def world_lag_ns(self, answered_ns: int) -> int:
        """How far (ns) the world is behind its schedule, judged by the pose of stamp
        ``answered_ns`` if it is the newest: its lateness beyond the link's own delay when that
        exceeds one step, else 0."""
        stamp, arrival = self.newest
        if stamp != answered_ns or self.origin_ns is None:
            return 0
        late = arrival - self.origin_ns - stamp - self.downlink_ns()
        return late if late > self.dt_ns else 0

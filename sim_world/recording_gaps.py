"""Gaps in a leader recording and how they are bridged (ROS-free).

A gap is a time between two consecutive poses, inside the span a run uses, longer than
``max_gap`` (:func:`gap_threshold`: by default the longer of :data:`MAX_GAP` and
:data:`GAP_PERIODS` median periods, so a 1 Hz GNSS stream is not all gaps). The policy
(:func:`bridges`, applied by :func:`bridge_samples`) bridges it as a follower bridges a lost
pose stream: from the last pose before the gap the leader is dead-reckoned at its fitted
velocity (constant speed and turn rate, :func:`formation_ctrl.geometry.unicycle_arc`) for up to
``extrapolate`` s (formation-run: the vehicle class's ``max_extrapolation``), then held still
with zero velocity; in the last part of the gap it moves straight (position and heading
linearly) to the pose after the gap, arriving with it, no faster than the recording's own top
speed and yaw rate. The leader never jumps: a follower's input guard refuses a pose more than
7 m from the last one within a step, and in lockstep a refused pose stalls the run. A follower
behind a held leader comes to rest in its slot: the lockstep world publishes the held pose every
step, so this stands in for what a real follower's stale-reference watchdog does after its
``stale_timeout``. :func:`gap_warnings` words each gap for the user; ``strict`` recordings
refuse gaps instead (:mod:`sim_world.recorded_leader`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_ctrl.geometry import unicycle_arc
from sim_world.recording_motion import body_rates

MAX_GAP = 0.5       # s, longest time between two poses bridged by interpolation without a warning
GAP_PERIODS = 2.5   # ... or this many median periods of the recording, if longer
MAX_EXTRAPOLATION = 0.5   # s, dead-reckoning into a gap when no vehicle class says otherwise
REJOIN_SPEED = 0.05       # m/s, REJOIN_YAW_RATE rad/s: the slowest rejoin after a gap (a
REJOIN_YAW_RATE = 0.05    # recording that stands still has a top speed of its noise only)


@dataclass(frozen=True)
class Gap:
    """A time without poses inside the span a run uses: after the pose ``index`` stamped
    ``start`` s (after the first pose), ``length`` s to the next one."""

    index: int
    start: float
    length: float


def gap_threshold(stamps: np.ndarray, max_gap: float | None) -> float:
    """``max_gap`` (s), or by default the longer of :data:`MAX_GAP` and :data:`GAP_PERIODS`
    median periods of the stamps (ns)."""
    if max_gap is not None:
        return float(max_gap)
    return max(MAX_GAP, GAP_PERIODS * float(np.median(np.diff(stamps))) * 1e-9)


def find_gaps(stamps: np.ndarray, threshold: float) -> tuple[Gap, ...]:
    """The :class:`Gap` s of increasing stamps (ns) longer than ``threshold`` (s)."""
    step = np.diff(stamps) * 1e-9
    return tuple(Gap(int(i), float((stamps[i] - stamps[0]) * 1e-9), float(step[i]))
                 for i in np.flatnonzero(step > threshold))


def gap_text(gap: Gap, threshold: float) -> str:
    """``gap of L s without a pose after t = S s (the limit is X s)``."""
    return (f"gap of {gap.length:.3f} s without a pose after t = {gap.start:.3f} s (the limit "
            f"is {threshold:g} s)")


@dataclass(frozen=True)
class Bridge:
    """How a :class:`Gap` is bridged (s): ``reckoned`` dead-reckoned from the pose before it,
    then ``held`` still, then ``rejoin`` moving straight to the pose after it."""

    gap: Gap
    reckoned: float
    held: float
    rejoin: float


def bridges(rec: Any, extrapolate: float = MAX_EXTRAPOLATION,
            body: np.ndarray | None = None) -> list[Bridge]:
    """The :class:`Bridge` of every gap of a :class:`sim_world.recorded_leader.Recording` (module
    docstring): a rejoin long enough that the leader moves to the pose after the gap no faster
    than the recording's top speed and yaw rate (fitted, 99th percentile; at most the whole
    gap), dead-reckoning for up to ``extrapolate`` s before it, the rest held. ``body``: the
    fitted body velocities at the poses, if already computed."""
    if not rec.gaps:
        return []
    body = body_rates(rec.t, rec.pose, rec.pieces()) if body is None else body
    top_speed = max(float(np.percentile(np.hypot(body[:, 0], body[:, 1]), 99)), REJOIN_SPEED)
    top_rate = max(float(np.percentile(np.abs(body[:, 2]), 99)), REJOIN_YAW_RATE)
    out = []
    for g in rec.gaps:
        a, u, after = rec.pose[g.index], body[g.index], rec.pose[g.index + 1]
        reckoned = min(extrapolate, g.length)
        for _ in range(2):          # the rejoin starts where the dead-reckoning ends
            miss = after - unicycle_arc(a, u[0], u[2], reckoned, u[1])
            rejoin = min(g.length, max(math.hypot(miss[0], miss[1]) / top_speed,
                                       abs(miss[2]) / top_rate))
            reckoned = min(extrapolate, g.length - rejoin)
        out.append(Bridge(g, reckoned, g.length - reckoned - rejoin, rejoin))
    return out


def gap_warnings(rec: Any, extrapolate: float = MAX_EXTRAPOLATION) -> list[str]:
    """One line per gap of a recording ``rec``: where, how long, and how it is bridged."""
    return [f"leader bag {rec.bag}, topic {rec.topic}: {gap_text(b.gap, rec.max_gap)}: "
            f"bridged: the leader dead-reckoned {b.reckoned:.3f} s, held still {b.held:.3f} s, "
            f"then rejoined the recording in {b.rejoin:.3f} s (--strict refuses gaps)"
            for b in bridges(rec, extrapolate)]


def bridge_samples(b: Bridge, t: np.ndarray, poses: np.ndarray, body: np.ndarray,
            state: np.ndarray, nu: np.ndarray) -> None:
    """Overwrite the samples at times ``t`` (s) inside a gap in ``state`` / ``nu`` by its
    bridge: from the pose before it (``poses[0]`` [x, y, psi]) dead-reckoned with its body
    velocity ``body`` [u, v, r], held with zero velocity, then moved straight (position and
    heading linearly) to the pose after it, ``poses[1]``."""
    start, end = b.gap.start, b.gap.start + b.gap.length
    inside = (t > start) & (t < end)
    ahead = np.minimum(t[inside] - start, b.reckoned)
    bridged = unicycle_arc(np.broadcast_to(poses[0], (int(inside.sum()), 3)), body[0], body[2],
                           ahead, body[1])
    rate = np.where((t[inside] - start <= b.reckoned)[:, None], body, 0.0)
    if b.rejoin > 0:
        begin = end - b.rejoin
        moving = t[inside] > begin
        origin = unicycle_arc(poses[0], body[0], body[2], min(begin - start, b.reckoned),
                              body[1])
        step = (poses[1] - origin) / b.rejoin                   # m/s, m/s, rad/s (map)
        bridged[moving] = origin + np.outer(t[inside][moving] - begin, step)
        c, s = np.cos(bridged[moving, 2]), np.sin(bridged[moving, 2])
        rate[moving] = np.column_stack([c * step[0] + s * step[1], -s * step[0] + c * step[1],
                                        np.full(int(moving.sum()), step[2])])
    state[inside], nu[inside] = bridged, rate

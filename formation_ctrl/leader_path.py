"""The leader's travelled path and the slots on it (ROS-free): the geometry of the PATH_OFFSET
slot kind (a convoy's slot: along-path distance behind the leader and lateral offset from its
path), shared by the controllers that follow on the path and by the evaluation.

:class:`LeaderPath` is fed the leader's planar poses in time order and keeps its path as a
polyline with arc length ``S`` (m). The arc length is fixed at an anchor, the leader's position
when it last moved ``min_step`` from the previous anchor or turned by 45 deg; the newest pose is
the path's tip, at ``S_tip = S_anchor + (p - anchor) . h``: the step along h, the leader's
heading at the anchor (as long as it is within NEAR_ANCHOR x ``min_step`` of the anchor, 1.9
sigma of the noise the default step is made for, h follows its heading: it turns there; a
turn in place that close moves the tip by at most twice that), negative in reverse. A leader
standing at its anchor so jitters its tip by the noise along h (the distance, never negative,
with its sign following the noisy heading, swings it over 14 cm for 2 cm noise); one turning
in place away from the anchor keeps it; on a curve the projection misses ``1 - cos`` of the
turn over one step (0.03 % for 0.15 m on a 2 m radius). A forward anchor is a path point;
in reverse the path is taken back (points beyond the tip are dropped). So pose noise on a
standing leader moves nothing (a step of ``min_step``, 7 sigma of the noise, does not occur), a
robot turning in place stays at its arc length, and one that turned around drives a new path
from its turning point. Before its
first pose the path is the straight line behind the leader's first heading, so at the start of
a recording (or before the leader has driven the along-path distance) the slot is the rigid
body-offset slot of the same offset.

The slot of offset ``(x, y)`` (``x <= 0`` behind; m) is ``P(S_tip + x) + y n(S_tip + x)``: the
point of the path ``|x|`` behind the tip by arc length and ``y`` to the left of the path's
direction there. That direction is the chord of the path over ``+-w`` around the point (``w``
= ``smoothing``, shortened near the tip): on a circle the symmetric chord is parallel to the
tangent, so the slot is exact on straight lines and arcs; a corner (a robot that turned in
place) is rounded over ``2 w`` instead of flipping the lateral offset at once. ``x > 0`` (ahead
of the leader) continues along the leader's heading from the tip.

What this gives a follower: the slot moves along the path at the rate the tip does, which is
the leader's speed (a leader turning in place leaves its slots standing), plus ``|y|`` times
the turn rate of the path for a lateral offset; a rigid slot instead sweeps at ``|x| r``.
"""

from __future__ import annotations

import math

import numpy as np

from formation_ctrl.params import ParamSpec

MIN_STEP = 0.15          # m, default spacing of path points (7 sigma of 2 cm pose noise)
SMOOTHING = 0.5          # m, default half length of the chord that gives the path direction
NEAR_ANCHOR = 0.25       # of min_step: within, the heading of the anchor turns with the leader
BACK_CHORD = 1.0         # m, arc length whose chord gives the direction behind the path
TURN_ANCHOR = math.pi / 4   # rad: a turn of the leader by this fixes the arc length where it is
_TINY = 1e-9
SLOT_KINDS = ("rigid", "path")

# The slot-kind parameters of every scheme that offers path slots (one definition).
SLOT_PARAMETERS = (
    ParamSpec("slot.kind", "rigid", "slot of the offsets: rigid (leader body frame) or path "
              "(-x behind the leader along its travelled path, y left of it)",
              choices=SLOT_KINDS),
    ParamSpec("slot.path_step", MIN_STEP, "path slots: spacing of the leader's path points (m; "
              "above the pose noise, about 7 sigma)", 1e-3, 100.0),
    ParamSpec("slot.path_smoothing", SMOOTHING, "path slots: half length of the chord giving "
              "the path's direction (m; rounds a corner over twice this)", 0.0, 1000.0),
)


def path_step(pose_noise: float) -> float:
    """Spacing (m) of the path points for a leader with ``pose_noise`` (m, sigma per axis):
    7 sigma, at least :data:`MIN_STEP`, so the noise of a standing leader adds no point."""
    return max(MIN_STEP, 7.0 * float(pose_noise))


class LeaderPath:
    """The leader's travelled path (map frame, m), updated pose by pose (see module docstring).

    Args:
        min_step: a point is added when the leader is this far (m) ahead of the last one; above
            the pose noise (about 7 sigma), below the path's curvature radius.
        keep: arc length (m) of history kept behind the tip (at least the largest along-path
            distance plus ``smoothing``; older points are dropped).
    """

    def __init__(self, min_step: float = MIN_STEP, keep: float = 100.0) -> None:
        if not (min_step > 0.0 and keep > 0.0):
            raise ValueError(f"min_step ({min_step}) and keep ({keep}) must be > 0")
        self.min_step, self.keep = float(min_step), float(keep)
        self.points = np.empty((0, 2))          # retained path points (m, map)
        self.s = np.empty(0)                    # their arc length (m), strictly increasing
        self.start_direction = np.array([1.0, 0.0])   # leader heading at the first pose
        self.tip = np.zeros(2)                  # newest leader position (m)
        self.heading = 0.0                      # newest leader heading (rad)
        self.s_tip = 0.0                        # arc length of the tip (m)
        self.anchor = np.zeros(2)               # where the arc length was last fixed (m)
        self.anchor_s, self.anchor_heading = 0.0, 0.0   # its arc length (m), heading (rad)

    @property
    def empty(self) -> bool:
        return len(self.s) == 0

    def reset(self) -> None:
        """Forget the path (the next pose starts a new one)."""
        self.points, self.s = np.empty((0, 2)), np.empty(0)

    def update(self, leader: np.ndarray) -> None:
        """Add the leader's planar pose ``[x, y, psi]`` (m, m, rad, map); non-finite poses are
        ignored."""
        leader = np.asarray(leader, float)
        if not np.all(np.isfinite(leader[:3])):
            return
        p, psi = leader[:2].copy(), float(leader[2])
        self.tip, self.heading = p, psi
        if self.empty:
            self.start_direction = np.array([math.cos(psi), math.sin(psi)])
            self.points, self.s, self.s_tip = p[None, :], np.zeros(1), 0.0
            self.anchor, self.anchor_s, self.anchor_heading = p, 0.0, psi
            return
        d = p - self.anchor
        dist = float(math.hypot(d[0], d[1]))
        if dist < NEAR_ANCHOR * self.min_step:     # still at the anchor: it turns with it
            self.anchor_heading = psi
        h = self.anchor_heading
        along = float(d[0] * math.cos(h) + d[1] * math.sin(h))
        gear = 1.0 if along >= 0.0 else -1.0
        self.s_tip = self.anchor_s + along
        turned = abs(math.remainder(psi - self.anchor_heading, 2 * math.pi)) > TURN_ANCHOR
        if dist < self.min_step and not turned:
            return
        # fix the arc length here: a step of min_step, or a turn (the sign of the step from
        # the anchor must not flip with the heading: a robot turning in place stays where it is)
        self.anchor, self.anchor_s, self.anchor_heading = p, self.s_tip, psi
        keep = self.s < self.s_tip
        self.points, self.s = self.points[keep], self.s[keep]       # backed over: dropped
        if gear > 0.0 and (not len(self.s) or self.s_tip > self.s[-1] + _TINY):
            self.points = np.vstack([self.points, p])
            self.s = np.append(self.s, self.s_tip)
        old = np.searchsorted(self.s, self.s_tip - self.keep) - 1
        if old > 0 and len(self.s) - old >= 2:
            self.points, self.s = self.points[old:], self.s[old:]

    def _polyline(self) -> tuple[np.ndarray, np.ndarray]:
        """Arc lengths and points of the path up to the tip (retained points behind it + tip)."""
        behind = self.s < self.s_tip - _TINY
        return (np.append(self.s[behind], self.s_tip),
                np.vstack([self.points[behind].reshape(-1, 2), self.tip[None, :]]))

    def _back_direction(self) -> np.ndarray:
        """Direction of the path behind its oldest point: the chord of its anchored points
        over the first BACK_CHORD of arc length, blended with the leader's first heading by
        the chord's length over BACK_CHORD (a short chord, or a segment of ``min_step``,
        turns with the pose noise: 0.19 rad for 2 cm over 0.15 m); the first heading alone
        before there are two anchored points (a segment to the tip alone would turn with
        the noise)."""
        s, pts = self.s, self.points      # anchored points only (the tip jitters about them)
        if len(s) < 2:
            return self.start_direction
        end = min(float(s[-1]), float(s[0]) + BACK_CHORD)
        far = np.array([np.interp(end, s, pts[:, 0]), np.interp(end, s, pts[:, 1])])
        d = far - pts[0]
        n = math.hypot(d[0], d[1])
        if n <= _TINY:
            return self.start_direction
        w = min(1.0, n / BACK_CHORD)
        b = w * d / n + (1.0 - w) * self.start_direction
        return b / max(math.hypot(b[0], b[1]), _TINY)

    def at(self, sigma: np.ndarray) -> np.ndarray:
        """Points ``(k, 2)`` of the path at arc lengths ``sigma`` ``(k,)`` (m): interpolated on
        the polyline, straight back along its first segment before it, along the leader's
        heading beyond the tip."""
        return self._at(np.asarray(sigma, float).reshape(-1), *self._polyline())

    def _at(self, sigma: np.ndarray, s: np.ndarray, pts: np.ndarray) -> np.ndarray:
        out = np.empty((len(sigma), 2))
        out[:, 0] = np.interp(sigma, s, pts[:, 0])
        out[:, 1] = np.interp(sigma, s, pts[:, 1])
        before = sigma < s[0]
        if before.any():
            out[before] = pts[0] + (sigma[before] - s[0])[:, None] * self._back_direction()
        ahead = sigma > s[-1]
        if ahead.any():
            h = np.array([math.cos(self.heading), math.sin(self.heading)])
            out[ahead] = self.tip + (sigma[ahead] - s[-1])[:, None] * h
        return out

    def slots(self, offsets: np.ndarray, smoothing: float = SMOOTHING
              ) -> tuple[np.ndarray, np.ndarray]:
        """Slots and the path direction there for offsets ``(k, 2)`` [x along (<= 0 behind), y
        left] (m).

        Returns:
            ``(slots (k, 2), tangent (k, 2))``: positions (m, map) and unit direction of the
            path at the slots (the leader's heading where the chord is degenerate).

        Raises:
            ValueError: no pose yet.
        """
        if self.empty:
            raise ValueError("the leader's path has no pose yet")
        o = np.asarray(offsets, float).reshape(-1, 2)
        k = len(o)
        sigma = self.s_tip + o[:, 0]
        half = np.clip(np.minimum(float(smoothing), self.s_tip - sigma), 0.0, None)
        at = self._at(np.concatenate([sigma, sigma + half, sigma - half]), *self._polyline())
        chord = at[k:2 * k] - at[2 * k:]
        norm = np.hypot(chord[:, 0], chord[:, 1])
        tangent = np.empty((k, 2))
        ok = norm > _TINY
        tangent[ok] = chord[ok] / norm[ok, None]
        tangent[~ok] = math.cos(self.heading), math.sin(self.heading)
        slot = at[:k].copy()
        slot[:, 0] -= o[:, 1] * tangent[:, 1]
        slot[:, 1] += o[:, 1] * tangent[:, 0]
        return slot, tangent


def path_slot_series(leader: np.ndarray, offsets: np.ndarray, min_step: float = MIN_STEP,
                     smoothing: float = SMOOTHING) -> tuple[np.ndarray, np.ndarray]:
    """Slots ``(m, 2)`` and path directions ``(m, 2)`` along a time series: leader planar poses
    ``(m, 3)`` in time order and one offset ``(m, 2)`` per row (the evaluation's form)."""
    leader = np.asarray(leader, float).reshape(-1, 3)
    offsets = np.asarray(offsets, float).reshape(-1, 2)
    keep = float(np.max(-offsets[:, 0], initial=0.0)) + 2.0 * smoothing + 1.0
    path = LeaderPath(min_step, keep)
    slots, tangents = np.full((len(leader), 2), np.nan), np.full((len(leader), 2), np.nan)
    for i, (pose, off) in enumerate(zip(leader, offsets)):
        path.update(pose)
        if not path.empty:
            slots[i], tangents[i] = (a[0] for a in path.slots(off[None, :], smoothing))
    return slots, tangents

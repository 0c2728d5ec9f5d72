"""Synthetic leader recordings of the regimes real vehicles have, as rosbag2 bags (ROS-free).

For a :class:`formation_ctrl.vehicle_class.VehicleClass` and a regime (:data:`REGIMES`:
``start_from_rest``, ``stand_still``, ``turn_in_place``, ``creep``, ``corner``, ``reverse``,
``stop_and_go`` and the composite ``drive``), :func:`leader_motion` integrates a kinematically
feasible motion and :func:`make_recording` samples it as a pose stream with the noise, stamp
jitter, gaps and rate of a real localisation; :func:`write_recording` writes it as a rosbag2
bag (MCAP, Jazzy types) carrying ``nav_msgs/Odometry`` (``/odom``, frame ``odom``, child
``base_footprint``, as a nav2 TurtleBot publishes) or ``geometry_msgs/PoseStamped`` (frame
``map``), plus a ``/recording/info`` string (YAML: class, regime, rate, noise, gaps, seed).
The command-line front end is ``scripts/make_leader_recording.py``.

The motion is a unicycle [x, y, psi] with surge u and yaw rate r, integrated exactly over a
5 ms step (:func:`formation_ctrl.geometry.unicycle_arc`). The surge follows the programme's
speed within the class's acceleration / braking limits and speed range; the yaw rate follows
the programme within the class's yaw acceleration and its envelope
:meth:`~formation_ctrl.vehicle_class.VehicleClass.max_yaw_rate_at` (yaw-rate limit, minimum
turning radius, lateral acceleration, no yaw below a boat's steerage way). When a speed change
would leave the yaw rate outside the envelope, the speed is held until the yaw rate has come
down: a car does not brake to a stop in mid-corner, so it never turns tighter than its radius.
A differential drive is a unicycle; a car is the kinematic bicycle seen at its rear axle
(curvature bounded by 1 / R_min); a boat is a unicycle that cannot yaw without way on.

Everything is deterministic for a given seed (noise, jitter and log-time delays; the
programmes are fixed).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from formation_ctrl.geometry import unicycle_arc
from formation_ctrl.vehicle_class import VehicleClass

STEP = 0.005                      # s, integration step of the true motion
MAX_SEGMENT_STEPS = 400_000       # a segment lasting longer (2000 s) is a programme error
STAMP0_NS = 1_700_000_000_000_000_000   # header stamp of the first pose (ns)
MESSAGE_TYPES = {"odom": "nav_msgs/msg/Odometry", "pose": "geometry_msgs/msg/PoseStamped"}
DEFAULT_TOPICS = {"odom": "/odom", "pose": "/pose"}
INFO_TOPIC = "/recording/info"
CREEP_SPEEDS = (0.02, 0.035, 0.05)   # m/s


class RecordingSpecError(ValueError):
    """A recording cannot be made as asked (regime not possible for the class, bad rate...)."""


@dataclass(frozen=True)
class Segment:
    """One piece of a programme: go to ``speed`` (m/s, < 0 reverse) and ``yaw_rate`` (rad/s,
    clipped to the envelope), or turn by ``turn`` (rad) when given; then hold for ``hold`` s."""

    speed: float
    hold: float
    yaw_rate: float = 0.0
    turn: float | None = None


@dataclass(frozen=True)
class Motion:
    """The true motion at t = 0, STEP, ... (s): ``pose`` ``(M, 3)`` [x, y, psi] (m, m, rad,
    psi unwrapped), ``u`` and ``r`` ``(M,)`` (m/s, rad/s)."""

    t: np.ndarray
    pose: np.ndarray
    u: np.ndarray
    r: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def _approach(value: float, target: float, up: float, down: float) -> float:
    """``value`` moved toward ``target`` by at most ``up`` when its magnitude grows and
    ``down`` when it shrinks (through zero: first down to 0)."""
    if value == target:
        return value
    if value * target < 0 or abs(target) < abs(value):          # slowing (or reversing)
        step = min(down, abs(value)) if value else up
        toward = -math.copysign(step, value) if value else math.copysign(step, target)
        moved = value + toward
        return target if (target - value) * (target - moved) <= 0 else moved
    moved = value + math.copysign(up, target - value)
    return target if (target - value) * (target - moved) <= 0 else moved


def yaw_cap(cls: VehicleClass) -> Callable[[float], float]:
    """Scalar :meth:`~formation_ctrl.vehicle_class.VehicleClass.max_yaw_rate_at` (rad/s at
    speed u m/s), for the integration loop."""
    r_max, a_lat, radius = cls.max_yaw_rate, cls.max_lateral_acceleration, cls.min_turn_radius
    steer = 0.0 if cls.turns_in_place else cls.min_speed

    def cap(u: float) -> float:
        speed = abs(u)
        out = r_max if speed * r_max <= a_lat else a_lat / speed
        if radius > 0:
            out = min(out, speed / radius)
        if steer > 0 and speed < steer:
            out *= speed / steer
        return out
    return cap


def leader_motion(cls: VehicleClass, programme: list[Segment], u0: float = 0.0,
                  step: float = STEP) -> Motion:
    """Integrate a programme within the class's limits (module docstring), from the origin
    heading along x at initial speed ``u0`` (m/s).

    Raises:
        RecordingSpecError: a segment does not finish (its target cannot be reached).
    """
    u_max, u_min = cls.max_speed, -cls.max_reverse_speed
    dv_up, dv_down = cls.max_acceleration * step, cls.max_deceleration * step
    dr, alpha, r_max = cls.max_yaw_acceleration * step, cls.max_yaw_acceleration, cls.max_yaw_rate
    cap = yaw_cap(cls)
    psi = 0.0
    u, r = min(max(u0, u_min), u_max), 0.0
    rows = [(psi, u, r)]
    for seg in programme:
        target = min(max(seg.speed, u_min), u_max)
        psi0, held, turning = psi, 0.0, seg.turn is not None
        for _ in range(MAX_SEGMENT_STEPS):
            if turning:
                rest = seg.turn - (psi - psi0)
                r_cmd = math.copysign(min(r_max, math.sqrt(2 * alpha * abs(rest))), rest)
            else:
                r_cmd = seg.yaw_rate
            u_new = _approach(u, target, dv_up, dv_down)
            r_new = _yaw_step(r, r_cmd, cap(u_new), dr)
            if abs(r_new) > cap(u_new) + 1e-12:      # hold the speed until the turn allows it
                u_new = u
                r_new = _yaw_step(r, r_cmd, cap(u), dr)
            psi += 0.5 * (r + r_new) * step
            u, r = u_new, r_new
            rows.append((psi, u, r))
            if turning:
                turning = abs(seg.turn - (psi - psi0)) > 1e-3 or abs(r) > 2 * dr
                continue
            c = cap(u)
            if u == target and abs(r - min(max(r_cmd, -c), c)) <= dr:
                held += step
                if held >= seg.hold - 1e-9:
                    break
        else:
            raise RecordingSpecError(f"class {cls.name}: segment {seg} does not finish within "
                                     f"{MAX_SEGMENT_STEPS * step:g} s")
    psi_k, u_k, r_k = np.array(rows).T
    # the exact arc of each step from its start heading, with the step's mean u and r
    start = np.column_stack([np.zeros((len(rows) - 1, 2)), psi_k[:-1]])
    moved = unicycle_arc(start, 0.5 * (u_k[1:] + u_k[:-1]), 0.5 * (r_k[1:] + r_k[:-1]), step)
    xy = np.vstack([np.zeros((1, 2)), np.cumsum(moved[:, :2], axis=0)])
    return Motion(np.arange(len(rows)) * step, np.column_stack([xy, psi_k]), u_k, r_k)


def _yaw_step(r: float, r_cmd: float, cap: float, dr: float) -> float:
    """The yaw rate after one step toward ``r_cmd`` (clipped to +-cap) by at most dr; a rate
    already beyond the cap is clipped to it."""
    if abs(r) > cap:
        return math.copysign(cap, r)
    goal = min(max(r_cmd, -cap), cap)
    return min(max(r + min(max(goal - r, -dr), dr), -cap), cap)


# --- the regimes ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Regime:
    """A named leader behaviour: its programme for a class, the initial speed (m/s), and why
    a class cannot have it (None: it can)."""

    name: str
    description: str
    programme: Callable[[VehicleClass], list[Segment]]
    initial_speed: Callable[[VehicleClass], float] = lambda c: 0.0
    unavailable: Callable[[VehicleClass], str | None] = lambda c: None


def _cruise(c: VehicleClass) -> float:
    return 0.7 * c.max_speed


def _gentle(c: VehicleClass, u: float) -> float:
    """A yaw rate of a gentle curve at speed u: a third of the envelope."""
    return float(c.max_yaw_rate_at(u)) / 3


def _no_turn_in_place(c: VehicleClass) -> str | None:
    return None if c.turns_in_place else (
        f"class {c.name} cannot turn in place (min_turn_radius {c.min_turn_radius:g} m, "
        f"min_speed {c.min_speed:g} m/s)")


def _no_reverse(c: VehicleClass) -> str | None:
    return None if c.max_reverse_speed > 0 else \
        f"class {c.name} does not reverse (max_reverse_speed 0)"


def _sharp_turn(c: VehicleClass, angle: float) -> Segment:
    """A turn by ``angle`` (rad) on the spot (turning in place) or, for a class that cannot,
    at the speed where its yaw rate is largest."""
    if c.turns_in_place:
        return Segment(0.0, 1.0, turn=angle)
    u = np.linspace(max(c.min_speed, 1e-3), c.max_speed, 200)
    return Segment(float(u[np.argmax(c.max_yaw_rate_at(u))]), 1.0, turn=angle)


def _drive(c: VehicleClass) -> list[Segment]:
    """A composite: start from rest, a curve, a 90 deg corner at top speed, a stop, a long
    stand, a sharp turn (in place where possible), creeping, reversing (where possible),
    stop-and-go, and a final run."""
    v, cruise = c.max_speed, _cruise(c)
    out = [Segment(0.0, 2.0), Segment(cruise, 4.0, _gentle(c, cruise)), Segment(v, 2.0),
           Segment(v, 3.0, turn=math.pi / 2), Segment(cruise, 3.0, -_gentle(c, cruise)),
           Segment(0.0, 8.0), _sharp_turn(c, -math.pi / 2), Segment(0.0, 1.0),
           Segment(CREEP_SPEEDS[1], 6.0)]
    if c.max_reverse_speed > 0:
        out += [Segment(0.0, 1.0), Segment(-c.max_reverse_speed, 4.0), Segment(0.0, 1.0)]
    for _ in range(2):
        out += [Segment(0.8 * v, 2.0), Segment(0.0, 2.0)]
    return out + [Segment(cruise, 6.0, _gentle(c, cruise)), Segment(cruise, 4.0)]


REGIMES: dict[str, Regime] = {r.name: r for r in (
    Regime("start_from_rest", "stands 3 s, accelerates to top speed on a gentle curve",
           lambda c: [Segment(0.0, 3.0), Segment(c.max_speed, 6.0, _gentle(c, c.max_speed)),
                      Segment(c.max_speed, 4.0)]),
    Regime("stand_still", "drives, stops and stands 20 s, drives off",
           lambda c: [Segment(_cruise(c), 3.0), Segment(0.0, 20.0), Segment(_cruise(c), 5.0)],
           initial_speed=_cruise),
    Regime("turn_in_place", "drives, stops, turns 180 deg then 90 deg back on the spot, "
           "drives off",
           lambda c: [Segment(_cruise(c), 3.0), Segment(0.0, 1.0), Segment(0.0, 1.0,
                                                                           turn=math.pi),
                      Segment(0.0, 1.0, turn=-math.pi / 2), Segment(_cruise(c), 4.0)],
           initial_speed=_cruise, unavailable=_no_turn_in_place),
    Regime("creep", "creeps straight at 0.02, 0.035 and 0.05 m/s, 8 s each",
           lambda c: [Segment(s, 8.0) for s in CREEP_SPEEDS] + [Segment(0.0, 2.0)]),
    Regime("corner", "two sharp 90 deg corners (left, right) at top speed, as tight as the "
           "class allows there",
           lambda c: [Segment(c.max_speed, 4.0), Segment(c.max_speed, 4.0, turn=math.pi / 2),
                      Segment(c.max_speed, 4.0, turn=-math.pi / 2)],
           initial_speed=lambda c: c.max_speed),
    Regime("reverse", "drives, stops, backs up at its reverse speed, stops, drives on",
           lambda c: [Segment(_cruise(c), 4.0), Segment(0.0, 1.0),
                      Segment(-c.max_reverse_speed, 6.0),
                      Segment(0.0, 1.0), Segment(_cruise(c), 4.0)],
           unavailable=_no_reverse),
    Regime("stop_and_go", "four times: accelerate to 80 % of top speed, cruise 3 s, brake to "
           "a stop, stand 2 s",
           lambda c: [s for _ in range(4) for s in (Segment(0.8 * c.max_speed, 3.0),
                                                    Segment(0.0, 2.0))]),
    Regime("drive", "composite: from rest, curve, 90 deg corner at top speed, stop, long "
           "stand, sharp turn, creep, reverse, stop-and-go, final run", _drive),
)}


@functools.lru_cache(maxsize=32)
def regime_motion(cls: VehicleClass, regime: str) -> Motion:
    """The true motion of a regime for a class (cached: do not modify its arrays).

    Raises:
        RecordingSpecError: unknown regime, or one the class cannot have.
    """
    if regime not in REGIMES:
        raise RecordingSpecError(f"unknown regime '{regime}'; known: {', '.join(REGIMES)}")
    spec = REGIMES[regime]
    why = spec.unavailable(cls)
    if why:
        raise RecordingSpecError(f"regime {regime}: {why}")
    return leader_motion(cls, spec.programme(cls), spec.initial_speed(cls))


# --- sampling as a pose stream ----------------------------------------------------------------

@dataclass(frozen=True)
class SyntheticRecording:
    """A pose stream sampled from a motion.

    Attributes:
        cls, regime, seed: what it is.
        rate: nominal pose rate (Hz); jitter: stamp jitter (fraction of the period, uniform
            +-); noise: (position m, yaw rad) standard deviations.
        gaps: ``((start s, length s), ...)``: no pose strictly inside (start, start + length);
            poses exactly at both ends.
        t: ``(N,)`` stamps (s from the first); true_pose / pose: ``(N, 3)`` [x, y, psi]
            without / with noise (m, m, rad); twist: ``(N, 2)`` true [u, r] (m/s, rad/s).
        motion: the true motion it was sampled from.
    """

    cls: VehicleClass
    regime: str
    seed: int
    rate: float
    jitter: float
    noise: tuple[float, float]
    gaps: tuple[tuple[float, float], ...]
    t: np.ndarray
    true_pose: np.ndarray
    pose: np.ndarray
    twist: np.ndarray
    motion: Motion = field(repr=False)

    @property
    def stamps_ns(self) -> np.ndarray:
        """``(N,)`` header stamps (ns)."""
        return STAMP0_NS + np.round(self.t * 1e9).astype(np.int64)

    def info(self) -> dict:
        """What the ``/recording/info`` message says (YAML-ready)."""
        return {"vehicle_class": self.cls.name, "regime": self.regime, "seed": self.seed,
                "rate_hz": self.rate, "jitter": self.jitter,
                "noise": {"position_m": self.noise[0], "yaw_rad": self.noise[1]},
                "gaps": [{"start_s": s, "length_s": g} for s, g in self.gaps],
                "duration_s": float(self.t[-1]), "poses": int(len(self.t)),
                "description": REGIMES[self.regime].description}


def _check_spec(rate: float, jitter: float, noise: tuple[float, float],
                gaps: tuple[tuple[float, float], ...], duration: float) -> None:
    if not (math.isfinite(rate) and 0.1 <= rate <= 1000.0):
        raise RecordingSpecError(f"rate {rate!r} Hz outside [0.1, 1000]")
    if not (0.0 <= jitter < 0.5):
        raise RecordingSpecError(f"jitter {jitter!r} outside [0, 0.5) (fraction of the period: "
                                 "stamps must stay increasing)")
    if not all(math.isfinite(n) and n >= 0 for n in noise):
        raise RecordingSpecError(f"noise {noise!r}: standard deviations must be >= 0")
    end = 0.0
    for start, length in gaps:
        if not (start > end and length > 0 and start + length < duration):
            raise RecordingSpecError(f"gap {start:g}:{length:g} s must lie inside the "
                                     f"recording (0, {duration:.3f} s), after the previous gap")
        end = start + length + 1.0 / rate


def make_recording(cls: VehicleClass, regime: str, rate: float | None = None, seed: int = 0,
                   noise: tuple[float, float] | None = None, jitter: float = 0.1,
                   gaps: tuple[tuple[float, float], ...] = (),
                   duration: float | None = None) -> SyntheticRecording:
    """A regime of a class as a pose stream.

    Args:
        cls: the vehicle class; regime: a name of :data:`REGIMES`.
        rate: pose rate (Hz; default the class's lowest ``pose_rate``).
        seed: of the noise and jitter draws.
        noise: (position m, yaw rad) standard deviations (default the class's).
        jitter: header stamps jittered uniformly by +- this fraction of the period.
        gaps: ((start s, length s), ...) without poses.
        duration: cut the recording to this long (s; default the regime's whole programme).

    Raises:
        RecordingSpecError: the regime is unknown or impossible for the class, or an argument
            is out of range.
    """
    rate = float(cls.pose_rate[0] if rate is None else rate)
    noise = (cls.pose_noise_position, cls.pose_noise_yaw) if noise is None else \
        (float(noise[0]), float(noise[1]))
    gaps = tuple(sorted((float(s), float(g)) for s, g in gaps))
    _check_spec(rate, jitter, noise, gaps, math.inf)
    motion = regime_motion(cls, regime)
    end = motion.duration if duration is None else min(float(duration), motion.duration)
    _check_spec(rate, jitter, noise, gaps, end)
    rng = np.random.default_rng(seed)
    n = int(end * rate) + 1
    t = np.arange(n) / rate
    t[1:] += rng.uniform(-jitter, jitter, n - 1) / rate
    t = t[t <= end]
    for start, length in gaps:
        t = np.concatenate([t[t <= start - 0.5 / rate], [start, start + length],
                            t[t >= start + length + 0.5 / rate]])
    true = np.column_stack([np.interp(t, motion.t, motion.pose[:, j]) for j in range(3)])
    twist = np.column_stack([np.interp(t, motion.t, motion.u), np.interp(t, motion.t, motion.r)])
    measured = true + np.column_stack([rng.normal(0.0, noise[0], (len(t), 2)),
                                       rng.normal(0.0, noise[1], len(t))])
    return SyntheticRecording(cls, regime, int(seed), rate, float(jitter), noise, gaps, t,
                              true, measured, twist, motion)


def write_recording(rec: SyntheticRecording, path: str | Path, message: str = "odom",
                    topic: str | None = None, seed: int | None = None) -> Path:
    """Write a recording as a rosbag2 bag directory (MCAP storage, Jazzy types).

    Args:
        rec: the recording; path: bag directory to create (must not exist).
        message: ``odom`` (nav_msgs/Odometry: pose in ``odom``, true body twist in
            ``base_footprint``) or ``pose`` (geometry_msgs/PoseStamped in ``map``).
        topic: default ``/odom`` or ``/pose``.
        seed: of the log-time delays (default the recording's seed).

    Returns:
        the bag path.
    """
    from formation_ctrl.bag import BagError, BagRecorder, dump_yaml
    from formation_ctrl.bag.codec import encode_odometry, encode_pose_stamped, encode_string
    from formation_ctrl.pose import from_planar

    if message not in MESSAGE_TYPES:
        raise RecordingSpecError(f"message {message!r} is not one of {', '.join(MESSAGE_TYPES)}")
    topic = topic or DEFAULT_TOPICS[message]
    path = Path(path)
    if path.exists():
        raise RecordingSpecError(f"{path} already exists")
    poses = from_planar(rec.pose)
    stamps = rec.stamps_ns
    delay = np.random.default_rng(rec.seed if seed is None else seed).integers(
        500_000, 5_000_000, len(stamps))                       # log time 0.5-5 ms after stamp
    try:
        with BagRecorder(path, {topic: MESSAGE_TYPES[message], INFO_TOPIC: "std_msgs/msg/String"},
                         flush_period_s=None) as bag:
            bag.write_raw(INFO_TOPIC, int(stamps[0]), encode_string(dump_yaml(rec.info())))
            for i, ns in enumerate(stamps.tolist()):
                if message == "odom":
                    twist = np.array([rec.twist[i, 0], 0, 0, 0, 0, rec.twist[i, 1]])
                    raw = encode_odometry(poses[i], twist, ns, "odom", "base_footprint")
                else:
                    raw = encode_pose_stamped(poses[i], ns, "map")
                bag.write_raw(topic, ns + int(delay[i]), raw)
    except BagError as err:
        raise RecordingSpecError(str(err)) from None
    return path

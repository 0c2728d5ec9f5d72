"""Vehicle classes: what a kind of vehicle can do, as data (ROS-free).

A :class:`VehicleClass` describes the motion envelope of a leader of one kind (a nav2-driven
ground robot, a road car, a surface vessel): speed range (forward, reverse, the lowest speed at
which it still steers), acceleration and braking deceleration, yaw rate and yaw acceleration,
minimum turning radius (0: turns in place) and lateral acceleration, footprint, and the rate and
noise of its pose stream. Its followers get ``follower_headroom`` times the leader's speed and
yaw-rate limits (:meth:`VehicleClass.follower_max_speed`), and its default formation spacing is
``spacing`` / ``diagonal_spacing`` (m).

Classes are YAML files: the shipped ones in ``formation_ctrl/config/vehicle_classes/`` (names
``diff_drive``, ``car``, ``boat``), or a user's own copy (:func:`load_vehicle_class` by name or
path). Errors read ``file:line: field 'x': problem``, absurd values are refused with the allowed
range (:data:`FIELDS`).

Derived figures (functions of this module, used by the docs and, later, by the schemes):

* :meth:`VehicleClass.max_yaw_rate_at` the yaw rate the leader can have at speed u (rad/s):
  ``min(r_max, |u| / R_min, a_lat / |u|)``, and below ``min_speed`` (no steerage way) scaled
  by ``|u| / min_speed`` for a class that cannot turn in place.
* :func:`rigid_slot_demand` / :func:`path_slot_demand`: the speed a follower needs to hold a
  slot fixed in the leader's body frame, or a slot on the leader's travelled path, anywhere in
  the leader's envelope; :func:`rigid_slot_max_yaw_rate`: up to which leader yaw rate a rigid
  slot stays within the followers' speed limit. This is the headroom argument: the outer
  vehicle of a V in a turn drives faster than the leader.
* :func:`gain_scaling`: the rule by which a scheme's gains scale with the class (time constant
  from spacing / speed, bounded below by the pose rate and by the yaw lag).
* :attr:`VehicleClass.max_extrapolation`: how long a lost pose stream may be dead-reckoned.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from formation_ctrl.params import MAX_VEHICLE_SPEED, ParameterError, ParamSpec

CLASS_DIR = Path(__file__).resolve().parent / "config" / "vehicle_classes"
MAX_CLASS_BYTES = 64 * 1024          # a class file is a page of YAML

# One entry per numeric field: the allowed range (absurd values refused) and the meaning.
FIELDS: dict[str, ParamSpec] = {s.name: s for s in (
    ParamSpec("max_speed", 1.0, "top forward speed (m/s)", 0.01, MAX_VEHICLE_SPEED / 2),
    ParamSpec("max_reverse_speed", 0.0, "top reverse speed (m/s; 0: does not reverse)", 0.0,
              MAX_VEHICLE_SPEED / 2),
    ParamSpec("min_speed", 0.0, "lowest speed at which it steers (m/s; a boat's steerage "
              "way; 0: steers at any speed)", 0.0, MAX_VEHICLE_SPEED / 2),
    ParamSpec("max_acceleration", 1.0, "forward acceleration (m/s^2)", 0.01, 20.0),
    ParamSpec("max_deceleration", 1.0, "braking deceleration (m/s^2)", 0.01, 20.0),
    ParamSpec("max_yaw_rate", 1.0, "yaw rate (rad/s)", 0.001, 20.0),
    ParamSpec("max_yaw_acceleration", 1.0, "yaw acceleration (rad/s^2)", 0.001, 100.0),
    ParamSpec("min_turn_radius", 0.0, "minimum turning radius (m; 0: turns in place)", 0.0,
              1000.0),
    ParamSpec("max_lateral_acceleration", 1.0, "lateral acceleration u r (m/s^2)", 0.01, 20.0),
    ParamSpec("footprint_radius", 0.5, "radius of a disc enclosing the vehicle (m)", 0.01,
              100.0),
    ParamSpec("pose_rate", [10.0, 10.0], "typical rate of its pose stream [lowest, highest] "
              "(Hz)", 0.1, 1000.0, length=2),
    ParamSpec("pose_noise_position", 0.0, "pose noise, standard deviation per axis (m)", 0.0,
              10.0),
    ParamSpec("pose_noise_yaw", 0.0, "heading noise, standard deviation (rad)", 0.0, 1.0),
    ParamSpec("follower_headroom", 1.2, "followers' speed and yaw-rate limits over the "
              "leader's (factor)", 1.0, 5.0),
    ParamSpec("spacing", 1.0, "default distance of a follower behind its leader, and of "
              "neighbours in a line (m)", 0.05, 1000.0),
    ParamSpec("diagonal_spacing", 1.0, "default distance of the V's rear followers from the "
              "first one (m)", 0.05, 1000.0),
)}
FLAGS = {"turns_in_place": "turns about its own centre at zero speed (true/false)",
         "stands_still": "can hold its position at zero speed (true/false)"}
TEXTS = {"name": "class name (a letter, then letters, digits or '_')",
         "description": "one line saying what vehicle this is"}
# Follower-side gain-scaling margins (see gain_scaling)
POSE_RATE_MARGIN = 10.0   # closed-loop bandwidth at least a decade below the pose rate
YAW_LAG_MARGIN = 3.0      # position loop at least 3x slower than the yaw response


class VehicleClassError(ValueError):
    """A vehicle class cannot be found, read or validated; the message names file, line and
    field."""


@dataclass(frozen=True)
class VehicleClass:
    """The motion envelope of one kind of vehicle (SI units; see :data:`FIELDS`, :data:`FLAGS`).

    Attributes:
        name, description: what it is.
        max_speed, max_reverse_speed, min_speed: speed range (m/s).
        max_acceleration, max_deceleration: surge acceleration and braking (m/s^2).
        max_yaw_rate (rad/s), max_yaw_acceleration (rad/s^2).
        min_turn_radius (m; 0 for a differential drive), max_lateral_acceleration (m/s^2).
        footprint_radius: radius of a disc enclosing the vehicle (m).
        pose_rate: (lowest, highest) typical pose rate (Hz).
        pose_noise_position (m), pose_noise_yaw (rad): standard deviations of its poses.
        follower_headroom: the followers' speed and yaw-rate limits are this factor times the
            leader's.
        spacing, diagonal_spacing: default formation distances (m).
        turns_in_place, stands_still: what it can do at zero speed.
        source: the file it was read from ("" when built in code).
    """

    name: str
    description: str
    max_speed: float
    max_reverse_speed: float
    min_speed: float
    max_acceleration: float
    max_deceleration: float
    max_yaw_rate: float
    max_yaw_acceleration: float
    min_turn_radius: float
    max_lateral_acceleration: float
    footprint_radius: float
    pose_rate: tuple[float, float]
    pose_noise_position: float
    pose_noise_yaw: float
    follower_headroom: float
    spacing: float
    diagonal_spacing: float
    turns_in_place: bool
    stands_still: bool
    source: str = ""

    def __post_init__(self) -> None:
        problem = _consistency(self)
        if problem:
            raise VehicleClassError(f"vehicle class {self.name}: field '{problem[0]}': "
                                    f"{problem[1]}")

    # --- the envelope ----------------------------------------------------------------------
    def max_yaw_rate_at(self, u: np.ndarray | float) -> np.ndarray | float:
        """Largest yaw rate (rad/s) the vehicle can have at surge speed ``u`` (m/s): the yaw
        rate limit, the turning radius (|u| / R_min) and the lateral acceleration (a_lat / |u|);
        below ``min_speed`` a vehicle that cannot turn in place loses steerage (scaled by
        |u| / min_speed)."""
        speed = np.abs(np.asarray(u, dtype=float))
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.minimum(self.max_yaw_rate,
                             np.where(speed > 0, self.max_lateral_acceleration / speed, np.inf))
            if self.min_turn_radius > 0:
                out = np.minimum(out, speed / self.min_turn_radius)
            if not self.turns_in_place and self.min_speed > 0:
                out = out * np.minimum(1.0, speed / self.min_speed)
        return float(out) if np.ndim(out) == 0 else out

    def follower_max_speed(self) -> float:
        """The followers' speed limit (m/s): ``follower_headroom * max_speed``."""
        return self.follower_headroom * self.max_speed

    def follower_max_yaw_rate(self) -> float:
        """The followers' yaw-rate limit (rad/s): ``follower_headroom * max_yaw_rate``."""
        return self.follower_headroom * self.max_yaw_rate

    @property
    def max_extrapolation(self) -> float:
        """How long a lost pose stream of this class may be dead-reckoned (s): the time in
        which constant-velocity extrapolation can be wrong by one footprint radius,
        ``sqrt(2 footprint_radius / max(accel, decel))`` (a speed change at the class's limit
        moves the vehicle a t^2 / 2 off the extrapolation)."""
        return math.sqrt(2.0 * self.footprint_radius
                         / max(self.max_acceleration, self.max_deceleration))

    @property
    def yaw_lag(self) -> float:
        """Time to reach the full yaw rate from none (s): ``max_yaw_rate / max_yaw_acceleration``."""
        return self.max_yaw_rate / self.max_yaw_acceleration

    def v_slots(self) -> np.ndarray:
        """``(3, 2)`` body-frame offsets [x, y] (m) of the default V behind the leader: f1
        ``spacing`` behind, f2 / f3 ``diagonal_spacing`` behind f1 on the 45 deg rear
        diagonals (left, right)."""
        s, d = self.spacing, self.diagonal_spacing / math.sqrt(2.0)
        return np.array([[-s, 0.0], [-s - d, d], [-s - d, -d]])


def _consistency(c: VehicleClass) -> tuple[str, str] | None:
    """(field, problem) of the first contradiction between the fields, or None."""
    if c.max_reverse_speed > c.max_speed:
        return "max_reverse_speed", f"{c.max_reverse_speed} exceeds max_speed {c.max_speed}"
    if c.min_speed >= c.max_speed:
        return "min_speed", f"{c.min_speed} must be below max_speed {c.max_speed}"
    if c.turns_in_place and c.min_turn_radius > 0:
        return "turns_in_place", f"a vehicle that turns in place has min_turn_radius 0, not " \
                                 f"{c.min_turn_radius}"
    if c.turns_in_place and c.min_speed > 0:
        return "turns_in_place", f"a vehicle that turns in place steers at any speed " \
                                 f"(min_speed 0, not {c.min_speed})"
    if not c.turns_in_place and c.min_turn_radius == 0 and c.min_speed == 0:
        return "min_turn_radius", "0 means it turns in place: set turns_in_place: true, or " \
                                  "give the radius (or a min_speed below which it cannot steer)"
    if c.pose_rate[0] > c.pose_rate[1]:
        return "pose_rate", f"[lowest, highest]: {c.pose_rate[0]} > {c.pose_rate[1]}"
    return None


# --- loading --------------------------------------------------------------------------------

def class_names() -> list[str]:
    """Names of the shipped classes."""
    return sorted(p.stem for p in CLASS_DIR.glob("*.yaml"))


def class_path(name_or_path: str | Path) -> Path:
    """The file of a shipped class (by name) or of a user's class (a path).

    Raises:
        VehicleClassError: no such class or file.
    """
    text = str(name_or_path)
    candidate = Path(text)
    if candidate.suffix in (".yaml", ".yml") or "/" in text or candidate.exists():
        if not candidate.is_file():
            raise VehicleClassError(f"{candidate}: no such vehicle class file")
        return candidate
    shipped = CLASS_DIR / f"{text}.yaml"
    if not shipped.is_file():
        close = difflib.get_close_matches(text, class_names(), n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise VehicleClassError(f"unknown vehicle class '{text}'; {hint}known: "
                                f"{', '.join(class_names())} (or give a path to a .yaml file)")
    return shipped


_CACHE: dict[tuple[str, int], VehicleClass] = {}


def load_vehicle_class(name_or_path: str | Path) -> VehicleClass:
    """The validated class of a shipped name (``diff_drive``) or a YAML file path (cached per
    file state).

    Raises:
        VehicleClassError: ``file:line: field 'x': problem`` (unknown or missing fields, wrong
            types, values outside :data:`FIELDS` ranges, contradictions).
    """
    path = class_path(name_or_path)
    try:
        stat = path.stat()
        if stat.st_size > MAX_CLASS_BYTES:
            raise VehicleClassError(f"{path}: larger than {MAX_CLASS_BYTES} bytes; not a "
                                    "vehicle class")
        key = (str(path.resolve()), stat.st_mtime_ns)
        if key not in _CACHE:
            _CACHE[key] = parse_vehicle_class(path.read_bytes().decode("utf-8"), path)
    except OSError as err:
        raise VehicleClassError(f"{path}: cannot read: {err.strerror}") from None
    except UnicodeDecodeError:
        raise VehicleClassError(f"{path}: not UTF-8 text") from None
    return _CACHE[key]


def parse_vehicle_class(text: str, path: str | Path = "<vehicle class>") -> VehicleClass:
    """A :class:`VehicleClass` from YAML text (``path`` names it in errors).

    Raises:
        VehicleClassError: as :func:`load_vehicle_class`.
    """
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise VehicleClassError(f"{where}: not valid YAML: {getattr(err, 'problem', err)}"
                                ) from None
    if not isinstance(data, dict) or not isinstance(node, yaml.MappingNode):
        raise VehicleClassError(f"{path}: a vehicle class is a YAML mapping of fields")
    lines = {str(k.value): k.start_mark.line + 1 for k, _ in node.value}

    def error(field: str, problem: str) -> VehicleClassError:
        where = f"{path}:{lines[field]}" if field in lines else str(path)
        return VehicleClassError(f"{where}: field '{field}': {problem}")

    values = _field_values(data, error)
    try:
        return VehicleClass(**values, source=str(path))
    except VehicleClassError as err:
        field, _, problem = str(err).partition("field '")[2].partition("': ")
        raise error(field, problem) from None


def _field_values(data: Mapping[str, Any], error) -> dict[str, Any]:
    """The checked field values of a class mapping (``error(field, problem)`` makes the
    exception)."""
    known = [*TEXTS, *FIELDS, *FLAGS]
    for key in data:
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1)
            hint = f"did you mean '{close[0]}'?" if close else f"known: {', '.join(known)}"
            raise error(str(key), f"unknown field; {hint}")
    out: dict[str, Any] = {}
    for key, meaning in {**TEXTS, **FLAGS, **{k: s.description for k, s in FIELDS.items()}
                         }.items():
        if key not in data:
            raise error(key, f"missing ({meaning})")
    for key, meaning in TEXTS.items():
        value = data[key]
        ok = isinstance(value, str) and value.strip() and (
            key != "name" or (value[0].isalpha() and value.replace("_", "a").isalnum()))
        if not ok:
            raise error(key, f"expected {meaning}, got {value!r}")
        out[key] = value.strip()
    for key, meaning in FLAGS.items():
        if not isinstance(data[key], bool):
            raise error(key, f"expected true or false, got {data[key]!r}")
        out[key] = data[key]
    for key, spec in FIELDS.items():
        try:
            value = spec.check(data[key])
        except ParameterError as err:
            raise error(key, f"{str(err).partition(': ')[2]} ({spec.description})") from None
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


# --- headroom: what a follower needs behind this leader --------------------------------------

def _envelope(cls: VehicleClass, n: int = 401) -> tuple[np.ndarray, np.ndarray]:
    """Leader speeds u ``(n,)`` over [-max_reverse_speed, max_speed] (m/s) and the largest
    yaw rate at each (rad/s)."""
    u = np.linspace(-cls.max_reverse_speed, cls.max_speed, n)
    return u, np.asarray(cls.max_yaw_rate_at(u), dtype=float)


def slot_speed(u: np.ndarray | float, r: np.ndarray | float, x: float, y: float
               ) -> np.ndarray | float:
    """Speed (m/s) of a point fixed at body offset (x, y) (m, x forward, y left) of a leader
    moving at surge u (m/s) and yaw rate r (rad/s): ``|(u - r y, r x)|``."""
    return np.hypot(np.asarray(u) - np.asarray(r) * y, np.asarray(r) * x)


@dataclass(frozen=True)
class SlotDemand:
    """The most a follower needs to hold one slot anywhere in the leader's envelope.

    Attributes:
        speed: its largest speed (m/s); at_speed / at_yaw_rate: the leader's (u, r) there
            (m/s, rad/s).
        lateral_acceleration: its largest lateral acceleration, its speed times the leader's
            yaw rate (m/s^2; a steady turn), and lateral_at_speed the leader's speed there.
    """

    speed: float
    at_speed: float
    at_yaw_rate: float
    lateral_acceleration: float
    lateral_at_speed: float


def _demand(u: np.ndarray, r: np.ndarray, speed: np.ndarray) -> SlotDemand:
    i, j = int(np.argmax(speed)), int(np.argmax(speed * np.abs(r)))
    return SlotDemand(float(speed[i]), float(u[i]), float(r[i]),
                      float(speed[j] * abs(r[j])), float(u[j]))


def rigid_slot_demand(cls: VehicleClass, x: float, y: float) -> SlotDemand:
    """What holding a slot fixed at body offset (x, y) (m) of the leader demands of the
    follower, maximised over the leader's envelope (both turn directions)."""
    u, r = _envelope(cls)
    u, r = np.concatenate([u, u]), np.concatenate([r, -r])
    return _demand(u, r, np.asarray(slot_speed(u, r, x, y)))


def path_slot_demand(cls: VehicleClass, lateral: float) -> SlotDemand:
    """What holding a slot on the leader's travelled path at lateral offset ``lateral`` (m)
    demands: on the outside of a turn of radius R = u / r the follower's path has radius
    R + |lateral|, so its speed is ``|u| + |lateral| r`` (m/s)."""
    u, r = _envelope(cls)
    return _demand(u, r, np.abs(u) + abs(lateral) * r)


def rigid_slot_max_yaw_rate(cls: VehicleClass, x: float, y: float, u: float) -> float:
    """The largest leader yaw rate (rad/s) at leader speed u (m/s) for which a rigid slot at
    body offset (x, y) (m, on the outside of the turn) moves no faster than the followers'
    limit :meth:`VehicleClass.follower_max_speed`; 0 if even r = 0 is too fast.

    Solves ``(|u| + r |y|)^2 + (r x)^2 = v_f^2`` for r >= 0.
    """
    vf, a, b = cls.follower_max_speed(), x * x + y * y, abs(u) * abs(y)
    c = u * u - vf * vf
    if c > 0:
        return 0.0
    return float((-b + math.sqrt(b * b - a * c)) / a) if a > 0 else math.inf


# --- gain scaling -----------------------------------------------------------------------------

REFERENCE_SPEED = 30.0     # m/s: the seeds' car (v_shape leader 25-34.9 m/s)
REFERENCE_SPACING = 10.0   # m: the seeds' V (f1 10 m behind)


@dataclass(frozen=True)
class GainScaling:
    """How a scheme's gains scale from the seeds' car to a class (see :func:`gain_scaling`).

    Attributes:
        time_constant: position-loop time constant tau (s) for the class.
        heading_time_constant: heading-loop time constant (s).
        limited_by: which bound set tau: "spacing/speed", "pose rate" or "yaw lag".
        reference_time_constant: tau of the seeds' design (s): 10 m / 30 m/s.
        speed_ratio: the class's top speed over the seeds' 30 m/s.
    """

    time_constant: float
    heading_time_constant: float
    limited_by: str
    reference_time_constant: float
    speed_ratio: float

    def gain(self, reference: float) -> float:
        """A rate-like gain (1/s; a proportional position or heading gain) of the seeds'
        design scaled to the class: ``reference * tau_ref / tau``."""
        return reference * self.reference_time_constant / self.time_constant

    def time(self, reference: float) -> float:
        """A time-like parameter (s; filter window, settling time, warm-up) scaled:
        ``reference * tau / tau_ref``."""
        return reference * self.time_constant / self.reference_time_constant

    def speed(self, reference: float) -> float:
        """A speed-like parameter (m/s; limits, saturations) scaled: ``reference *
        speed_ratio``."""
        return reference * self.speed_ratio


def gain_scaling(cls: VehicleClass, spacing: float | None = None) -> GainScaling:
    """The gain-scaling rule of a class with slot distance ``spacing`` (m, default the class's).

    The position loop's time constant is the time the leader takes to drive the spacing at its
    top speed, ``tau_s = spacing / max_speed`` (a follower one spacing behind sees the leader's
    changes after about that long; the seeds' car: 10 m / 30 m/s = 0.33 s). It is bounded below
    by two limits:

    * the pose rate: the closed-loop bandwidth 1 / tau stays a decade below the lowest pose
      rate, ``tau >= POSE_RATE_MARGIN / (2 pi f_min)`` (a 1 Hz GNSS: tau >= 1.6 s);
    * the yaw lag: the position loop is at least ``YAW_LAG_MARGIN`` times slower than the
      vehicle reaches its yaw rate, ``tau >= 3 max_yaw_rate / max_yaw_acceleration``.

    The heading loop runs at the larger of the two limits alone. A scheme scales its rate-like
    gains by ``tau_ref / tau`` (:meth:`GainScaling.gain`), its time-like parameters by
    ``tau / tau_ref`` and its speed-like ones by the top-speed ratio.
    """
    spacing = cls.spacing if spacing is None else float(spacing)
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be a positive number of metres, got {spacing!r}")
    bounds = {"spacing/speed": spacing / cls.max_speed,
              "pose rate": POSE_RATE_MARGIN / (2.0 * math.pi * cls.pose_rate[0]),
              "yaw lag": YAW_LAG_MARGIN * cls.yaw_lag}
    limited_by = max(bounds, key=bounds.get)
    heading = max(bounds["pose rate"], bounds["yaw lag"])
    return GainScaling(bounds[limited_by], heading, limited_by,
                       REFERENCE_SPACING / REFERENCE_SPEED, cls.max_speed / REFERENCE_SPEED)


def class_summary(cls: VehicleClass) -> dict[str, Any]:
    """The class's derived figures (for docs and reports): follower limits, the demands of
    its default V's outer slot (rigid and path-following), the yaw rate up to which the rigid
    slot is feasible at top and half speed, the gain scaling and the extrapolation limit."""
    slots = cls.v_slots()
    x, y = slots[np.argmax(np.hypot(*slots.T))]
    rigid, path = rigid_slot_demand(cls, x, y), path_slot_demand(cls, y)
    scale = gain_scaling(cls)
    return {"class": cls.name, "follower_max_speed": cls.follower_max_speed(),
            "follower_max_yaw_rate": cls.follower_max_yaw_rate(),
            "outer_slot": (float(x), float(y)), "rigid": rigid, "path": path,
            "rigid_yaw_rate_at_top_speed": rigid_slot_max_yaw_rate(cls, x, y, cls.max_speed),
            "rigid_yaw_rate_at_half_speed": rigid_slot_max_yaw_rate(cls, x, y,
                                                                    cls.max_speed / 2),
            "time_constant": scale.time_constant, "limited_by": scale.limited_by,
            "heading_time_constant": scale.heading_time_constant,
            "max_extrapolation": cls.max_extrapolation}



# --- follower health bounds -------------------------------------------------------------------

RUNAWAY_SPACINGS = 3.0      # a follower more than this many slot distances off has run away
GROWTH_MARGIN = 0.1         # of the follower's top speed: noise and a follower still turning


def follower_health(cls: VehicleClass, slots: np.ndarray) -> dict[str, float]:
    """The health monitor's class bounds (``health.*`` parameters) for followers at body-frame
    slots ``slots`` ``(n, 2)`` [x, y] (m) of a leader of class ``cls``:

    * ``health.max_error_growth``: the fastest any of the slots moves in the leader's envelope
      (:func:`rigid_slot_demand`) plus ``GROWTH_MARGIN`` of the follower's top speed (m/s): a
      follower driving towards its slot loses ground at most as fast as the slot moves;
    * ``health.max_position_error``: ``RUNAWAY_SPACINGS`` times the farthest slot's distance
      (m; a follower that starts farther off is bounded by 1.5 times its first error).
    """
    slots = np.asarray(slots, dtype=float).reshape(-1, 2)
    speed = max(rigid_slot_demand(cls, x, y).speed for x, y in slots)
    reach = float(np.max(np.hypot(slots[:, 0], slots[:, 1])))
    return {"health.max_error_growth": float(speed + GROWTH_MARGIN * cls.follower_max_speed()),
            "health.max_position_error": float(RUNAWAY_SPACINGS * reach)}

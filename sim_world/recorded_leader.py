"""A leader driven by a real recording: poses from a rosbag2 bag replayed as the scenario leader.

A scenario's ``leader`` section may carry ``recording: {bag, topic, frame, max_gap, strict,
extrapolate}`` (``formation-run --leader-bag BAG --leader-topic T [--leader-frame F]`` fills it
in). The topic
carries ``geometry_msgs/PoseStamped``, ``geometry_msgs/PoseWithCovarianceStamped``,
``nav_msgs/Odometry`` or ``tf2_msgs/TFMessage`` (``/tf``; ``frame`` picks the transform by its
``child_frame_id`` when there are several). The bag is a rosbag2 directory (MCAP or SQLite3
storage, with ``metadata.yaml``) or a bare ``.mcap`` file; a relative path is relative to the
working directory.

* :func:`load_recording` reads and validates the planar poses [x, y, yaw] (m, m, rad; the
  recording's frame) with times from the message *header* stamps (not the log times), over the
  span a run uses only (``span``: the poses up to the first one after t = span s): at least 2
  poses, finite values, strictly increasing stamps, one frame. It lists the gaps: times between
  consecutive poses longer than ``max_gap`` (default the longer of 0.5 s and 2.5 median
  periods, so a 1 Hz GNSS is not all gaps); ``strict`` refuses them instead.
* :func:`recorded_trajectory` moves the recording rigidly (rotation, then translation) so that
  its first pose is the scenario leader's initial pose ``leader.initial`` {x, y, psi} at t = 0,
  and samples it every dt (position linear, heading linear along the shortest angle). The
  result, :class:`RecordedTrajectory`, *is* a :class:`sim_world.leader_model.LeaderTrajectory`,
  so the world, the offline simulator and the evaluation use it unchanged. Its body velocity
  is the local linear fit of :func:`sim_world.recording_motion.body_rates` (finite differences
  of noisy poses would be noise: 1.4 m/s for 2 cm at 50 Hz).
* Gaps (:mod:`sim_world.recording_gaps`) are bridged as a follower bridges a lost pose stream:
  dead-reckoned for up to ``extrapolate`` s (formation-run: the vehicle class's
  ``max_extrapolation``), held, then moved straight to the pose after the gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from formation_ctrl import bag as bagmod
from formation_ctrl.stamps import stamp_of
from sim_world.class_scenarios import model_leader, scenario_class
from sim_world.leader_model import LeaderTrajectory, leader_config, leader_trajectory
from sim_world.recording_gaps import (
    MAX_EXTRAPOLATION,
    MAX_GAP,
    Gap,
    bridge_samples,
    bridges,
    find_gaps,
    gap_text,
    gap_threshold,
)
from sim_world.recording_motion import body_rates
from sim_world.scenario_fields import ScenarioError, field_error, finite_number, mapping

# message type -> how to reach the pose (TFMessage: per transform)
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage")
TF_TYPE = "tf2_msgs/msg/TFMessage"
RECORDING_KEYS = ("bag", "topic", "frame", "max_gap", "strict", "extrapolate")


class RecordingError(ScenarioError):
    """A leader recording cannot be used; the message names the bag and the topic."""


def _error(bag: Any, topic: str | None, problem: str) -> RecordingError:
    where = f"leader bag {bag}" + (f", topic {topic}" if topic else "")
    return RecordingError(f"{where}: {problem}")


@dataclass(frozen=True)
class Recording:
    """Validated planar poses of one topic of a bag (the span a run uses).

    Attributes:
        bag: the bag path (as given); topic: the topic; msgtype: its message type.
        frame: the header ``frame_id`` the poses are in; child_frame: the TF child frame
            (TFMessage), else the message's ``child_frame_id`` (Odometry) or "".
        stamp0_ns: header stamp of the first pose (ns).
        t_ns: ``(N,)`` header stamps minus ``stamp0_ns`` (ns), strictly increasing.
        pose: ``(N, 3)`` [x, y, yaw] (m, m, rad) in ``frame``; yaw unwrapped (shortest angle
            between consecutive poses).
        max_gap: the gap threshold used (s); gaps: the :class:`Gap` s longer than it.
        span: the time read (s after the first pose; None: the whole recording).
    """

    bag: str
    topic: str
    msgtype: str
    frame: str
    child_frame: str
    stamp0_ns: int
    t_ns: np.ndarray
    pose: np.ndarray
    max_gap: float = MAX_GAP
    gaps: tuple[Gap, ...] = ()
    span: float | None = None

    @property
    def duration(self) -> float:
        """Time from the first to the last pose (s)."""
        return float(self.t_ns[-1]) * 1e-9

    @property
    def t(self) -> np.ndarray:
        """``(N,)`` stamps after the first pose (s)."""
        return self.t_ns * 1e-9

    def pieces(self) -> list[tuple[int, int]]:
        """Index ranges ``[(start, stop), ...]`` of the poses between the gaps."""
        cuts = [0] + [g.index + 1 for g in self.gaps] + [len(self.t_ns)]
        return list(zip(cuts[:-1], cuts[1:]))


@dataclass(frozen=True)
class RecordedTrajectory(LeaderTrajectory):
    """A :class:`LeaderTrajectory` sampled from a :class:`Recording` (shifted to the scenario's
    start). ``nu`` is the fitted body velocity of the recording (module docstring), interpolated;
    ``lateral_acc`` = dv/dt + u r of it; ``delta`` is not recorded: NaN. For t < 0 the leader
    drives straight at ``initial_speed`` = u(0) (as the model leader does). Gaps are bridged
    (module docstring) with ``extrapolate`` s of dead-reckoning."""

    recording: Recording
    extrapolate: float = MAX_EXTRAPOLATION


class _Topics(NamedTuple):
    types: dict[str, str]                          # every topic of the bag -> message type
    encodings: dict[str, str]                      # every topic -> serialization ("cdr")
    messages: dict[str, list[tuple[int, bytes]]]   # topics read: (log time ns, CDR), by log time
    problems: list[str]                            # damage met while reading


def _read_bag(bag: Path, topic: str | None) -> _Topics:
    """The one function reading the bag (:func:`formation_ctrl.bag.read_bag`): every topic's
    type, and the messages of ``topic`` (of every topic if None). Raises ``formation_ctrl.bag.BagError``."""
    data = bagmod.read_bag(bag, None if topic is None else [topic])
    return _Topics({n: _normal_type(t.msgtype) for n, t in data.topics.items()},
                   {n: t.encoding for n, t in data.topics.items()},
                   {n: sorted(zip(t.log_ns, t.data), key=lambda m: m[0])
                    for n, t in data.topics.items()}, list(data.problems))


def _normal_type(msgtype: str) -> str:
    """``pkg/Name`` -> ``pkg/msg/Name`` (both spellings occur in bags)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def _listing(types: Mapping[str, str], limit: int = 20) -> str:
    items = [f"{n} ({t})" for n, t in sorted(types.items())]
    more = f", ... ({len(items) - limit} more)" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more if items else "no topics at all"


def _pick_topic(bag: Any, topic: str | None, types: Mapping[str, str]) -> str:
    """The requested topic, checked to exist and to carry poses (or the bag's only pose
    topic when none is requested)."""
    poses = {n: t for n, t in types.items() if t in POSE_TYPES}
    kinds = ", ".join(t.rsplit("/", 1)[1] for t in POSE_TYPES)
    if topic is None or topic not in types:
        if not poses:
            raise _error(bag, topic, f"no pose topic in this bag (none of type {kinds}); it "
                         f"contains: {_listing(types)}")
        if topic is None and len(poses) == 1:
            return next(iter(poses))
        what = "choose one" if topic is None else f"no topic {topic}"
        raise _error(bag, topic, f"{what}; pose topics of this bag: {_listing(poses)} (all "
                     f"topics: {_listing(types)})")
    if types[topic] not in POSE_TYPES:
        raise _error(bag, topic, f"is of type {types[topic]}, not one of {kinds}; pose topics "
                     f"of this bag: {_listing(poses) if poses else 'none'}")
    return topic


def _yaw(q: Any, bag: Any, topic: str, i: int) -> float:
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = x * x + y * y + z * z + w * w
    if not math.isfinite(n) or n < 1e-12:
        raise _error(bag, topic, f"message {i}: orientation quaternion {[x, y, z, w]} is not a "
                     "finite non-zero rotation")
    return math.atan2(2.0 * (w * z + x * y), n - 2.0 * (y * y + z * z))


_Rows = list[tuple[int, float, float, float]]     # (header stamp ns, x, y, yaw)


def _tf_rows(msgs: list[Any], frame: str | None, bag: Any, topic: str
             ) -> tuple[_Rows, set[str], set[str]]:
    """Rows, parent frames and child frames of the transforms to ``frame`` (the only child
    frame of the topic if None)."""
    rows, frames, found = [], set(), set()
    for i, m in enumerate(msgs):
        for tr in m.transforms:
            found.add(tr.child_frame_id)
            if frame is None or tr.child_frame_id == frame:
                frames.add(tr.header.frame_id)
                rows.append((stamp_of(tr), float(tr.transform.translation.x),
                             float(tr.transform.translation.y),
                             _yaw(tr.transform.rotation, bag, topic, i)))
    if frame is None and len(found) > 1 or frame is not None and frame not in found:
        what = "several transforms" if frame is None else f"no transform to {frame}"
        raise _error(bag, topic, f"{what}; choose the leader's frame among the child frames "
                     f"{', '.join(sorted(found)) or '(none)'}")
    return rows, frames, found if frame is None else {frame}


def _pose_rows(msgtype: str, msgs: list[Any], bag: Any, topic: str
               ) -> tuple[_Rows, set[str], set[str]]:
    """Rows, header frames and child frames (Odometry) of PoseStamped, PoseWithCovariance-
    Stamped or Odometry messages."""
    rows, frames, children = [], set(), set()
    for i, m in enumerate(msgs):
        p = m.pose if msgtype == POSE_TYPES[0] else m.pose.pose
        frames.add(m.header.frame_id)
        children.add(getattr(m, "child_frame_id", ""))
        rows.append((stamp_of(m), float(p.position.x), float(p.position.y),
                     _yaw(p.orientation, bag, topic, i)))
    return rows, frames, children


def _poses(msgtype: str, msgs: list[Any], frame: str | None, bag: Any, topic: str
           ) -> tuple[_Rows, str, str]:
    """``[(stamp ns, x, y, yaw)]``, the header frame and the child frame of the messages."""
    if msgtype == TF_TYPE:
        rows, frames, children = _tf_rows(msgs, frame, bag, topic)
    elif frame is not None:
        raise _error(bag, topic, f"a frame ({frame}) picks a transform of a {TF_TYPE} "
                     f"topic; this topic is {msgtype}")
    else:
        rows, frames, children = _pose_rows(msgtype, msgs, bag, topic)
    if len(frames) > 1:
        raise _error(bag, topic, f"poses in several frames ({', '.join(sorted(frames))}); "
                     "a leader recording needs one")
    return rows, next(iter(frames), ""), next(iter(children), "")


def _check(stamps: np.ndarray, pose: np.ndarray, bag: Any, topic: str) -> None:
    """At least 2 poses, finite, strictly increasing stamps."""
    if len(stamps) < 2:
        raise _error(bag, topic, f"{len(stamps)} pose(s); a leader recording needs at least 2")
    bad = np.flatnonzero(~np.isfinite(pose).all(axis=1))
    if bad.size:
        raise _error(bag, topic, f"{bad.size} pose(s) with non-finite values (first: message "
                     f"{bad[0]}, {pose[bad[0]].tolist()})")
    step = np.diff(stamps)
    if np.all(step == 0):
        raise _error(bag, topic, f"all {len(stamps)} header stamps are equal ({stamps[0]} ns): "
                     "the publisher did not set header.stamp")
    back = np.flatnonzero(step <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise _error(bag, topic, f"header stamps not increasing: message {i} is stamped "
                     f"{(stamps[i] - stamps[0]) * 1e-9:.9f} s, message {i - 1} "
                     f"{(stamps[i - 1] - stamps[0]) * 1e-9:.9f} s (after the first stamp); "
                     f"{back.size} such step(s)")


_CACHE: dict[tuple, Recording] = {}


def load_recording(bag: str | Path, topic: str | None = None, frame: str | None = None,
                   max_gap: float | None = None, span: float | None = None,
                   strict: bool = False) -> Recording:
    """Read and validate the leader poses of ``topic`` in ``bag`` (cached per file state).

    Args:
        bag: rosbag2 directory or bare ``.mcap`` file.
        topic: the pose topic; None takes the bag's only pose topic.
        frame: TFMessage topics: the ``child_frame_id`` of the leader (needed when the topic
            carries several transforms); must be None for the other types.
        max_gap: longest time between consecutive poses that is not a gap (s; default
            :func:`gap_threshold`).
        span: read and check only the poses up to the first one after t = span (s after the
            first pose); None: the whole recording.
        strict: refuse a gap instead of listing it.

    Raises:
        RecordingError: naming the bag and the topic (unreadable bag, missing topic with the
            topics that exist, wrong type, < 2 poses, stamps not increasing, non-finite, a gap
            with ``strict``).
    """
    path = Path(bag)
    if not path.exists():
        raise _error(bag, topic, "no such file or directory")
    try:
        key = (str(path.resolve()), path.stat().st_mtime_ns, topic, frame,
               None if max_gap is None else float(max_gap), span, bool(strict))
    except OSError as err:
        raise _error(bag, topic, f"cannot open: {err.strerror}") from None
    if key not in _CACHE:
        _CACHE[key] = _load(path, bag, topic, frame, max_gap, span, strict)
    return _CACHE[key]


def _decode_span(raws: list[bytes], msgtype: str, frame: str | None, span: float | None,
                 bag: Any, topic: str) -> list[Any]:
    """The messages in the span: decoded in order up to the first whose pose is stamped more
    than ``span`` s after the first pose (that one included)."""
    store = bagmod.typestore()
    msgs, first = [], None
    for i, raw in enumerate(raws):
        try:
            msg = store.deserialize_cdr(raw, msgtype)
        except Exception as err:
            raise _error(bag, topic, f"message {i} cannot be decoded as {msgtype}: {err}"
                         ) from None
        msgs.append(msg)
        if span is None:
            continue
        if msgtype == TF_TYPE:
            stamps = [stamp_of(tr) for tr in msg.transforms
                      if frame is None or tr.child_frame_id == frame]
        else:
            stamps = [stamp_of(msg)]
        if stamps and first is None:
            first = stamps[0]
        if stamps and first is not None and (max(stamps) - first) * 1e-9 > span:
            break
    return msgs


def _load(path: Path, bag: Any, topic: str | None, frame: str | None,
          max_gap: float | None, span: float | None, strict: bool) -> Recording:
    try:
        found = _read_bag(path, topic)
    except Exception as err:
        raise _error(bag, topic, f"not a readable rosbag2 bag: {err}") from None
    topic = _pick_topic(bag, topic, found.types)
    msgtype = found.types[topic]
    if found.encodings[topic] != "cdr":
        raise _error(bag, topic, f"serialization {found.encodings[topic]!r}, not cdr")
    raws = [raw for _, raw in found.messages[topic]]
    msgs = _decode_span(raws, msgtype, frame, span, bag, topic)
    if found.problems and len(msgs) == len(raws):    # the damage is inside the span
        raise _error(bag, topic, "damaged bag: " + "; ".join(found.problems[:3]))
    rows, parent, child = _poses(msgtype, msgs, frame, bag, topic)
    stamps = np.array([r[0] for r in rows], dtype=np.int64)
    pose = np.array([r[1:] for r in rows], dtype=float).reshape(-1, 3)
    _check(stamps, pose, bag, topic)
    threshold = gap_threshold(stamps, max_gap)
    gaps = find_gaps(stamps, threshold)
    if strict and gaps:
        raise _error(bag, topic, f"{gap_text(gaps[0], threshold)}; {len(gaps)} gap(s) in the "
                     "span used (--strict refuses gaps; without it they are bridged)")
    pose[:, 2] = np.unwrap(pose[:, 2])
    return Recording(str(bag), topic, msgtype, parent, child, int(stamps[0]),
                     stamps - stamps[0], pose, threshold, gaps, span)


def recorded_trajectory(rec: Recording, initial: tuple[float, float, float], dt: float,
                        extrapolate: float = MAX_EXTRAPOLATION) -> RecordedTrajectory:
    """The recording moved to start at ``initial`` [x, y, psi] (m, m, rad; scenario frame) and
    sampled at t = 0, dt, ... up to its last pose (s); gaps bridged with up to ``extrapolate``
    s of dead-reckoning, then the pose held (module docstring).

    Raises:
        RecordingError: the recording is shorter than one step dt.
    """
    step_ns = int(round(dt * 1e9))
    n = int(rec.t_ns[-1] // step_ns) + 1
    if n < 2:
        raise _error(rec.bag, rec.topic, f"lasts {rec.duration:.3f} s, less than one world "
                     f"step ({dt} s)")
    rot = float(initial[2]) - rec.pose[0, 2]
    c, s = math.cos(rot), math.sin(rot)
    d = rec.pose[:, :2] - rec.pose[0, :2]
    moved = np.column_stack([initial[0] + c * d[:, 0] - s * d[:, 1],
                             initial[1] + s * d[:, 0] + c * d[:, 1], rec.pose[:, 2] + rot])
    body = body_rates(rec.t, moved, rec.pieces())              # [u, v, r] at each pose
    tk = (np.arange(n, dtype=np.int64) * step_ns).astype(float)
    tr = rec.t_ns.astype(float)
    state = np.column_stack([np.interp(tk, tr, moved[:, j]) for j in range(3)])
    nu = np.column_stack([np.interp(tk, tr, body[:, j]) for j in range(3)])
    for b in bridges(rec, extrapolate, body):
        bridge_samples(b, tk * 1e-9, moved[b.gap.index:b.gap.index + 2], body[b.gap.index], state, nu)
    u = nu[:, 0]
    return RecordedTrajectory(t=np.arange(n) * dt, state=state, nu=nu,
                              delta=np.full(n, np.nan),
                              lateral_acc=np.gradient(nu[:, 1], dt) + u * nu[:, 2],
                              dt=float(dt), initial_speed=float(u[0]), recording=rec,
                              extrapolate=float(extrapolate))


def recording_config(section: Any) -> dict[str, Any]:
    """Validated ``leader.recording`` mapping: ``bag`` (path), ``topic`` (None: the bag's only
    pose topic), ``frame`` (TF child frame or None), ``max_gap`` (s; None or absent: the
    default of :func:`gap_threshold`), ``strict`` (refuse gaps; default false) and
    ``extrapolate`` (s of dead-reckoning into a gap, default :data:`MAX_EXTRAPOLATION`).

    Raises:
        ScenarioError: naming the field.
    """
    sec = mapping(section, "leader.recording")
    unknown = sorted(set(sec) - set(RECORDING_KEYS))
    if unknown:
        raise field_error("leader.recording", f"unknown keys {unknown}; known: "
                          f"{', '.join(RECORDING_KEYS)}")
    out: dict[str, Any] = {}
    for key in ("bag", "topic", "frame"):
        value = sec.get(key)
        if (value is None and key != "bag") or (isinstance(value, str) and value):
            out[key] = value
        else:
            raise field_error(f"leader.recording.{key}", f"expected a non-empty string, got "
                              f"{value!r}")
    out["max_gap"] = sec.get("max_gap")
    if out["max_gap"] is not None:
        out["max_gap"] = finite_number(out["max_gap"], "leader.recording.max_gap")
        if not out["max_gap"] > 0:
            raise field_error("leader.recording.max_gap", "must be > 0 (s)")
    out["strict"] = sec.get("strict", False)
    if not isinstance(out["strict"], bool):
        raise field_error("leader.recording.strict", f"expected true or false, got "
                          f"{out['strict']!r}")
    out["extrapolate"] = finite_number(sec.get("extrapolate", MAX_EXTRAPOLATION),
                                       "leader.recording.extrapolate")
    if not out["extrapolate"] >= 0:
        raise field_error("leader.recording.extrapolate", "must be >= 0 (s)")
    return out


def world_leader(scenario: Mapping[str, Any], dt: float, t_start: float, t_end: float
                 ) -> tuple[str, LeaderTrajectory, float]:
    """The leader of a scheme whose world has one (the scenario's ``leader`` section): its name
    (default "leader"), its trajectory and the run's end time (s), see :func:`scenario_leader`.

    Raises:
        ScenarioError: naming the field.
    """
    section = scenario.get("leader")
    if not isinstance(section, Mapping):
        raise field_error("leader", "missing or not a mapping")
    try:
        traj, t_end = scenario_leader(section, dt, t_start, t_end, scenario)
    except ScenarioError:
        raise
    except ValueError as exc:
        text = str(exc)
        raise field_error(text.split(":")[0], text.partition(":")[2].strip()) from None
    return str(section.get("name", "leader")), traj, t_end


def scenario_leader(section: Mapping[str, Any], dt: float, t_start: float, t_end: float,
                    scenario: Mapping[str, Any] | None = None
                    ) -> tuple[LeaderTrajectory, float]:
    """The leader trajectory of a scenario ``leader`` section and the run's end time (s).

    With ``recording``: :func:`recorded_trajectory` of :func:`load_recording` over the span
    up to ``t_end``, started at ``leader.initial`` {x, y, psi}, and ``t_end`` clipped to the
    recording's last sample. With ``regime`` (and the ``scenario``'s ``vehicle_class``): the
    class's model leader (:func:`sim_world.class_scenarios.model_leader`), replayed the same
    way. Without either: :func:`sim_world.leader_model.leader_trajectory` of the section,
    ``t_end`` unchanged.

    Raises:
        ScenarioError: naming the field (``leader.recording`` for a recording's problems).
    """
    model = {k: v for k, v in section.items() if k not in ("name", "recording", "regime")}
    if "recording" not in section and "regime" not in section:
        return leader_trajectory(model, dt, t_end), t_end
    start = leader_config(model)["initial"]
    initial = (start["x"], start["y"], start["psi"])
    if "recording" not in section:
        cls = scenario_class(scenario or {})
        if cls is None:
            raise field_error("leader.regime", "a model leader of a class needs the scenario's "
                              "vehicle_class")
        t_ns, pose = model_leader(cls, section["regime"])
        rec = Recording(bag=f"<model leader of class {cls.name}>", topic=section["regime"],
                        msgtype="model", frame="map", child_frame="", stamp0_ns=0, t_ns=t_ns,
                        pose=pose)
        traj = recorded_trajectory(rec, initial, dt, cls.max_extrapolation)
        return traj, _recorded_end(traj, t_start, t_end)
    rec_cfg = recording_config(section["recording"])
    extrapolate = rec_cfg.pop("extrapolate")
    try:
        traj = recorded_trajectory(load_recording(**rec_cfg, span=t_end), initial, dt,
                                   extrapolate)
    except RecordingError as err:
        raise field_error("leader.recording", str(err)) from None
    return traj, _recorded_end(traj, t_start, t_end)


def _recorded_end(traj: RecordedTrajectory, t_start: float, t_end: float) -> float:
    """The run's end (s): ``t_end`` clipped to the replayed leader's last sample."""
    end = min(t_end, float(traj.t[-1]))
    if end <= max(t_start, 0.0):
        raise field_error("leader.recording", f"the recording ({traj.t[-1]:.3f} s) ends before "
                          f"the run starts (t_start = {t_start} s)")
    return end


def recording_overrides(scenario: Mapping[str, Any], bag: str | Path, topic: str | None,
                        frame: str | None = None, t_end: float | None = None,
                        max_gap: float | None = None, strict: bool = False,
                        extrapolate: float = MAX_EXTRAPOLATION,
                        sections: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Top-level scenario overrides that drive the scenario's leader from a recording
    (``formation-run --leader-bag``): its ``leader`` section with ``recording`` (absolute bag
    path, the gap settings ``max_gap`` / ``strict`` / ``extrapolate`` s), and ``t_end``: the
    recording's duration unless ``t_end`` (s) is given (then only that span is checked).

    Args:
        sections: the scenario sections the scheme's world reads
            (``WorldSide.scenario_sections``; None: not declared).

    Raises:
        RecordingError: the scenario has no leader vehicle, or the recording is unusable.
    """
    leader = scenario.get("leader")
    if "leader" not in (sections or ("leader",)) or not isinstance(leader, dict):
        raise _error(bag, topic, f"scenario {scenario.get('name')} (scheme "
                     f"{scenario.get('scheme')}) has no leader vehicle to drive: its references "
                     "are not a world leader")
    rec = load_recording(bag, topic, frame, max_gap, t_end, strict)
    cfg = {"bag": str(Path(bag).resolve()), "topic": rec.topic, "frame": frame,
           "max_gap": None if max_gap is None else float(max_gap), "strict": bool(strict),
           "extrapolate": float(extrapolate)}
    return {"leader": {**leader, "recording": cfg},
            "t_end": float(rec.duration if t_end is None else t_end)}


def check_replayed(setup: Any) -> None:
    """Refuse a setup whose world does not replay its ``leader.recording`` (the scheme
    simulates its leader's own dynamics instead)."""
    if not isinstance(setup.leader_trajectory, RecordedTrajectory):
        rec = setup.scenario["leader"]["recording"]
        raise _error(rec["bag"], rec["topic"], f"scheme {setup.scenario['scheme']} cannot "
                     "replay a recorded leader: its world integrates the leader's dynamics from "
                     "their inputs instead of replaying a trajectory, and a pose recording gives "
                     "no inputs (accelerations, steering) to drive them")

"""Loading a recorded run for evaluation: bag -> :class:`RunData`, aligned series, commands.

Works on a rosbag2 directory or a bare ``.mcap`` file (:func:`formation_ctrl.bag.read_bag`),
finds the vehicles, their roles and the formation specification in the bag itself
(``/formation/run_info`` and the ``/<f>/status`` topics), and keeps header stamps (ns) next to
bag log times (ns); :meth:`RunData.time` turns stamps into scenario time
``t = t_start + stamp`` (s).

* Series: the messages of one topic sorted by header stamp, duplicated stamps dropped (first
  kept); :meth:`Series.at` aligns them on other stamps by exact match.
* Commands: every command kind of :mod:`formation_ctrl.commands` unpacked to its ``(n, 6)``
  packing (a DriveCommand as [acceleration, steering, 0, 0, 0, 0]).
* Specification: the *commanded* specification f_c of each step (status ``commanded``,
  forward-filled; the run_info parameters when there is no status), see
  :func:`commanded_specs`; its kind (``FormationSpec.kind``) from the statuses, else from the
  run_info's ``spec_kind`` (the bag says everything: no scheme needs to be installed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from formation_ctrl import bag as bagmod
from formation_ctrl.bag.layout import load_yaml
from formation_ctrl.commands import COMMAND_KINDS, drive_command
from formation_ctrl.slots import DISTANCE_BEARING, kind_value
from formation_ctrl.stamps import stamp_ns, times_of_ns
from formation_ctrl.topics import CLOCK_TOPIC, RUN_INFO_TOPIC, SUMMARY_TOPIC


class EvaluationError(Exception):
    """A bag cannot be evaluated; the message says why in one line.

    ``report`` (optional) is a multi-line description of what the bag contains.
    """

    def __init__(self, message: str, report: str | None = None) -> None:
        super().__init__(message)
        self.report = report


# --------------------------------------------------------------------------------------------
# decoding


@dataclass
class Series:
    """Messages of one topic sorted by header stamp (duplicated stamps: first kept)."""

    stamp_ns: np.ndarray                 # (n,) int64 header stamps
    recv_ns: np.ndarray                  # (n,) int64 bag log times
    values: np.ndarray                   # (n, k)

    def at(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(index into self, found mask)`` for each of ``stamps`` (exact match)."""
        return match_stamps(self.stamp_ns, stamps)


def match_stamps(sorted_ns: np.ndarray, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(index into sorted_ns, found mask)`` of each of ``stamps`` (ns, exact match; index
    clipped into range where not found)."""
    idx = np.searchsorted(sorted_ns, stamps)
    idx_c = np.clip(idx, 0, max(len(sorted_ns) - 1, 0))
    found = (idx < len(sorted_ns)) & (sorted_ns[idx_c] == stamps) if len(
        sorted_ns) else np.zeros(len(stamps), bool)
    return idx_c, found


def _sorted_series(stamps: np.ndarray, recv: np.ndarray, values: np.ndarray) -> Series:
    order = np.argsort(stamps, kind="stable")
    stamps, recv, values = stamps[order], recv[order], values[order]
    keep = np.ones(len(stamps), bool)
    keep[1:] = stamps[1:] != stamps[:-1]
    return Series(stamps[keep], recv[keep], values[keep])


STATUS_SCALARS = bagmod.STATUS_FLOATS + bagmod.STATUS_INTS     # from FollowerStatus.msg
STATUS_FLAGS = bagmod.STATUS_BOOLS


@dataclass
class StatusSeries:
    """Numeric FollowerStatus fields ``(n, ...)`` sorted by stamp."""

    stamp_ns: np.ndarray
    recv_ns: np.ndarray
    fields: dict[str, np.ndarray]        # scalars (n,), flags (n,) bool, arrays (n, m) NaN-padded
    specs: dict[str, np.ndarray]         # commanded/desired/measured: (n, 7) kind d phi el ox oy oz
    references: list[str]                # commanded.reference of the last status, split
    controller: str

    def at(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(index into self, found mask)`` for each of ``stamps`` (exact match)."""
        return match_stamps(self.stamp_ns, stamps)


def _pad(rows: list[Sequence[float]]) -> np.ndarray:
    m = max((len(r) for r in rows), default=0)
    out = np.full((len(rows), m), np.nan)
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


def decode_status(msgs: Sequence[Any], recv: Sequence[int]) -> StatusSeries:
    """FollowerStatus messages (deserialized by the bag reader) as arrays."""
    n = len(msgs)
    stamps = np.empty(n, np.int64)
    scal = {k: np.empty(n) for k in STATUS_SCALARS}
    flags = {k: np.empty(n, bool) for k in STATUS_FLAGS}
    arrays: dict[str, list] = {k: [] for k in bagmod.STATUS_ARRAYS}
    specs = {k: np.empty((n, 7)) for k in bagmod.STATUS_SPECS}
    refs, controller = "", ""
    for i, m in enumerate(msgs):
        stamps[i] = stamp_ns(m.header.stamp)
        for k in STATUS_SCALARS:
            scal[k][i] = getattr(m, k)
        for k in STATUS_FLAGS:
            flags[k][i] = getattr(m, k)
        for k in arrays:
            arrays[k].append(getattr(m, k, ()))       # a field newer than the bag: empty
        for k in specs:
            s = getattr(m, k)
            specs[k][i] = (s.kind, s.distance, s.bearing, s.elevation, s.offset.x, s.offset.y,
                           s.offset.z)
        refs, controller = m.commanded.reference, m.controller
    fields: dict[str, np.ndarray] = {**scal, **flags}
    for k, rows in arrays.items():
        fields[k] = _pad(rows)
    order = np.argsort(stamps, kind="stable")
    keep = np.ones(n, bool)
    keep[1:] = stamps[order][1:] != stamps[order][:-1]
    sel = order[keep]
    return StatusSeries(stamps[sel], np.asarray(recv, np.int64)[sel],
                        {k: v[sel] for k, v in fields.items()},
                        {k: v[sel] for k, v in specs.items()},
                        [r for r in refs.split(",") if r], controller)


# --------------------------------------------------------------------------------------------
# the run in a bag


@dataclass
class RunData:
    """Decoded content of a formation bag (``bag`` None: a simulated run built without one)."""

    path: Path
    bag: bagmod.BagData | None
    info: dict[str, Any]
    summary: dict[str, Any] | None
    poses: dict[str, Series]             # vehicle -> (n, 7)
    odom: dict[str, Series]              # vehicle -> (n, 13): pose 7 + body twist 6
    cmds: dict[str, Series]              # follower -> (n, 6)
    status: dict[str, StatusSeries]
    followers: list[str]
    references: dict[str, list[str]]     # follower -> reference names
    world_vehicles: list[str]
    scheme: str
    dt: float
    t_start: float
    problems: list[str] = field(default_factory=list)
    command_kind: dict[str, str] = field(default_factory=dict)   # follower -> twist/drive/wrench
    spec_kind: int = DISTANCE_BEARING    # FormationSpec kind of the run's specifications

    def time(self, stamp_ns: np.ndarray) -> np.ndarray:
        """Scenario time (s) of header stamps (ns): on the step grid exactly
        ``t_start + k * dt`` (the float the world and controllers use), else
        ``t_start + stamp`` (:func:`formation_ctrl.stamps.times_of_ns`)."""
        return times_of_ns(stamp_ns, self.t_start, self.dt)


def describe_contents(bag: bagmod.BagData) -> str:
    """Multi-line listing of a bag: files, topics with type, encoding and message count."""
    lines = [f"bag: {bag.path}", f"files: {', '.join(str(f.name) for f in bag.files)}",
             f"messages: {bag.n_messages} on {len(bag.topics)} topic(s)"]
    width = max((len(t) for t in bag.topics), default=5)
    for name, t in sorted(bag.topics.items()):
        enc = "" if t.encoding == "cdr" else f"  [encoding {t.encoding!r}]"
        lines.append(f"  {name:<{width}}  {t.msgtype or '(no schema)':<42} {t.count:>7}{enc}")
    for p in bag.problems:
        lines.append(f"problem: {p}")
    return "\n".join(lines)


def _vehicle_topics(bag: bagmod.BagData, suffix: str, msgtype: str, problems: list[str]
                    ) -> dict[str, bagmod.TopicInfo]:
    out = {}
    for name, t in bag.topics.items():
        if not name.endswith(suffix) or name.count("/") != 2 or not name.startswith("/"):
            continue
        if t.msgtype != msgtype:
            problems.append(f"{name} is {t.msgtype or 'of unknown type'}, not {msgtype}: ignored")
            continue
        if t.encoding != "cdr":
            raise EvaluationError(f"{bag.path}: topic {name} has message encoding "
                                  f"{t.encoding!r}; only 'cdr' can be decoded",
                                  describe_contents(bag))
        if t.count:
            out[name[1:-len(suffix)]] = t
    return out


def _no_formation_reason(bag: bagmod.BagData) -> str:
    types = sorted({t.msgtype for t in bag.topics.values()})
    geo = [t for t in types if t.startswith(("geometry_msgs/", "nav_msgs/", "tf2_msgs/"))]
    if not bag.topics:
        return "the bag has no topics"
    if not geo:
        return ("no formation can be evaluated: the bag carries no geometry_msgs, nav_msgs or tf "
                f"messages (only {', '.join(types)}); a formation bag has /<vehicle>/pose "
                "(geometry_msgs/msg/PoseStamped) and /formation/run_info")
    return ("no formation can be evaluated: no /<vehicle>/pose PoseStamped topic with a follower "
            "(/<follower>/status or /<follower>/cmd_vel) and its reference")


def mixed_runs(bag: bagmod.BagData) -> list[str]:
    """Problems if the bag holds more than one run: run_info records with different run ids,
    or a /clock (in log order) that repeats or goes back (two worlds in one ROS domain)."""
    out = []
    info = bag.topics.get(RUN_INFO_TOPIC)
    ids = set()
    for i in range(info.count if info is not None else 0):
        try:
            data = load_yaml(info.decode(i).data)
        except (bagmod.BagError, yaml.YAMLError, ValueError):
            continue
        if isinstance(data, dict):
            ids.add(repr(data.get("run_id")))
    if len(ids) > 1:
        out.append("two runs mixed in one bag: /formation/run_info of runs "
                   + ", ".join(sorted(ids)))
    clock = bag.topics.get(CLOCK_TOPIC)
    if clock is not None and clock.count > 1:
        try:
            stamps = np.array([stamp_ns(m.clock) for m in clock.decode_all()], np.int64)
        except (bagmod.BagError, ValueError):
            return out
        stamps = stamps[np.argsort(np.asarray(clock.log_ns, np.int64), kind="stable")]
        back = int(np.count_nonzero(np.diff(stamps) <= 0))
        if back:
            out.append(f"two runs mixed in one bag? /clock repeats or goes back {back} time(s)")
    return out


def load_run(path: str | Path) -> RunData:
    """Read and decode a formation bag.

    Raises:
        EvaluationError: not a bag, a wrong message encoding, or no formation in it (with a
            description of what the bag contains in ``report``).
    """
    path = Path(path)
    try:
        bag = bagmod.read_bag(path)
    except bagmod.BagError as err:
        raise EvaluationError(str(err)) from err
    problems = list(bag.problems)
    if bag.topics and all(t.encoding != "cdr" for t in bag.topics.values()):
        encs = sorted({t.encoding for t in bag.topics.values()})
        raise EvaluationError(f"{path}: message encoding {', '.join(map(repr, encs))} is not "
                              "'cdr' (ROS 2 CDR); the messages cannot be decoded",
                              describe_contents(bag))
    info: dict[str, Any] = {}
    summary = None
    for topic, target in ((RUN_INFO_TOPIC, "info"), (SUMMARY_TOPIC, "summary")):
        t = bag.topics.get(topic)
        if t is None or not t.count:
            if target == "info":
                problems.append("no /formation/run_info: roles and specification taken from "
                                "topics and statuses")
            else:
                problems.append("no /formation/summary (run ended without it: crashed or cut?)")
            continue
        try:
            data = load_yaml(t.decode(0).data)
            if not isinstance(data, dict):
                raise ValueError("not a mapping")
        except (bagmod.BagError, yaml.YAMLError, ValueError) as err:
            problems.append(f"{topic}: unreadable YAML ({err}); ignored")
            continue
        if target == "info":
            info = data
        else:
            summary = data
    problems += mixed_runs(bag)
    try:
        pose_t = _vehicle_topics(bag, "/pose", bagmod.POSE_TYPE, problems)
        odom_t = _vehicle_topics(bag, "/odom", bagmod.ODOM_TYPE, problems)
        cmd_t = {kind: _vehicle_topics(bag, COMMAND_KINDS[kind].topic("")[1:],
                                       COMMAND_KINDS[kind].type_name, problems)
                 for kind in COMMAND_KINDS}
        stat_t = _vehicle_topics(bag, "/status", bagmod.STATUS_TYPE, problems)
        poses = {v: _sorted_series(*_dec(t, 7)) for v, t in pose_t.items()}
        odom = {}
        for v, t in odom_t.items():
            st, p = bagmod.decode_stamped(t.data, 7, child_frame=True)
            _, tw = bagmod.decode_stamped(t.data, 6, child_frame=True, skip_doubles=43)
            odom[v] = _sorted_series(st, np.asarray(t.log_ns, np.int64), np.hstack([p, tw]))
        cmds, command_kind = {}, {}
        for kind, topics in cmd_t.items():
            for v, t in topics.items():
                cmds[v], command_kind[v] = _command_series(kind, t), kind
        status = {}
        for v, t in stat_t.items():
            try:
                status[v] = decode_status(t.decode_all(), t.log_ns)
            except Exception as err:
                problems.append(f"/{v}/status: cannot decode ({err}); statuses ignored")
    except bagmod.BagError as err:
        raise EvaluationError(f"{path}: {err}", describe_contents(bag)) from err
    for v, s in odom.items():          # odometry stands in for a missing pose topic
        if v not in poses:
            poses[v] = Series(s.stamp_ns, s.recv_ns, s.values[:, :7])
    scheme = str(info.get("scheme") or "")
    followers = [f for f in info.get("follower_names", []) if f in poses]
    if not followers:
        followers = sorted(set(status) | set(cmds))
        followers = [f for f in followers if f in poses]
    references: dict[str, list[str]] = {}
    info_refs = [r for r in info.get("reference_names", [])]
    for f in followers:
        refs = info_refs or (status[f].references if f in status else [])
        if not refs and "leader" in poses:
            refs = ["leader"]
        references[f] = refs
    missing = sorted({r for f in followers for r in references[f] if r not in poses})
    if missing:
        problems.append(f"reference pose(s) {', '.join(missing)} missing from the bag")
    followers = [f for f in followers if references[f] and all(r in poses for r in references[f])]
    if not followers:
        raise EvaluationError(f"{path}: {_no_formation_reason(bag)}", describe_contents(bag))
    if not scheme:
        scheme = "unknown"
    dt = float(info.get("dt") or 0.0)
    if not dt:
        st = poses[followers[0]].stamp_ns
        dt = float(np.median(np.diff(st))) * 1e-9 if len(st) > 1 else 0.01
        problems.append(f"dt not recorded; {dt:g} s estimated from the pose stamps")
    world = [v for v in info.get("world_vehicles", []) if v in poses] or sorted(
        v for v in poses if v not in {r for f in followers for r in references[f]}
        or v in ("leader",))
    return RunData(path, bag, info, summary, poses, odom, cmds, status, followers, references,
                   world, scheme, dt, float(info.get("t_start", 0.0)), problems, command_kind,
                   _spec_kind(info, status, followers, problems))


def _command_series(kind: str, t: bagmod.TopicInfo) -> Series:
    """Commands of one follower as the (n, 6) packing of :mod:`formation_ctrl.commands`."""
    if kind == "drive":   # DriveCommand: its 5 fields (formation_ctrl.commands.DRIVE_FIELDS)
        st, recv, vals = _dec(t, 5)
        return _sorted_series(st, recv, drive_command(vals))
    return _sorted_series(*_dec(t, 6))   # TwistStamped, WrenchStamped: 6 doubles after header


def _dec(t: bagmod.TopicInfo, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    st, vals = bagmod.decode_stamped(t.data, n)
    return st, np.asarray(t.log_ns, np.int64), vals


# --------------------------------------------------------------------------------------------
# specification kinds and the commanded specification


def _spec_kind(info: Mapping[str, Any], status: Mapping[str, StatusSeries],
               followers: Sequence[str], problems: list[str]) -> int:
    """The FormationSpec kind of a run: run_info ``spec_kind``, else the kind the followers'
    statuses report, else DISTANCE_BEARING."""
    recorded = info.get("spec_kind")
    if recorded is not None:
        try:
            return kind_value(recorded)
        except ValueError as err:
            problems.append(f"run_info spec_kind: {err}")
    kinds = {int(status[f].specs["commanded"][-1, 0]) for f in followers if f in status}
    return kinds.pop() if len(kinds) == 1 else DISTANCE_BEARING


def spec_from_params(params: Mapping[str, Any], kind: int) -> np.ndarray:
    """``(7,)`` spec [kind, d, phi, elevation, offset xyz] (m, rad) from a follower's recorded
    parameters (``spec.*``) and the kind of its specification."""
    off = list(params.get("spec.offset", [0.0, 0.0, 0.0])) + [0.0, 0.0, 0.0]
    return np.array([kind, float(params.get("spec.distance", 0.0)),
                     float(params.get("spec.bearing", 0.0)),
                     float(params.get("spec.elevation", 0.0)), *map(float, off[:3])])


def commanded_specs(run: RunData, f: str, stamps: np.ndarray) -> np.ndarray:
    """``(n, 7)`` commanded spec [kind, d, phi, elevation, offset xyz] at ``stamps``.

    From the statuses (the latest at or before each stamp; the first before it), else from the
    run_info parameters.
    """
    st = run.status.get(f)
    if st is not None and len(st.stamp_ns):
        idx = np.clip(np.searchsorted(st.stamp_ns, stamps, side="right") - 1, 0, None)
        return st.specs["commanded"][idx]
    params = (run.info.get("followers") or {}).get(f)
    if params is None:
        raise EvaluationError(f"{run.path}: no status and no recorded parameters for {f}: "
                              "its formation specification is unknown")
    return np.tile(spec_from_params(params, run.spec_kind), (len(stamps), 1))


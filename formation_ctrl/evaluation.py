"""Evaluation of a recorded run from its bag: metrics, pass/fail checks, seed-style figures.

Works on a rosbag2 directory or a bare ``.mcap`` file (:func:`formation_ctrl.bag.read_bag`),
finds the vehicles, their roles and the formation specification in the bag itself
(``/formation/run_info`` and the ``/<f>/status`` topics), and evaluates against the header
stamps (scenario time ``t = t_start + stamp``); bag log times serve only for command latency.

Definitions (decisions where the issue is silent):

* Desired slot and specification: the *commanded* specification f_c of each step (status
  ``commanded``, forward-filled; the run_info parameters when there is no status). Kinds:
  DISTANCE_BEARING ``p_des = p_L - d [cos(psi_L + phi), sin(psi_L + phi)]`` (seed 000 §5.2);
  VIRTUAL_LEADER ``p_des = r_1v + d R(theta) q`` with q the VL1->VL2 unit vector (seed 001);
  BODY_OFFSET ``p_des = p_L + R(psi_L) l`` (its d, phi are those of the offset).
* Position error ``e_p = R^T(psi_ref) (p_des - p)`` (m), reference axes: the leader's heading,
  or the VL1->VL2 direction; components longitudinal (x) and lateral (y). Planar for
  DISTANCE_BEARING/BODY_OFFSET (z ignored); 3-D for VIRTUAL_LEADER (level frame of the VL
  baseline, spec A §4.2, with the elevation of the spec; ``e_vert`` its z component).
* Distance/bearing errors ``d_c - d`` (m) and ``wrap(phi_c - phi)`` (rad), phi the seed's
  bearing (DISTANCE_BEARING/BODY_OFFSET) or theta from the VL1->VL2 line (VIRTUAL_LEADER).
* Times (:mod:`sim_world.metrics` definitions): "first" is the first sample time with
  |e_p| < threshold, "settle" the time of the first sample of the final run below it (None:
  never / still above at the end). Evaluated from t = 0 (the pre-initialisation before t = 0 is
  excluded) or from the first sample if later.
* Windows (t0, t1], open on the left like :mod:`sim_world.metrics`: ``all`` = from t0 to the
  end and ``steady`` = the last 40 % of it (t > 15 s for the 25 s V-shape run, spec §12); a
  scenario's ``evaluation.windows`` mapping or ``--window NAME=T0:T1`` add more.
* Commands: each own-pose stamp of a follower expects one ``cmd_vel`` with that stamp; missing
  ones are *missed*. Latency = log time of the command minus the latest log time of the poses it
  answers (own and references, same stamp); *late* = latency > min(0.2 dt, 5 ms).
* Leader term: status ``leader_term_estimate`` against ``leader_term_true`` where finite, else
  (DISTANCE_BEARING) the truth from the leader's recorded odometry, spec [5.4].
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import yaml

from formation_ctrl import bag as bagmod
from formation_ctrl.commands import COMMAND_KINDS
from formation_ctrl.geometry import formation_spec, leader_term, wrap
from formation_ctrl.pose import planar
from sim_world import metrics

THRESHOLDS_M = (0.1, 0.01)
KIND_NAMES = {v: k.lower() for k, v in bagmod.SPEC_KINDS.items()}   # from FormationSpec.msg
SCHEME_KIND = {"nn_leader_follower": 0, "virtual_leader": 1, "multibody": 2}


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
        idx = np.searchsorted(self.stamp_ns, stamps)
        idx_c = np.clip(idx, 0, max(len(self.stamp_ns) - 1, 0))
        found = (idx < len(self.stamp_ns)) & (self.stamp_ns[idx_c] == stamps) if len(
            self.stamp_ns) else np.zeros(len(stamps), bool)
        return idx_c, found


def _sorted_series(stamps: np.ndarray, recv: np.ndarray, values: np.ndarray) -> Series:
    order = np.argsort(stamps, kind="stable")
    stamps, recv, values = stamps[order], recv[order], values[order]
    keep = np.ones(len(stamps), bool)
    keep[1:] = stamps[1:] != stamps[:-1]
    return Series(stamps[keep], recv[keep], values[keep])


STATUS_SCALARS = bagmod.STATUS_FLOATS + bagmod.STATUS_INTS
STATUS_FLAGS = bagmod.STATUS_BOOLS


@dataclass
class StatusSeries:
    """Numeric FollowerStatus fields ``(n, ...)`` sorted by stamp."""

    stamp_ns: np.ndarray
    recv_ns: np.ndarray
    fields: dict[str, np.ndarray]        # scalars (n,), flags (n,) bool, arrays (n, m) NaN-padded
    specs: dict[str, np.ndarray]         # commanded/desired/measured -> (n, 7): kind d phi el ox oy oz
    references: list[str]                # commanded.reference of the last status, split
    controller: str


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
        st = m.header.stamp
        stamps[i] = st.sec * 1_000_000_000 + st.nanosec
        for k in STATUS_SCALARS:
            scal[k][i] = getattr(m, k)
        for k in STATUS_FLAGS:
            flags[k][i] = getattr(m, k)
        for k in arrays:
            arrays[k].append(getattr(m, k))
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
    """Decoded content of a formation bag."""

    path: Path
    bag: bagmod.BagData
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

    def time(self, stamp_ns: np.ndarray) -> np.ndarray:
        """Scenario time (s) of header stamps (ns): on the step grid exactly
        ``t_start + k * dt`` (the float the world and controllers use), else
        ``t_start + stamp``."""
        ns = np.asarray(stamp_ns, dtype=np.int64)
        dt_ns = int(round(self.dt * 1e9))
        if dt_ns <= 0:
            return self.t_start + ns * 1e-9
        k, rem = np.divmod(ns, dt_ns)
        return np.where(rem == 0, self.t_start + k * self.dt, self.t_start + ns * 1e-9)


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
    for topic, target in ((bagmod.RUN_INFO_TOPIC, "info"), (bagmod.SUMMARY_TOPIC, "summary")):
        t = bag.topics.get(topic)
        if t is None or not t.count:
            if target == "info":
                problems.append("no /formation/run_info: roles and specification taken from "
                                "topics and statuses")
            else:
                problems.append("no /formation/summary (run ended without it: crashed or cut?)")
            continue
        try:
            data = yaml.safe_load(t.decode(0).data)
            if not isinstance(data, dict):
                raise ValueError("not a mapping")
        except (bagmod.BagError, yaml.YAMLError, ValueError) as err:
            problems.append(f"{topic}: unreadable YAML ({err}); ignored")
            continue
        if target == "info":
            info = data
        else:
            summary = data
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
            except Exception as err:  # noqa: BLE001 - rosbags raises assorted decode errors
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
        kinds = {int(status[f].specs["commanded"][-1, 0]) for f in followers if f in status}
        scheme = {0: "nn_leader_follower", 1: "virtual_leader", 2: "multibody"}.get(
            kinds.pop() if len(kinds) == 1 else -1, "unknown")
    dt = float(info.get("dt") or 0.0)
    if not dt:
        st = poses[followers[0]].stamp_ns
        dt = float(np.median(np.diff(st))) * 1e-9 if len(st) > 1 else 0.01
        problems.append(f"dt not recorded; {dt:g} s estimated from the pose stamps")
    world = [v for v in info.get("world_vehicles", []) if v in poses] or sorted(
        v for v in poses if v not in {r for f in followers for r in references[f]}
        or v in ("leader",))
    return RunData(path, bag, info, summary, poses, odom, cmds, status, followers, references,
                   world, scheme, dt, float(info.get("t_start", 0.0)), problems, command_kind)


def _command_series(kind: str, t: bagmod.TopicInfo) -> Series:
    """Commands of one follower as the (n, 6) packing of :mod:`formation_ctrl.commands`."""
    if kind == "drive":   # DriveCommand: steering, steering rate, speed, acceleration, jerk
        st, recv, vals = _dec(t, 5)
        packed = np.zeros((len(vals), 6))
        packed[:, 0], packed[:, 1] = vals[:, 3], vals[:, 0]
        return _sorted_series(st, recv, packed)
    return _sorted_series(*_dec(t, 6))   # TwistStamped, WrenchStamped: 6 doubles after header


def _dec(t: bagmod.TopicInfo, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    st, vals = bagmod.decode_stamped(t.data, n)
    return st, np.asarray(t.log_ns, np.int64), vals


# --------------------------------------------------------------------------------------------
# geometry of the formation


def _spec_from_params(params: Mapping[str, Any], scheme: str) -> np.ndarray:
    kind = SCHEME_KIND.get(scheme, 0)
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
    return np.tile(_spec_from_params(params, run.scheme), (len(stamps), 1))


def formation_geometry(kind: np.ndarray, spec: np.ndarray, refs: np.ndarray, own: np.ndarray
                       ) -> dict[str, np.ndarray]:
    """Desired slot, measured spec and errors of one follower over time.

    Args:
        kind: ``(n,)`` FormationSpec kind per step.
        spec: ``(n, 7)`` commanded spec [kind, d, phi, elevation, ox, oy, oz].
        refs: ``(n, n_ref, 7)`` reference poses (leader, or vl1 and vl2), map.
        own: ``(n, 7)`` follower poses, map.

    Returns:
        dict of ``(n,)`` arrays: ``d``, ``phi`` (measured), ``d_c``, ``phi_c``, ``e_d`` (m),
        ``e_phi`` (rad), ``e_long``, ``e_lat``, ``e_norm`` (m) and ``(n, 2)`` ``p_des``.
    """
    n = len(own)
    p = planar(own)
    lead = planar(refs[:, 0])
    d_c, phi_c = spec[:, 1].copy(), spec[:, 2].copy()
    d, phi, _, _ = formation_spec(lead, p)
    frame = lead[:, 2].copy()
    p_des = np.empty((n, 2))
    e_vert = np.zeros(n)
    vl = kind == 1
    if np.any(vl) and refs.shape[1] >= 2:
        x_b, y_b, z_b = _level_frame(refs[vl, 1, :3] - refs[vl, 0, :3])
        el = spec[vl, 3]
        b = d_c[vl, None] * np.stack([np.cos(el) * np.cos(phi_c[vl]),
                                      np.cos(el) * np.sin(phi_c[vl]), np.sin(el)], axis=-1)
        r_des = refs[vl, 0, :3] + b[:, :1] * x_b + b[:, 1:2] * y_b + b[:, 2:3] * z_b
        p_des[vl] = r_des[:, :2]
        rel = own[vl, :3] - refs[vl, 0, :3]
        d[vl] = np.linalg.norm(rel, axis=-1)
        phi[vl] = np.arctan2(np.sum(rel * y_b, -1), np.sum(rel * x_b, -1))
        frame[vl] = np.arctan2(x_b[:, 1], x_b[:, 0])
        e_vert[vl] = r_des[:, 2] - own[vl, 2]
    off = kind == 2
    if np.any(off):
        o = spec[off, 4:6]
        c, s = np.cos(lead[off, 2]), np.sin(lead[off, 2])
        p_des[off] = lead[off, :2] + np.stack([c * o[:, 0] - s * o[:, 1],
                                               s * o[:, 0] + c * o[:, 1]], axis=-1)
        d_c[off] = np.hypot(o[:, 0], o[:, 1])
        phi_c[off] = np.arctan2(-o[:, 1], -o[:, 0])
    db = ~(vl | off)
    if np.any(db):
        ang = lead[db, 2] + phi_c[db]
        p_des[db] = lead[db, :2] - d_c[db, None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    err = p_des - p[:, :2]
    c, s = np.cos(frame), np.sin(frame)
    e_long = c * err[:, 0] + s * err[:, 1]
    e_lat = -s * err[:, 0] + c * err[:, 1]
    if np.any(vl) and refs.shape[1] >= 2:
        # 3-D virtual-leader slots: along/across the (level) VL baseline, exact 3-D norm
        err3 = np.zeros((n, 3))
        err3[:, 0], err3[:, 1] = err[:, 0], err[:, 1]
        err3[:, 2] = e_vert
        e_long[vl] = np.sum(err3[vl] * x_b, -1)
        e_lat[vl] = np.sum(err3[vl] * y_b, -1)
        e_vert[vl] = np.sum(err3[vl] * z_b, -1)
    return {"d": d, "phi": phi, "d_c": d_c, "phi_c": phi_c, "e_d": d_c - d,
            "e_phi": wrap(phi_c - phi), "e_long": e_long, "e_lat": e_lat, "e_vert": e_vert,
            "e_norm": np.sqrt(e_long ** 2 + e_lat ** 2 + e_vert ** 2), "p_des": p_des}


def _level_frame(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Level frame B of a VL baseline ``p`` ``(n, 3)`` (spec A §4.2): x along p, z up-ish."""
    x_b = p / np.linalg.norm(p, axis=-1, keepdims=True)
    ez = np.array([0.0, 0.0, 1.0])
    z_b = ez - x_b[:, 2:3] * x_b
    z_b /= np.linalg.norm(z_b, axis=-1, keepdims=True)
    y_b = np.cross(z_b, x_b)
    return x_b, y_b, z_b


# --------------------------------------------------------------------------------------------
# metrics


def first_and_settle(t: np.ndarray, e: np.ndarray, threshold: float
                     ) -> tuple[float | None, float | None]:
    """First time ``e < threshold`` and the time from which it stays below (s; None: never).

    Uses :func:`sim_world.metrics.first_time_below` / ``settle_time_below`` so offline and bag
    metrics agree; non-finite samples are dropped first.
    """
    ok = np.isfinite(e)
    t, e = np.asarray(t)[ok], np.asarray(e)[ok]
    if not len(t):
        return None, None
    t_min = float(t[0])
    first = metrics.first_time_below(t, e, threshold, t_min)
    settle = metrics.settle_time_below(t, e, threshold, t_min)
    return (None if math.isnan(first) else first), (None if math.isnan(settle) else settle)


def _max(a: np.ndarray) -> float | None:
    a = np.abs(a[np.isfinite(a)])
    return float(a.max()) if a.size else None


def _rms(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def _in_window(t: np.ndarray, a: float, b: float) -> np.ndarray:
    """Samples of window (a, b] (open on the left, like :mod:`sim_world.metrics`); a window
    starting at the first sample includes it. Bounds carry 1 ns of slack for float round-off."""
    eps = 1e-9
    return ((t > a + eps) | (t == t[0]) & (a <= t[0] + eps)) & (t <= b + eps)


def window_metrics(g: Mapping[str, np.ndarray], sel: np.ndarray) -> dict[str, Any]:
    """Max and RMS of the formation errors over the samples ``sel`` (bool mask)."""
    return {"n_samples": int(sel.sum()),
            "max_position_error": _max(g["e_norm"][sel]),
            "rms_position_error": _rms(g["e_norm"][sel]),
            "max_longitudinal_error": _max(g["e_long"][sel]),
            "max_lateral_error": _max(g["e_lat"][sel]),
            "max_distance_error": _max(g["e_d"][sel]),
            "rms_distance_error": _rms(g["e_d"][sel]),
            "max_bearing_error": _max(g["e_phi"][sel]),
            "rms_bearing_error": _rms(g["e_phi"][sel])}


def default_windows(run: RunData, t0: float, t_end: float) -> dict[str, tuple[float, float]]:
    """``all`` and ``steady`` (last 40 %), plus the scenario's ``evaluation.windows``."""
    out = {"all": (t0, t_end), "steady": (t_end - 0.4 * (t_end - t0), t_end)}
    scen = run.info.get("scenario") or {}
    extra = (scen.get("evaluation") or {}).get("windows") if isinstance(scen, dict) else None
    if isinstance(extra, dict):
        for name, span in extra.items():
            try:
                a, b = (float(v) if v is not None else None for v in span)
                out[str(name)] = (a if a is not None else t0, b if b is not None else t_end)
            except (TypeError, ValueError):
                run.problems.append(f"scenario evaluation.windows.{name}: expected [t0, t1]")
    return out


def _latency(run: RunData, f: str, stamps: np.ndarray) -> dict[str, Any]:
    own = run.poses[f]
    expected = own.stamp_ns
    cmd = run.cmds.get(f)
    period = run.dt
    limit = min(0.2 * period, 0.005)
    out: dict[str, Any] = {"expected": int(len(expected)), "late_limit_ms": limit * 1e3}
    if cmd is None:
        out.update(received=0, missed=int(len(expected)), late=None, latency_ms=None)
        return out
    idx, found = cmd.at(expected)
    out["received"] = int(found.sum())
    out["missed"] = int((~found).sum())
    inputs = own.recv_ns[found].astype(np.int64)
    for r in run.references[f]:
        ri, rf = run.poses[r].at(expected[found])
        inputs = np.where(rf, np.maximum(inputs, run.poses[r].recv_ns[ri]), inputs)
    lat = (cmd.recv_ns[idx[found]] - inputs) * 1e-9
    out["late"] = int((lat > limit).sum())
    out["latency_ms"] = ({"median": float(np.median(lat) * 1e3),
                          "p99": float(np.percentile(lat, 99) * 1e3),
                          "max": float(lat.max() * 1e3)} if lat.size else None)
    if out["missed"]:
        t_miss = run.time(expected[~found])
        out["first_missed_t"] = float(t_miss[0])
    return out


def _effort(run: RunData, f: str, t0: float) -> dict[str, Any] | None:
    cmd = run.cmds.get(f)
    if cmd is None or len(cmd.stamp_ns) < 2:
        return None
    t = run.time(cmd.stamp_ns)
    sel = t >= t0
    u, r = cmd.values[sel, 0], cmd.values[sel, 5]
    if u.size < 2:
        return None
    tt = t[sel]
    if run.command_kind.get(f) == "drive":   # car: [a_x, delta]
        steer = cmd.values[sel, 1]
        return {"accel_min": float(u.min()), "accel_max": float(u.max()), "accel_rms": _rms(u),
                "steering_max_abs": _max(steer), "steering_rms": _rms(steer),
                "steering_rate_max_abs": _max(np.diff(steer) / np.diff(tt))}
    if run.command_kind.get(f) == "wrench":  # body forces [X, Y, 0, 0, 0, N]
        return {"force_x_max_abs": _max(u), "force_y_max_abs": _max(cmd.values[sel, 1]),
                "moment_max_abs": _max(r)}
    acc = np.diff(u) / np.diff(tt)
    return {"speed_min": float(u.min()), "speed_max": float(u.max()),
            "yaw_rate_max_abs": _max(r), "yaw_rate_rms": _rms(r), "accel_rms": _rms(acc),
            "accel_max_abs": _max(acc)}


def _saturation(st: StatusSeries | None, t: np.ndarray | None = None) -> dict[str, int] | None:
    if st is None:
        return None
    out = {k: int(st.fields[k].sum()) for k in STATUS_FLAGS}
    out["missed_inputs_final"] = int(st.fields["missed_inputs"][-1]) if len(st.stamp_ns) else 0
    return out


def _leader_truth(run: RunData, f: str, stamps: np.ndarray, g: Mapping[str, np.ndarray]
                  ) -> np.ndarray | None:
    refs = run.references[f]
    if not refs or refs[0] not in run.odom:
        return None
    od = run.odom[refs[0]]
    idx, found = od.at(stamps)
    if not found.any():
        return None
    nu = od.values[idx][:, [7, 8, 12]]
    truth = leader_term(g["d"], g["phi"], nu)
    truth[~found] = np.nan
    return truth


def _estimate(run: RunData, f: str, stamps: np.ndarray, t: np.ndarray,
              g: Mapping[str, np.ndarray], windows: Mapping[str, tuple[float, float]],
              kind: np.ndarray) -> dict[str, Any] | None:
    st = run.status.get(f)
    if st is None or st.fields["leader_term_estimate"].shape[1] == 0:
        return None
    idx, found = _status_at(st, stamps)
    est = st.fields["leader_term_estimate"][idx]
    est[~found] = np.nan
    truth = st.fields["leader_term_true"][idx] if st.fields["leader_term_true"].shape[1] else None
    source = "status"
    if truth is None or truth.shape != est.shape or not np.isfinite(truth).any():
        truth = _leader_truth(run, f, stamps, g) if np.all(kind == 0) else None
        source = "odometry"
        if truth is None or truth.shape[1] != est.shape[1]:
            return {"truth": None, "estimate_final": est[-1].tolist()}
    else:
        truth = truth.copy()
        truth[~found] = np.nan
    err = est - truth
    out: dict[str, Any] = {"truth_source": source, "windows": {}}
    for name, (a, b) in windows.items():
        sel = _in_window(t, a, b)
        out["windows"][name] = {"rms": [_rms(err[sel, j]) for j in range(err.shape[1])],
                                "max_abs": [_max(err[sel, j]) for j in range(err.shape[1])]}
    out["series"] = {"estimate": est, "truth": truth}
    return out


def _status_at(st: StatusSeries, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    idx = np.searchsorted(st.stamp_ns, stamps)
    idx_c = np.clip(idx, 0, len(st.stamp_ns) - 1)
    return idx_c, st.stamp_ns[idx_c] == stamps


def min_separation(run: RunData) -> dict[str, Any] | None:
    """Minimum distance (m) between any two world vehicles, with the pair and time."""
    names = [v for v in run.world_vehicles if v in run.poses]
    if len(names) < 2:
        return None
    common = run.poses[names[0]].stamp_ns
    for v in names[1:]:
        common = np.intersect1d(common, run.poses[v].stamp_ns, assume_unique=True)
    if not len(common):
        return None
    xy = np.stack([run.poses[v].values[run.poses[v].at(common)[0], :2] for v in names], axis=1)
    best = (math.inf, "", "", 0)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            dist = np.hypot(*(xy[:, i] - xy[:, j]).T)
            k = int(np.nanargmin(dist))
            if dist[k] < best[0]:
                best = (float(dist[k]), names[i], names[j], k)
    return {"distance": best[0], "pair": [best[1], best[2]],
            "t": float(run.time(common[best[3]]))}


@dataclass
class FollowerEval:
    """Aligned series of one follower (for figures) and its metrics."""

    name: str
    t: np.ndarray
    stamps: np.ndarray
    kind: np.ndarray
    geometry: dict[str, np.ndarray]
    own: np.ndarray
    refs: np.ndarray
    metrics: dict[str, Any]
    estimate: dict[str, np.ndarray] | None = None


def evaluate_follower(run: RunData, f: str, windows: Mapping[str, tuple[float, float]] | None,
                      t0: float) -> FollowerEval:
    """Metrics of one follower (see module docstring)."""
    own = run.poses[f]
    stamps = own.stamp_ns
    for r in run.references[f]:
        stamps = np.intersect1d(stamps, run.poses[r].stamp_ns, assume_unique=True)
    if not len(stamps):
        raise EvaluationError(f"{run.path}: {f} and its references {run.references[f]} share no "
                              "stamps")
    own_p = own.values[own.at(stamps)[0]]
    refs = np.stack([run.poses[r].values[run.poses[r].at(stamps)[0]] for r in run.references[f]],
                    axis=1)
    spec = commanded_specs(run, f, stamps)
    kind = spec[:, 0].astype(int)
    g = formation_geometry(kind, spec, refs, own_p)
    t = run.time(stamps)
    windows = dict(windows or {})
    m: dict[str, Any] = {
        "kind": KIND_NAMES.get(int(kind[-1]), str(kind[-1])),
        "references": run.references[f],
        "controller": run.status[f].controller if f in run.status else None,
        "spec_final": {"distance": float(g["d_c"][-1]), "bearing": float(g["phi_c"][-1]),
                       "offset": spec[-1, 4:7].tolist()},
        "n_samples": int(len(t)), "t_first": float(t[0]), "t_last": float(t[-1]),
        "final": {"position_error": float(g["e_norm"][-1]),
                  "longitudinal_error": float(g["e_long"][-1]),
                  "lateral_error": float(g["e_lat"][-1]),
                  "distance_error": float(g["e_d"][-1]), "bearing_error": float(g["e_phi"][-1])},
        "windows": {}, "convergence": {},
    }
    for name, (a, b) in windows.items():
        m["windows"][name] = window_metrics(g, _in_window(t, a, b))
    sel = t >= t0
    for thr in THRESHOLDS_M:
        first, settle = first_and_settle(t[sel], g["e_norm"][sel], thr)
        m["convergence"][f"{thr:g}"] = {"first": first, "settle": settle}
    m["effort"] = _effort(run, f, t0)
    m["saturation"] = _saturation(run.status.get(f))
    m["commands"] = _latency(run, f, stamps)
    est = _estimate(run, f, stamps, t, g, windows, kind)
    series = est.pop("series", None) if est else None
    m["estimate"] = est
    return FollowerEval(f, t, stamps, kind, g, own_p, refs, m, series)


# --------------------------------------------------------------------------------------------
# thresholds


GATES: dict[str, tuple[str, str]] = {
    # name -> (comparison, meaning)
    "max_error": ("<=", "worst follower's max |e_p| in the gate window (m)"),
    "rms_error": ("<=", "worst follower's RMS |e_p| in the gate window (m)"),
    "max_distance_error": ("<=", "worst max |d_c - d| in the gate window (m)"),
    "max_bearing_error": ("<=", "worst max |wrap(phi_c - phi)| in the gate window (rad)"),
    "max_settle_time": ("<=", "worst settle time below 0.1 m (s); never settled fails"),
    "min_separation": (">=", "minimum distance between any two vehicles (m)"),
    "max_missed": ("<=", "missed commands, any follower"),
    "max_late": ("<=", "late commands, any follower"),
    "max_saturated": ("<=", "speed/yaw-rate/steering saturated steps, any follower"),
    "max_estimate_rms": ("<=", "worst RMS of leader-term estimate error in the gate window"),
}


def load_thresholds(path: str | Path) -> dict[str, Any]:
    """Thresholds from a YAML file: a mapping of :data:`GATES` names (plus ``window``), at the
    top level or under ``thresholds:``.

    Raises:
        EvaluationError: unreadable file or unknown names.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise EvaluationError(f"{path}: cannot read thresholds: {err}") from err
    if isinstance(data, dict) and isinstance(data.get("thresholds"), dict):
        data = data["thresholds"]
    if not isinstance(data, dict):
        raise EvaluationError(f"{path}: thresholds must be a YAML mapping")
    return check_thresholds(data, str(path))


def check_thresholds(data: Mapping[str, Any], where: str = "thresholds") -> dict[str, Any]:
    """Validate a thresholds mapping (names of :data:`GATES`, numbers; ``window`` a name)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key == "window":
            out[key] = str(value)
            continue
        if key not in GATES:
            raise EvaluationError(f"{where}: unknown threshold {key!r}; known: "
                                  f"{', '.join(['window', *GATES])}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
                value):
            raise EvaluationError(f"{where}: threshold {key!r} must be a finite number")
        out[key] = float(value)
    return out


def _worst(values: Iterable[Any], smallest: bool = False) -> Any:
    vals = list(values)
    if any(v is None for v in vals):
        return None
    if not vals:
        return None
    return min(vals) if smallest else max(vals)


def gate_values(report: Mapping[str, Any], window: str) -> dict[str, Any]:
    """The value of every gate in :data:`GATES` from a report."""
    fol = report["followers"].values()

    def win(key: str) -> Any:
        return _worst(f["windows"].get(window, {}).get(key) for f in fol)

    def est_rms(f: Mapping[str, Any]) -> Any:
        e = f.get("estimate") or {}
        w = (e.get("windows") or {}).get(window)
        return None if not w else _worst(w["rms"])

    sep = report["formation"].get("min_separation")
    return {
        "max_error": win("max_position_error"), "rms_error": win("rms_position_error"),
        "max_distance_error": win("max_distance_error"),
        "max_bearing_error": win("max_bearing_error"),
        "max_settle_time": _worst(f["convergence"]["0.1"]["settle"] for f in fol),
        "min_separation": sep["distance"] if sep else None,
        "max_missed": _worst(f["commands"]["missed"] for f in fol),
        "max_late": _worst(f["commands"]["late"] for f in fol),
        "max_saturated": _worst(sum((f["saturation"] or {}).get(k, 0) for k in (
            "speed_saturated", "yaw_rate_saturated", "steering_saturated")) for f in fol),
        "max_estimate_rms": _worst(est_rms(f) for f in fol
                                   if (f.get("estimate") or {}).get("windows")),
    }


def apply_thresholds(report: dict[str, Any], thresholds: Mapping[str, Any]) -> bool:
    """Add ``checks`` and ``passed`` to ``report``; a missing value fails its check."""
    window = str(thresholds.get("window", "steady"))
    if window not in report["windows"]:
        raise EvaluationError(f"threshold window {window!r} is not one of "
                              f"{', '.join(report['windows'])}")
    values = gate_values(report, window)
    checks = []
    for key, limit in thresholds.items():
        if key == "window":
            continue
        op = GATES[key][0]
        v = values[key]
        ok = v is not None and (v <= limit if op == "<=" else v >= limit)
        checks.append({"name": key, "value": v, "op": op, "limit": limit, "passed": bool(ok),
                       "window": window})
    report["checks"] = checks
    report["passed"] = all(c["passed"] for c in checks)
    return report["passed"]


# --------------------------------------------------------------------------------------------
# top level


@dataclass
class Evaluation:
    """Result of :func:`evaluate`: the JSON-able ``report`` and the aligned series."""

    run: RunData
    report: dict[str, Any]
    followers: dict[str, FollowerEval]


def parse_window(text: str) -> tuple[str, tuple[float | None, float | None]]:
    """``NAME=T0:T1`` (either bound may be empty) -> (name, (t0, t1))."""
    m = re.fullmatch(r"\s*([A-Za-z_][\w-]*)\s*=\s*([-+\d.eE]*)\s*:\s*([-+\d.eE]*)\s*", text)
    if not m:
        raise EvaluationError(f"window {text!r}: expected NAME=T0:T1 (seconds, either may be "
                              "empty)")
    try:
        a = float(m.group(2)) if m.group(2) else None
        b = float(m.group(3)) if m.group(3) else None
    except ValueError as err:
        raise EvaluationError(f"window {text!r}: {err}") from err
    return m.group(1), (a, b)


def evaluate(path: str | Path, thresholds: Mapping[str, Any] | None = None,
             windows: Mapping[str, tuple[float | None, float | None]] | None = None
             ) -> Evaluation:
    """Evaluate a bag: every metric of issue 4, optionally checked against thresholds.

    Args:
        path: rosbag2 directory or ``.mcap`` file.
        thresholds: names of :data:`GATES` -> limits, and ``window`` (default ``steady``).
        windows: extra/overriding windows ``{name: (t0 | None, t1 | None)}`` (s, scenario time).

    Raises:
        EvaluationError: the bag cannot be evaluated (message says why).
    """
    run = load_run(path)
    t_all = np.concatenate([run.time(run.poses[f].stamp_ns) for f in run.followers])
    t_first, t_end = float(t_all.min()), float(t_all.max())
    t0 = max(0.0, t_first) if t_end > 0 else t_first
    wins = default_windows(run, t0, t_end)
    for name, (a, b) in (windows or {}).items():
        wins[name] = (t0 if a is None else a, t_end if b is None else b)
    evals = {f: evaluate_follower(run, f, wins, t0) for f in run.followers}
    summary = run.summary or {}
    misses = summary.get("misses") if isinstance(summary.get("misses"), dict) else {}
    for f, e in evals.items():
        e.metrics["commands"]["summary_misses"] = misses.get(f)
    report: dict[str, Any] = {
        "bag": str(run.path),
        "problems": run.problems,
        "run": {"run_id": run.info.get("run_id"), "scheme": run.scheme,
                "preset": run.info.get("preset"), "mode": run.info.get("mode"),
                "dt": run.dt, "t_start": run.t_start, "t_first": t_first, "t_end": t_end,
                "n_steps": run.info.get("n_steps"), "n_messages": run.bag.n_messages,
                "world_vehicles": run.world_vehicles, "followers": run.followers,
                "references": sorted({r for f in run.followers for r in run.references[f]}),
                "scenario": (run.info.get("scenario") or {}).get("name")
                if isinstance(run.info.get("scenario"), dict) else None},
        "windows": {k: list(v) for k, v in wins.items()},
        "followers": {f: e.metrics for f, e in evals.items()},
        "formation": {"min_separation": min_separation(run)},
        "summary": summary or None,
    }
    worst = {}
    for name in wins:
        vals = [e.metrics["windows"][name]["max_position_error"] for e in evals.values()]
        worst[name] = _worst(vals)
    report["formation"]["worst_max_position_error"] = worst
    if thresholds:
        apply_thresholds(report, check_thresholds(thresholds))
    return Evaluation(run, report, evals)


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return format(v, spec)


def format_table(ev: Evaluation, window: str = "steady") -> str:
    """Readable terminal table of an evaluation."""
    r = ev.report
    run = r["run"]
    lines = [f"bag {r['bag']}",
             f"run {run['run_id'] or '?'}  scheme {run['scheme']}  preset {run['preset'] or '-'}"
             f"  mode {run['mode'] or '?'}  dt {run['dt']:g} s  t {run['t_first']:.2f}.."
             f"{run['t_end']:.2f} s  {run['n_messages']} messages",
             f"followers {', '.join(run['followers'])}  references "
             f"{', '.join(run['references'])}"]
    for p in r["problems"]:
        lines.append(f"warning: {p}")
    wa, wb = r["windows"][window]
    head = (f"{'follower':<9}{'spec':>16} {'max|e|':>8} {'rms|e|':>8} {'max|ed|':>8} "
            f"{'max|eφ|':>8} {'first.1':>7} {'settle.1':>8} {'first.01':>8} {'settle.01':>9} "
            f"{'final|e|':>9} {'sat':>5} {'miss':>5} {'late':>5} {'lat.med':>7}")
    lines += ["", f"window '{window}' = [{wa:.2f}, {wb:.2f}] s; errors in m / rad, times in s,"
              " latency in ms", head, "-" * len(head)]
    for f, m in r["followers"].items():
        w = m["windows"][window]
        c1, c2 = m["convergence"]["0.1"], m["convergence"]["0.01"]
        sat = m["saturation"]
        nsat = None if sat is None else sum(sat[k] for k in ("speed_saturated",
                                                              "yaw_rate_saturated",
                                                              "steering_saturated"))
        cmd = m["commands"]
        spec = m["spec_final"]
        spec_s = (f"d={spec['distance']:.2f} φ={spec['bearing']:+.3f}")
        lat = (cmd.get("latency_ms") or {}).get("median")
        lines.append(
            f"{f:<9}{spec_s:>16} {_fmt(w['max_position_error']):>8} "
            f"{_fmt(w['rms_position_error']):>8} {_fmt(w['max_distance_error']):>8} "
            f"{_fmt(w['max_bearing_error']):>8} {_fmt(c1['first'], '.2f'):>7} "
            f"{_fmt(c1['settle'], '.2f'):>8} {_fmt(c2['first'], '.2f'):>8} "
            f"{_fmt(c2['settle'], '.2f'):>9} {_fmt(m['final']['position_error']):>9} "
            f"{_fmt(nsat, 'd'):>5} {_fmt(cmd['missed'], 'd'):>5} {_fmt(cmd['late'], 'd'):>5} "
            f"{_fmt(lat, '.2f'):>7}")
    lines.append("")
    for f, m in r["followers"].items():
        e = m.get("estimate")
        if e and e.get("windows"):
            rms = e["windows"][window]["rms"]
            lines.append(f"{f}: leader-term estimate error RMS ({window}, truth from "
                         f"{e['truth_source']}): " + ", ".join(_fmt(v) for v in rms))
        eff = m.get("effort")
        if eff and "steering_max_abs" in eff:
            lines.append(f"{f}: command a {eff['accel_min']:.2f}..{eff['accel_max']:.2f} m/s², "
                         f"max|δ| {_fmt(eff['steering_max_abs'])} rad, max|δ'| "
                         f"{_fmt(eff['steering_rate_max_abs'])} rad/s")
        elif eff and "moment_max_abs" in eff:
            lines.append(f"{f}: command max|X| {_fmt(eff['force_x_max_abs'])} N, max|Y| "
                         f"{_fmt(eff['force_y_max_abs'])} N, max|N| "
                         f"{_fmt(eff['moment_max_abs'])} N m")
        elif eff:
            lines.append(f"{f}: command u {eff['speed_min']:.2f}..{eff['speed_max']:.2f} m/s, "
                         f"max|r| {_fmt(eff['yaw_rate_max_abs'])} rad/s, accel RMS "
                         f"{_fmt(eff['accel_rms'])} m/s²")
    sep = r["formation"]["min_separation"]
    if sep:
        lines.append(f"minimum separation {sep['distance']:.3f} m ({sep['pair'][0]}–"
                     f"{sep['pair'][1]} at t = {sep['t']:.2f} s)")
    if r["run"].get("mode") == "lockstep":
        lines.append("lockstep run: command timing (late) is informational, it cannot change "
                     "the result")
    if r.get("summary"):
        s = r["summary"]
        lines.append("recorded summary: " + ", ".join(
            f"{k}={v}" for k, v in s.items() if not isinstance(v, (dict, list)))[:300])
        for key in ("misses", "latency"):
            if isinstance(s.get(key), dict):
                lines.append(f"recorded {key}: " + ", ".join(
                    f"{k}={_fmt(v, '.4g') if isinstance(v, float) else v}"
                    for k, v in s[key].items()))
    if "checks" in r:
        lines.append("")
        for c in r["checks"]:
            lines.append(f"{'PASS' if c['passed'] else 'FAIL'}  {c['name']} = "
                         f"{_fmt(c['value'], '.4g')} {c['op']} {c['limit']:g}  "
                         f"(window {c['window']})")
        lines.append("PASSED" if r["passed"] else "FAILED")
    return "\n".join(lines)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(ev: Evaluation, path: str | Path) -> Path:
    """Write the report (every figure; NaN as null) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable(ev.report), indent=1))
    return path


# --------------------------------------------------------------------------------------------
# figures (seed 000 Fig. 5.2 / 5.3 style)


def _snapshot_times(t: np.ndarray, n: int = 12) -> np.ndarray:
    t0 = max(0.0, float(t[0])) if t[-1] > 0 else float(t[0])
    return np.linspace(t0, float(t[-1]), n)


def make_figures(ev: Evaluation, out_dir: str | Path, snapshots: int = 12) -> list[Path]:
    """Write the seed-style PNG figures into ``out_dir``; returns their paths.

    ``trajectories.png`` (to scale, formation snapshots at regular times), ``spec.png``
    (formation specification convergence), ``commands.png`` (commanded speed and yaw rate vs
    the leader's), ``estimate.png`` (leader-term estimate vs truth, when recorded) and
    ``position_errors.png`` (longitudinal/lateral errors in reference axes).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = ev.run
    fes = list(ev.followers.values())
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    written = []
    ref_names = sorted({r for f in run.followers for r in run.references[f]})
    title = f"{run.info.get('run_id') or run.path.name} ({run.scheme})"

    # trajectories to scale with snapshots
    fig, ax = plt.subplots(figsize=(11, 6))
    for r in ref_names:
        p = run.poses[r].values
        ax.plot(p[:, 0], p[:, 1], "k-", lw=1.2, label=f"{r} (reference)")
    for i, fe in enumerate(fes):
        c = colors[i % len(colors)]
        ax.plot(fe.own[:, 0], fe.own[:, 1], "-", color=c, lw=1.0, label=f"{fe.name} trajectory")
        ax.plot(fe.geometry["p_des"][:, 0], fe.geometry["p_des"][:, 1], "--", color=c, lw=0.7,
                alpha=0.7, label=f"{fe.name} commanded slot")
    t_ref = fes[0].t
    for j, ts in enumerate(_snapshot_times(t_ref, snapshots)):
        pts = []
        for fe in fes:
            k = int(np.clip(np.searchsorted(fe.t, ts), 0, len(fe.t) - 1))
            pts.append(fe.own[k, :2])
            ax.plot(*fe.own[k, :2], "o", ms=4, mfc="none", color="0.3")
            ax.plot(*fe.geometry["p_des"][k], "x", ms=4, color="0.5")
        k0 = int(np.clip(np.searchsorted(fes[0].t, ts), 0, len(fes[0].t) - 1))
        refs_k = fes[0].refs[k0, :, :2]
        lead = refs_k[0]
        ax.plot(refs_k[:, 0], refs_k[:, 1], "ks-", ms=4, lw=0.8)
        if run.scheme == "virtual_leader":          # the shape itself: closed polygon
            poly = np.array([*pts, pts[0]])
            ax.plot(poly[:, 0], poly[:, 1], "-", color="0.6", lw=0.5)
        else:                                       # leader-follower: lines of sight
            for pt in pts:
                ax.plot([lead[0], pt[0]], [lead[1], pt[1]], "-", color="0.6", lw=0.5)
        ax.annotate(f"{j + 1}", lead, textcoords="offset points", xytext=(4, 6), fontsize=7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Formation trajectories (to scale), snapshots 1..{snapshots} at "
                 f"t = {_snapshot_times(t_ref, snapshots)[0]:.2f}..{t_ref[-1]:.2f} s — {title}")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    written.append(_save(fig, out / "trajectories.png"))

    # specification convergence
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    vl = run.scheme == "virtual_leader"
    for i, fe in enumerate(fes):
        c = colors[i % len(colors)]
        g = fe.geometry
        axs[0].plot(fe.t, g["d"], color=c, label=f"d {fe.name}")
        axs[0].plot(fe.t, g["d_c"], "--", color=c, lw=0.8)
        axs[1].plot(fe.t, g["phi"], color=c, label=f"{'θ' if vl else 'φ'} {fe.name}")
        axs[1].plot(fe.t, g["phi_c"], "--", color=c, lw=0.8)
    axs[0].set_ylabel("distance (m)")
    axs[1].set_ylabel("angle (rad)")
    axs[1].set_xlabel("t (s)")
    axs[0].set_title("Convergence of formation specifications (dashed: commanded)")
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=3)
    written.append(_save(fig, out / "spec.png"))

    # commands vs leader (cars: acceleration and steering, the seed's control-signal figure)
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    lead = ref_names[0] if ref_names else None
    cars = set(run.command_kind.values()) == {"drive"}
    for i, fe in enumerate(fes):
        cmd = run.cmds.get(fe.name)
        if cmd is None:
            continue
        tc = run.time(cmd.stamp_ns)
        car = run.command_kind.get(fe.name) == "drive"
        c = colors[i % len(colors)]
        axs[0].plot(tc, cmd.values[:, 0], color=c, label=f"{'a' if car else 'ū'} {fe.name}")
        axs[1].plot(tc, cmd.values[:, 1 if car else 5], color=c,
                    label=f"{'δ' if car else 'r̄'} {fe.name}")
    if cars:
        pass                       # the leader's speed and yaw rate are not comparable inputs
    elif lead in run.odom:
        od = run.odom[lead]
        tl = run.time(od.stamp_ns)
        axs[0].plot(tl, od.values[:, 7], "k--", label=f"u {lead}")
        axs[1].plot(tl, od.values[:, 12], "k--", label=f"r {lead}")
    elif lead in run.poses and len(run.poses[lead].stamp_ns) > 2:
        pl = planar(run.poses[lead].values)
        tl = run.time(run.poses[lead].stamp_ns)
        speed = np.hypot(np.diff(pl[:, 0]), np.diff(pl[:, 1])) / np.diff(tl)
        axs[0].plot(tl[1:], speed, "k--", label=f"speed {lead} (from poses)")
        axs[1].plot(tl[1:], np.diff(np.unwrap(pl[:, 2])) / np.diff(tl), "k--",
                    label=f"yaw rate {lead}")
    top, bottom, title = (("drive acceleration (m/s²)", "steering angle (rad)",
                           "Control signals: acceleration and road-wheel steering angle") if cars
                          else ("speed (m/s)", "yaw rate (rad/s)",
                                "Control signals and reference velocity"))
    axs[0].set_ylabel(top)
    axs[1].set_ylabel(bottom)
    axs[1].set_xlabel("t (s)")
    axs[0].set_title(title)
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=4)
    written.append(_save(fig, out / "commands.png"))

    # estimate vs truth
    with_est = [fe for fe in fes if fe.estimate is not None]
    if with_est:
        m = with_est[0].estimate["estimate"].shape[1]
        fig, axs = plt.subplots(m, 1, figsize=(9, 3 * m), sharex=True, squeeze=False)
        for i, fe in enumerate(with_est):
            c = colors[i % len(colors)]
            for j in range(m):
                axs[j, 0].plot(fe.t, fe.estimate["estimate"][:, j], color=c,
                               label=f"estimate {fe.name}")
                axs[j, 0].plot(fe.t, fe.estimate["truth"][:, j], "--", color=c, lw=0.8,
                               label=f"truth {fe.name}")
        for j in range(m):
            axs[j, 0].set_ylabel(f"Δ{j + 1} " + ("(m/s)" if j == 0 else "(rad/s)"))
            axs[j, 0].grid(alpha=0.3)
            axs[j, 0].legend(fontsize=7, ncol=3)
        axs[-1, 0].set_xlabel("t (s)")
        axs[0, 0].set_title("Approximation of the unknown leader term: estimate vs truth")
        written.append(_save(fig, out / "estimate.png"))

    # x-y position errors
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i, fe in enumerate(fes):
        c = colors[i % len(colors)]
        axs[0].plot(fe.t, fe.geometry["e_long"], color=c, label=fe.name)
        axs[1].plot(fe.t, fe.geometry["e_lat"], color=c, label=fe.name)
    axs[0].set_ylabel("x (m), longitudinal")
    axs[1].set_ylabel("y (m), lateral")
    axs[1].set_xlabel("t (s)")
    axs[0].set_title("Formation x-y position errors (reference axes, desired − actual)")
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=3)
    written.append(_save(fig, out / "position_errors.png"))
    return written


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# bag-driven re-run


def _controller_factory(scheme: str):
    try:
        from sim_world.schemes import scheme_module
        module = scheme_module(scheme)
    except (ImportError, KeyError) as err:
        raise EvaluationError(f"scheme {scheme!r} is not available for a re-run: {err}") from err
    factory = getattr(module, "controller_from_params", None)
    if factory is None:
        raise EvaluationError(f"scheme module {module.__name__} has no controller_from_params")
    return factory


def rerun(path: str | Path, preset: str | None = None,
          overrides: Mapping[str, Any] | None = None, closed_loop: bool = True,
          followers: Sequence[str] | None = None, input_guard: bool | None = None
          ) -> dict[str, Any]:
    """Run follower controllers offline against the reference poses recorded in a bag.

    The controllers are built by the scheme's ``controller_from_params`` from the parameters in
    ``/formation/run_info`` (``preset`` given: from the scenario rebuilt with that preset;
    ``overrides``: parameter values replaced in every follower). The reference (leader / virtual
    leader) poses and the leader's odometry come from the bag.

    Args:
        input_guard: pass every input pose through :class:`formation_ctrl.input_guard.PoseGuard`
            (quaternion normalisation, rejection) exactly as the DDS follower node does.
            None: on for DDS bags (mode lockstep/realtime), off for offline bags, so an unchanged
            controller reproduces either bitwise.
        closed_loop: True: the followers are simulated with the scenario's world model driven by
            the re-run commands (their recorded poses are not used; the world's own leader is
            ignored). False: the controllers see the recorded follower poses (open loop: "what
            would this controller command in the recorded situation").

    Returns:
        dict with per follower ``max_abs_command_difference`` ``(6,)``, ``identical`` (bitwise
        equal commands on every compared step), ``n_compared``, and the re-run and recorded
        ``max_position_error`` per window; plus ``commands`` arrays for plotting.

    Raises:
        EvaluationError: no run_info/parameters in the bag, or the scheme cannot be built.
    """
    run = load_run(path)
    if not run.info.get("followers"):
        raise EvaluationError(f"{run.path}: no controller parameters in /formation/run_info: "
                              "cannot re-run")
    factory = _controller_factory(run.scheme)
    names = list(followers or run.followers)
    params = {f: dict(run.info["followers"][f]) for f in names}
    setup = None
    if preset is not None or closed_loop:
        try:
            from sim_world.scenario import build_setup
            setup = build_setup(run.info["scenario"], preset)
        except Exception as err:  # noqa: BLE001 - ScenarioError and scheme errors: one message
            raise EvaluationError(f"{run.path}: cannot rebuild the recorded scenario: {err}"
                                  ) from err
        if preset is not None:
            params = {f: dict(setup.controller_params(f)) for f in names}
    for f in names:
        params[f].update(overrides or {})
    try:
        ctrls = {f: factory(params[f]) for f in names}
    except Exception as err:  # noqa: BLE001 - ParameterError etc.
        raise EvaluationError(f"cannot build the controllers: {err}") from err
    refs_names = {f: run.references[f] for f in names}
    all_refs = sorted({r for f in names for r in refs_names[f]})
    stamps = run.poses[all_refs[0]].stamp_ns
    for r in all_refs[1:]:
        stamps = np.intersect1d(stamps, run.poses[r].stamp_ns, assume_unique=True)
    world = setup.make_world() if closed_loop else None
    wnames = list(setup.world_vehicles) if closed_loop else []
    lead0 = all_refs[0]
    n = len(stamps)
    cmds = {f: np.full((n, 6), np.nan) for f in names}
    own_log = {f: np.full((n, 7), np.nan) for f in names}
    spec_log = {f: np.zeros((n, 7)) for f in names}
    ref_pose = {r: run.poses[r].values[run.poses[r].at(stamps)[0]] for r in all_refs}
    lead_tw = None
    if lead0 in run.odom:
        i, ok = run.odom[lead0].at(stamps)
        lead_tw = np.where(ok[:, None], run.odom[lead0].values[i, 7:13], np.nan)
    times = run.time(stamps)
    if input_guard is None:
        input_guard = run.info.get("mode") in ("lockstep", "realtime")
    guards = {}
    if input_guard:
        from formation_ctrl.input_guard import PoseGuard
        guards = {f: {r: PoseGuard(r) for r in [*refs_names[f], "own"]} for f in names}
    for k in range(n):
        t = float(times[k])
        wp = world.poses() if closed_loop else None
        step_cmd = []
        for f in names:
            if closed_loop:
                own = wp[wnames.index(f)]
            else:
                i, ok = run.poses[f].at(stamps[k:k + 1])
                if not ok[0]:
                    step_cmd.append(np.zeros(6))
                    continue
                own = run.poses[f].values[i[0]]
            refs = np.stack([ref_pose[r][k] for r in refs_names[f]])
            if guards:
                checked = [guards[f][r].check(int(stamps[k]), "map", refs[j])[0]
                           for j, r in enumerate(refs_names[f])]
                own_c = guards[f]["own"].check(int(stamps[k]), "map", np.asarray(own))[0]
                if own_c is None or any(p is None for p in checked):
                    step_cmd.append(cmds[f][k - 1] if k else np.zeros(6))   # held command
                    continue
                refs, own = np.stack(checked), own_c
            c = ctrls[f]
            if getattr(c, "needs_leader_twist", False) and lead_tw is not None:
                u = c.step(t, refs, own, leader_twist=lead_tw[k])
            else:
                u = c.step(t, refs, own)
            u = np.asarray(u, dtype=float).reshape(6)
            cmds[f][k], own_log[f][k] = u, own
            st = c.status().get("commanded") or {}
            spec_log[f][k] = (int(st.get("kind", SCHEME_KIND.get(run.scheme, 0))),
                              float(st.get("distance", 0.0)), float(st.get("bearing", 0.0)),
                              float(st.get("elevation", 0.0)),
                              *[float(v) for v in (list(st.get("offset", [0, 0, 0])) + [0, 0, 0])[:3]])
            step_cmd.append(u)
        if closed_loop:
            full = np.zeros((len(setup.follower_names), 6))
            for j, f in enumerate(setup.follower_names):
                if f in names:
                    full[j] = step_cmd[names.index(f)]
                else:
                    full[j] = run.cmds[f].values[run.cmds[f].at(stamps[k:k + 1])[0][0]]
            world.step(full)
    t_all = run.time(stamps)
    t0 = max(0.0, float(t_all[0])) if t_all[-1] > 0 else float(t_all[0])
    wins = default_windows(run, t0, float(t_all[-1]))
    out: dict[str, Any] = {"bag": str(run.path), "closed_loop": closed_loop,
                           "input_guard": bool(input_guard),
                           "preset": preset or run.info.get("preset"),
                           "recorded_preset": run.info.get("preset"),
                           "overrides": dict(overrides or {}), "mode": run.info.get("mode"),
                           "followers": {}, "commands": {}}
    for f in names:
        rec = run.cmds.get(f)
        idx, found = rec.at(stamps) if rec is not None else (None, np.zeros(n, bool))
        diff = np.abs(cmds[f][found] - rec.values[idx[found]]) if found.any() else np.zeros((0, 6))
        g_new = formation_geometry(spec_log[f][:, 0].astype(int), spec_log[f],
                                   np.stack([ref_pose[r] for r in refs_names[f]], axis=1),
                                   own_log[f])
        fe = evaluate_follower(run, f, wins, t0)
        entry = {"n_compared": int(found.sum()),
                 "max_abs_command_difference": diff.max(axis=0).tolist() if diff.size else None,
                 "identical": bool(found.any() and np.array_equal(
                     cmds[f][found], rec.values[idx[found]])),
                 "rerun": {name: window_metrics(g_new, _in_window(t_all, a, b))
                           ["max_position_error"] for name, (a, b) in wins.items()},
                 "recorded": {name: fe.metrics["windows"][name]["max_position_error"]
                              for name in wins}}
        out["followers"][f] = entry
        out["commands"][f] = {"t": t_all, "rerun": cmds[f],
                              "recorded": np.where(found[:, None], rec.values[idx], np.nan)
                              if rec is not None else None}
    out["identical"] = all(e["identical"] for e in out["followers"].values())
    return out


def format_rerun(result: Mapping[str, Any]) -> str:
    """Terminal table of :func:`rerun`."""
    lines = [f"re-run of {result['bag']} ({'closed' if result['closed_loop'] else 'open'} loop, "
             f"preset {result['preset']} vs recorded {result['recorded_preset']})",
             f"{'follower':<9} {'steps':>6} {'max|Δu|':>10} {'max|Δv|':>10} {'max|Δr|':>10} "
             f"{'identical':>9} {'max|e| rec (steady)':>20} {'max|e| rerun':>13}"]
    for f, e in result["followers"].items():
        d = e["max_abs_command_difference"] or [None] * 6
        lines.append(f"{f:<9} {e['n_compared']:>6} {_fmt(d[0]):>10} {_fmt(d[1]):>10} "
                     f"{_fmt(d[5]):>10} {str(e['identical']):>9} "
                     f"{_fmt(e['recorded'].get('steady')):>20} {_fmt(e['rerun'].get('steady')):>13}")
    lines.append("IDENTICAL" if result["identical"] else "DIFFERENT")
    return "\n".join(lines)

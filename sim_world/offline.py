"""Offline (ROS-free) simulation of a scenario :class:`~sim_world.setup.Setup`.

The reference loop is exactly the lockstep DDS order: at step k, ``poses = world.poses()``,
every follower's :class:`~formation_ctrl.runtime.FollowerRuntime` (exact sync, stamps
``k * round(dt * 1e9)`` ns as the world publishes them) takes its inputs and steps its controller
on (t_k, reference poses, own pose) in follower order, then ``world.step(commands)``. Step
k = n_steps is recorded too (poses and the command that would be applied), so series cover
t_start ... t_start + n_steps dt inclusive.

The inputs a follower takes besides the poses come from its scheme's ``needs(params)``:
``neighbors`` (the collision-avoidance filter, :mod:`formation_ctrl.safety`) is
``world.neighbors()[j]``, the ``(m, 3)`` body-frame relative positions follower j's range sensor
reports at step k (over DDS the world publishes the same on ``/<f>/neighbors``);
``leader_twist`` (comparison baselines that need ground truth, e.g. the ``true_delta`` law) is
the first reference vehicle's true body twist; normal controllers never see it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from formation_ctrl.pose import planar
from formation_ctrl.runtime import FollowerRuntime, RuntimeConfig
from formation_ctrl.runtime.health import HealthMonitor
from formation_ctrl.runtime.limits import CommandLimiter
from formation_ctrl.stamps import dt_to_ns
from sim_world.setup import Setup
from sim_world.stepping import CommandTimeout, WorldSample, WorldStepper

_NUM = (bool, int, float, np.floating, np.integer, np.bool_)


def _schema(value: Any, path: tuple = ()) -> list[tuple]:
    """Paths (key tuples) of the numeric leaves / numeric lists of a status dict."""
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _schema(v, path + (k,))]
    if isinstance(value, _NUM):
        return [path]
    if isinstance(value, (list, tuple, np.ndarray)) and all(isinstance(v, _NUM) for v in value):
        return [path]
    return []


def _stack_status(rows: list[list[dict[str, Any]]]) -> dict[str, np.ndarray]:
    """``status.<field>[.<sub>]`` arrays ``(K, n_followers, ...)`` of the numeric status fields
    (schema of the first status; fields missing or ragged later are left out)."""
    out = {}
    for path in _schema(rows[0][0]):
        try:
            if len(path) == 1:
                key = path[0]
                data = [[st[key] for st in row] for row in rows]
            else:
                data = []
                for row in rows:
                    vals = []
                    for st in row:
                        v = st
                        for key in path:
                            v = v[key]
                        vals.append(v)
                    data.append(vals)
            out["status." + ".".join(path)] = np.array(data)
        except (KeyError, TypeError, ValueError):
            continue
    return out


class _Log:
    """The recorded series of a run: :meth:`add` each step's world sample and commands."""

    def __init__(self, setup: Setup, stepper: WorldStepper) -> None:
        n_k, nv = setup.n_steps + 1, len(setup.world_vehicles)
        nf, n_ref = len(setup.follower_names), len(setup.reference_names)
        self.setup, self.stepper = setup, stepper
        self.t, self.poses = np.empty(n_k), np.empty((n_k, nv, 7))
        self.twists, self.cmds = np.empty((n_k, nv, 6)), np.zeros((n_k, nf, 6))
        self.refs = np.empty((n_k, n_ref, 7))
        self.published = self.poses      # the poses as published, where faults make them differ

    def add(self, w: WorldSample) -> None:
        k = w.k
        self.t[k], self.poses[k], self.twists[k], self.refs[k] = w.t, w.poses, w.twists, \
            w.references
        if w.measured is not None and self.published is self.poses:
            self.published = self.poses.copy()
        if self.published is not self.poses:
            self.published[k] = w.published

    def series(self) -> dict[str, Any]:
        return _series(self.setup, self.t, self.poses, self.twists, self.cmds, self.refs,
                       self.stepper.reference_rows)


def run_offline(setup: Setup, fast: bool = False) -> dict[str, Any]:
    """Run a setup and return numpy time series.

    With ``fast=True`` and a scheme that has a batched controller (``Scheme.batch_from_params``:
    one object stepping all followers at once, ``step(t, refs (n_ref, 7), own (n_f, 7)[,
    leader_twist]) -> (n_f, 6)`` and ``status_arrays() -> {"status.*": (n_f, ...)}``), the
    followers are stepped together (same numbers, ~3x faster); otherwise the reference loop.

    Returns:
        dict with ``t`` ``(K,)`` (s), ``poses`` ``(K, n_vehicles, 7)``, ``planar``
        ``(K, n_vehicles, 3)`` [x, y, psi], ``twists`` ``(K, n_vehicles, 6)`` (true body
        twists), ``commands`` ``(K, n_followers, 6)``, ``reference_poses`` ``(K, n_ref, 7)``,
        ``leader_velocity`` ``(K, 3)`` [u, v, r] of the first reference when it is a world
        vehicle (else NaN), ``status.*`` ``(K, n_followers, ...)`` and the name lists
        ``vehicle_names``, ``follower_names``, ``reference_names``. K = n_steps + 1.
    """
    if fast and setup.scheme.batch_from_params is not None:
        return _run_batched(setup)
    followers = runtimes(setup, "exact")
    stepper = WorldStepper(setup, sensing=any(f.needs.neighbors for f in followers))
    log = _Log(setup, stepper)
    fidx, ridx = stepper.follower_rows, stepper.reference_rows
    rows: list[list[dict[str, Any]]] = []
    for k in range(setup.n_steps + 1):
        w = stepper.sample(k)
        row = []
        for j, f in enumerate(followers):
            feed(f, w.stamp_ns, w.references, w.published[fidx[j]], w.stamp_ns,
                 neighbors=w.neighbors[j] if f.needs.neighbors else None,
                 leader_twist=w.twists[ridx[0]] if f.needs.leader_twist and ridx else None)
            out = f.step(w.stamp_ns)
            log.cmds[k, j] = out.command
            row.append({**out.controller_status, "fault": bool(out.fault),
                        "fault_trips": out.fault_trips})
        rows.append(row)
        log.add(w)
        if k < setup.n_steps:
            stepper.advance(log.cmds[k])
    out = log.series()
    out.update(_stack_status(rows))
    return out


def runtimes(setup: Setup, sync: str, **settings: Any) -> list[FollowerRuntime]:
    """One :class:`~formation_ctrl.runtime.FollowerRuntime` per follower of ``setup`` (its
    controller from ``setup.make_controller``; ``settings``: :class:`~formation_ctrl.runtime.
    RuntimeConfig` fields). The input guard is off: the simulator's own poses are trusted (and
    a guard passes unit quaternions through unchanged anyway), unless the scenario corrupts
    them (``faults``, :mod:`sim_world.pose_faults`): then it checks them as the node does."""
    guard = bool(setup.scenario.get("faults"))
    out = []
    for name in setup.follower_names:
        config = RuntimeConfig(name=name, references=tuple(setup.reference_names), sync=sync,
                               t_start=setup.t_start, dt=setup.dt,
                               command_kind=setup.command_kind,
                               **{"input_guard": guard, **setup.runtime_settings(), **settings})
        out.append(FollowerRuntime(setup.scheme, setup.controller_params(name), config,
                                   controller=setup.make_controller(name)))
    return out


def feed(follower: FollowerRuntime, ns: int, references: np.ndarray | None,
         own: np.ndarray | None, now_ns: int, neighbors: np.ndarray | None = None,
         leader_twist: np.ndarray | None = None) -> None:
    """Hand one stamp's inputs (those not None) to a follower: reference poses ``(n_ref, 7)``,
    own pose ``(7,)`` (received at host time ``now_ns``), neighbours ``(m, 3)``, leader twist
    ``(6,)``; all stamped ``ns``, frame ``map``."""
    if references is not None:
        for name, pose in zip(follower.refs, references):
            follower.on_reference(name, ns, "map", pose)
    if neighbors is not None:
        follower.on_neighbors(ns, neighbors)
    if leader_twist is not None:
        follower.on_leader_twist(ns, leader_twist)
    if own is not None:
        follower.on_own_pose(ns, "map", own, now_ns)


def _series(setup: Setup, t: np.ndarray, poses: np.ndarray, twists: np.ndarray,
            cmds: np.ndarray, refs_log: np.ndarray, ridx: list[int]) -> dict[str, Any]:
    names = list(setup.world_vehicles)
    out: dict[str, Any] = {
        "t": t, "poses": poses, "planar": planar(poses), "twists": twists, "commands": cmds,
        "reference_poses": refs_log,
        "vehicle_names": names, "follower_names": list(setup.follower_names),
        "reference_names": list(setup.reference_names),
    }
    if ridx:
        out["leader_velocity"] = twists[:, ridx[0]][:, [0, 1, 5]]
    else:
        out["leader_velocity"] = np.full((len(t), 3), np.nan)
    return out


def _deliver(follower: FollowerRuntime, queued: list[tuple[str, int]], log: _Log, own_row: int,
             dt_ns: int, now: int) -> None:
    """Hand a follower what queued for it, oldest first: ``(reference name, step)`` of a
    reference pose, ``("", step)`` of its own pose; at most the newest QUEUE_DEPTH of each
    stream (what a reader keeps)."""
    kept: list[tuple[str, int]] = []
    for stream in dict.fromkeys(stream for stream, _ in queued):
        kept += [q for q in queued if q[0] == stream][-QUEUE_DEPTH:]
    refs = {name: i for i, name in enumerate(follower.refs)}
    for stream, step in sorted(kept, key=lambda q: (q[1], q[0] == "")):
        if stream:
            follower.on_reference(stream, step * dt_ns, "map", log.refs[step][refs[stream]])
        else:
            follower.on_own_pose(step * dt_ns, "map", log.published[step, own_row], now)


def _run_batched(setup: Setup) -> dict[str, Any]:
    """Fast path: one batch controller for all followers (same loop order otherwise), watched by
    the same health monitor as the followers' runtimes; a trip (the reference loop would brake
    that follower) hands the whole run to the reference loop, so both paths agree always."""
    params = [setup.controller_params(n) for n in setup.follower_names]
    ctrl = setup.scheme.batch_from_params(params)
    settings = setup.runtime_settings()
    health = HealthMonitor(settings["health"], setup.dt, rows=len(setup.follower_names))
    limiter = (CommandLimiter(settings["limits"], setup.dt, rows=len(setup.follower_names))
               if settings["limits"] is not None else None)
    needs = [setup.scheme.needs(p) for p in params]
    stepper = WorldStepper(setup, sensing=any(n.neighbors for n in needs))
    log = _Log(setup, stepper)
    fidx, ridx = stepper.follower_rows, stepper.reference_rows
    truth = any(n.leader_twist for n in needs) and bool(ridx)
    status: dict[str, list] = {}
    for k in range(setup.n_steps + 1):
        w = stepper.sample(k)
        kw: dict[str, Any] = {"neighbors": w.neighbors} if stepper.sensing else {}
        if truth:
            kw["leader_twist"] = w.twists[ridx[0]]
        raw = ctrl.step(w.t, w.references, w.poses[fidx], **kw)
        arrays = ctrl.status_arrays()
        if any(health.check(w.t, raw, {key[7:]: v for key, v in arrays.items()})):
            return run_offline(setup)
        log.cmds[k] = raw if limiter is None else limiter.limit(setup.command_kind, raw)
        arrays.update({"status.fault": health.tripped.copy(),
                       "status.fault_trips": health.trips.copy()})
        for key, val in arrays.items():
            status.setdefault(key, []).append(val)
        log.add(w)
        if k < setup.n_steps:
            stepper.advance(log.cmds[k])
    out = log.series()
    out.update({key: np.array(vals) for key, vals in status.items()})
    return out


@dataclass(frozen=True)
class Outage:
    """A pause of what reaches followers, for :func:`run_over_link`.

    From scenario time ``t`` (s) for ``duration`` s, ``streams="all"``: nothing crosses between
    the world and the ``followers`` (default every one): their process, or the world, or the
    link paused; on resume each takes what queued (reliable: the newest 50 of each stream) and
    steps once on the newest, as the node does. ``streams="references"``: only their reference
    poses stop (the leader's link), the own poses and the commands go on.
    """

    t: float
    duration: float
    streams: str = "all"
    followers: tuple[str, ...] | None = None

    def covers(self, setup: Setup, k: int, follower: str) -> bool:
        """True if this outage holds follower ``follower``'s messages at world step k."""
        if self.followers is not None and follower not in self.followers:
            return False
        a = round((self.t - setup.t_start) / setup.dt)
        return a <= k < a + round(self.duration / setup.dt)


QUEUE_DEPTH = 50       # samples a reader keeps per stream while its follower does not take them


def run_over_link(setup: Setup, down_steps: int, up_steps: int, loss: float = 0.0,
                  seed: int = 0, compensate: bool = True, own_over_link: bool = True,
                  max_prediction: float = 0.5, outages: Sequence[Outage] = (),
                  command_hold: float = 0.1, lost_after: float = 0.75) -> dict[str, Any]:
    """Offline run with every follower behind its own delayed, lossy link (reference loop).

    Step-exact, deterministic model of what the network-namespace runs do over DDS
    (:mod:`support.netns`): the poses of world step k reach a follower at step
    ``k + down_steps``, a command sent at step k reaches the world at ``k + up_steps`` (the world
    then holds it, like the real-time world), and each message (the follower's own pose, each of
    its reference poses, its command) is lost with probability ``loss``. A follower steps when its
own pose arrives. ``own_over_link=False``:
    only the reference poses cross the link (a vehicle that localises itself on board and drives
    its own actuators).

    Each follower is a :class:`~formation_ctrl.runtime.FollowerRuntime` in real-time mode
    (``latest``), exactly as the node runs it: it steps when a new own pose arrives, extrapolates
    the references and, with ``compensate`` (delay compensation, the node's default), also
    predicts its own pose, both to the step its command will act on; without, the references go
    to its own pose's stamp only. Its host clock is simulated: the world published step 0 at
    ``origin`` (the time origin it is given) and the inputs of step k arrive half a step after
    ``origin + k dt``; the uplink delay is ``up_steps dt`` (the node's ``uplink_delay``).
    ``outages`` pause what reaches some followers (:class:`Outage`); a vehicle without new
    commands does what the world node's do (:class:`sim_world.stepping.CommandTimeout`,
    ``command_hold`` and ``lost_after`` s).

    Returns the series of :func:`run_offline` (``status.*`` from each follower's newest step,
    with ``status.fault``, ``status.fault_trips`` and ``status.leader_stale``).
    """
    rng = np.random.default_rng(seed)
    up = up_steps if own_over_link else 0
    dt_ns = dt_to_ns(setup.dt)
    followers = runtimes(setup, "latest", input_guard=True, delay_compensation=compensate,
                         uplink_delay=up * setup.dt, max_prediction=max_prediction)
    origin = 10**18                                             # host time of world step 0 (ns)
    for f in followers:
        f.on_time_origin(origin)
    stepper = WorldStepper(setup)
    log = _Log(setup, stepper)
    fidx, nf = stepper.follower_rows, len(followers)
    in_flight: dict[int, list[tuple[int, np.ndarray]]] = {}    # arrival step -> (follower, cmd)
    received = np.zeros((nf, 6))                                # newest command at the world
    silent = np.zeros(nf, dtype=int)                            # steps since it arrived
    timeouts = [CommandTimeout(setup.command_kind, setup.dt, command_hold, lost_after)
                for _ in range(nf)]
    queued: list[list[tuple[str, int]]] = [[] for _ in range(nf)]   # (stream, step) held back
    status: list[dict[str, Any] | None] = [None] * nf
    rows: list[list[dict[str, Any] | None]] = []
    for k in range(setup.n_steps + 1):
        log.add(stepper.sample(k))
        now = origin + k * dt_ns + dt_ns // 2                  # host time the inputs arrive
        s = k - down_steps                                       # step of the poses arriving now
        for j, f in enumerate(followers):
            held = {o.streams for o in outages if o.covers(setup, k, setup.follower_names[j])}
            if s >= 0:
                for ref in f.refs:
                    if rng.random() >= loss:
                        queued[j].append((ref, s))
            s_own = s if own_over_link else k
            if s_own < 0 or (own_over_link and rng.random() < loss):
                continue                                         # own pose lost: no step
            queued[j].append(("", s_own))
            if "all" in held:
                continue                                         # nothing taken, nothing sent
            if "references" in held:
                queued[j] = [q for q in queued[j] if q[0] == ""]     # the leader's link is down
            _deliver(f, queued[j], log, fidx[j], dt_ns, now)
            queued[j] = []
            out = f.step(now)
            if out is None:
                continue
            status[j] = {**out.controller_status, "fault": bool(out.fault),
                         "fault_trips": out.fault_trips, "leader_stale": out.leader_stale}
            if not own_over_link or rng.random() >= loss:
                in_flight.setdefault(k + up, []).append((j, out.command))
        silent += 1
        for j, cmd in in_flight.pop(k, []):
            received[j], silent[j] = cmd, 0
        log.cmds[k] = [t.applied(c, n) for t, c, n in zip(timeouts, received, silent)]
        rows.append(list(status))
        if k < setup.n_steps:
            stepper.advance(log.cmds[k])
    out = log.series()
    first = next((i for i, row in enumerate(rows) if all(st is not None for st in row)), None)
    if first is not None:             # before every follower stepped: its first status, repeated
        out.update(_stack_status([[st if st is not None else rows[first][j]
                                   for j, st in enumerate(row)] for row in rows]))
    return out

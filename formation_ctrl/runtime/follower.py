"""The follower runtime (ROS-free): the one place that turns timestamped inputs into a command.

A :class:`FollowerRuntime` holds everything a follower does around its controller: it checks
every input (:class:`~formation_ctrl.runtime.input_guard.PoseGuard`), synchronises the inputs
(``exact``: lockstep, steps when its own pose and every input of the same stamp are in;
``latest``: real time, steps on each own pose with the newest inputs), brakes when a reference
goes stale and resumes rate-limited (:class:`~formation_ctrl.runtime.watchdog.
ReferenceWatchdog`), extrapolates references (:class:`~formation_ctrl.runtime.prediction.
ReferencePredictor`), compensates link delays (:class:`~formation_ctrl.runtime.prediction.
LinkClock`, :class:`~formation_ctrl.runtime.prediction.OwnMotionPredictor`), waits for a fresh
start after a restart, checkpoints the learned state, and watches the controller's health
(:class:`~formation_ctrl.runtime.health.HealthMonitor`: a trip brakes the vehicle to rest like a
lost leader, reports ``fault``, and hands back to a controller rebuilt from the last good
learned state once the inputs were healthy for ``health.recover_time``). The follower node, the
offline simulator, the link model and the bag re-run all drive it.

Stamps are ROS times in ns (world step k: ``k * dt_ns``); host (wall) time is always passed in
(``now_ns``, the system clock in ns), never read here, so every policy is deterministic. Poses are
``(7,)`` [x, y, z, qx, qy, qz, qw] in ``map``, twists ``(6,)`` in the body frame (m, m/s, rad/s).

Between the controller's output and the command sent sits :meth:`FollowerRuntime.finish_step`:
the health check, the vehicle's command limits (:mod:`formation_ctrl.runtime.limits`: speed,
reverse, acceleration, braking and yaw rate of its vehicle class), then the watchdog's resume
limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol

import numpy as np

from formation_ctrl.params import check_update
from formation_ctrl.runtime.checkpoint import Checkpoint
from formation_ctrl.runtime.health import (
    REJOIN_AFTER,
    HealthLimits,
    HealthMonitor,
    LearnedStateHistory,
    status_rows,
)
from formation_ctrl.runtime.input_guard import PoseGuard
from formation_ctrl.runtime.limits import CommandLimiter, CommandLimits
from formation_ctrl.runtime.prediction import LinkClock, OwnMotionPredictor, ReferencePredictor
from formation_ctrl.runtime.watchdog import ReferenceWatchdog
from formation_ctrl.schemes.contract import Scheme
from formation_ctrl.stamps import dt_to_ns, time_of_ns

START_WAIT_NS = 2 * 10**9        # wall time (ns) a compensating follower waits for a fresh start
STALE_AT_START_NS = 3 * 10**8    # an own pose older than this (ns) is history, not a start
SYNC_MODES = ("exact", "latest")


class RuntimeLogger(Protocol):
    """Where the runtime reports. ``key`` names the message for throttling (at most one per
    ``throttle_s`` s per key; ``once``: only the first); the adapter decides how."""

    def info(self, msg: str) -> None:
        ...

    def warning(self, msg: str, key: str = "", throttle_s: float = 0.0,
                once: bool = False) -> None:
        ...

    def error(self, msg: str, key: str = "", throttle_s: float = 0.0) -> None:
        ...


class QuietLogger:
    """A :class:`RuntimeLogger` that drops everything (offline runs)."""

    def info(self, msg: str) -> None:
        pass

    def warning(self, msg: str, key: str = "", throttle_s: float = 0.0,
                once: bool = False) -> None:
        pass

    def error(self, msg: str, key: str = "", throttle_s: float = 0.0) -> None:
        pass


@dataclass(frozen=True)
class RuntimeConfig:
    """The follower's runtime settings (the node's parameters of the same names)."""

    name: str = ""                              # vehicle name, for messages
    references: tuple[str, ...] = ("leader",)   # vehicles whose poses the follower uses
    sync: str = "exact"                         # exact (lockstep) or latest (real time)
    t_start: float = 0.0                        # scenario time of ROS time 0 (s)
    dt: float = 0.01                            # control step (s)
    command_kind: str = "twist"                 # formation_ctrl.commands kind name
    stale_timeout: float = 0.3                  # reference older than this (s): brake
    brake_deceleration: float = 3.0             # m/s^2 while stale
    resume_acceleration: float = 3.0            # m/s^2 speed-up limit after a stale period
    predict_references: bool = True             # latest: extrapolate references to the stamp
    max_prediction: float = 0.5                 # longest extrapolation (s)
    checkpoint_file: str = ""                   # learned-state file ('' = none)
    checkpoint_period: float = 1.0              # s, scenario time between saves
    delay_compensation: bool = True             # latest + twist: Smith predictor to the target
    uplink_delay: float = -1.0                  # s; < 0: equal to the measured downlink delay
    input_guard: bool = True                    # check every pose (off: trusted offline poses)
    frame_id: str = "map"                       # the frame every pose input must be in
    health: HealthLimits = HealthLimits()       # the health monitor's bounds
    limits: CommandLimits | None = None         # the vehicle's command limits (None: none);
    #   with limits, the safe stop brakes at their max_deceleration and resumes at their
    #   max_acceleration instead of brake_deceleration / resume_acceleration

    def __post_init__(self) -> None:
        if self.sync not in SYNC_MODES:
            raise ValueError(f"sync {self.sync!r} is not one of {', '.join(SYNC_MODES)}")

    @property
    def compensates(self) -> bool:
        """True if delay compensation is in effect (real time with twist commands)."""
        return bool(self.delay_compensation and self.sync == "latest"
                    and self.command_kind == "twist")


@dataclass
class StepOutput:
    """What one step produces: the command answering the own pose ``stamp_ns`` and its status."""

    stamp_ns: int                      # stamp of the own pose answered (ns)
    target_ns: int                     # stamp of the world step the command is meant for (ns)
    command: np.ndarray                # (6,) command (the scheme's layout; twist: body frame)
    controller_status: dict[str, Any]  # the controller's status ({} before its first step)
    leader_stale: bool = False         # braking: a reference is older than stale_timeout
    input_rejected: bool = False       # an input was rejected since the previous step
    missed_inputs: int = 0             # poses rejected so far (all streams)
    fault: str = ""                    # the health monitor's trip reason ("" = healthy)
    fault_trips: int = 0               # trips so far

    @property
    def status(self) -> dict[str, Any]:
        """The ``FollowerStatus`` fields the follower publishes for this step."""
        out = dict(self.controller_status)
        if self.leader_stale or self.fault:
            out.update(leader_stale=self.leader_stale, commanded_speed=float(self.command[0]),
                       commanded_yaw_rate=0.0)
        out.update(input_rejected=self.input_rejected, missed_inputs=self.missed_inputs,
                   fault=bool(self.fault), fault_reason=self.fault, fault_trips=self.fault_trips)
        return out


@dataclass
class StepInputs:
    """The controller's inputs of one step (all for the target step)."""

    t: float                            # scenario time of the target step (s)
    references: np.ndarray | None       # (n_ref, 7); None when not built (group members)
    own: np.ndarray                     # (7,)
    extra: dict[str, Any] = field(default_factory=dict)   # the scheme's keyword inputs


class FollowerRuntime:
    """One follower: inputs in (``on_*``), one command and status out (:meth:`step`).

    Args:
        scheme: the follower's scheme (its ``needs(params)`` says which inputs it takes).
        params: the controller parameters (flat names, as the node declares them).
        config: the runtime settings.
        logger: where warnings go (default: nowhere).
        controller: the controller to drive (default: ``scheme.controller_from_params(params)``;
            given e.g. by simulations that wrap it).
    """

    def __init__(self, scheme: Scheme, params: Mapping[str, Any], config: RuntimeConfig,
                 logger: RuntimeLogger | None = None, controller: Any = None) -> None:
        self.scheme, self.params, self.config = scheme, dict(params), config
        self.log = logger if logger is not None else QuietLogger()
        self.owns_controller = controller is None      # built here: may be rebuilt after a fault
        self.controller = controller if controller is not None else \
            scheme.controller_from_params(self.params)
        self.needs = scheme.needs(self.params)
        self.refs = list(config.references)
        self.dt, self.dt_ns = config.dt, dt_to_ns(config.dt)
        self.compensate = config.compensates
        limits = config.limits
        self.limiter = CommandLimiter(limits, self.dt) if limits is not None else None
        self.watchdog = ReferenceWatchdog(
            config.stale_timeout,
            config.brake_deceleration if limits is None else limits.max_deceleration,
            config.resume_acceleration if limits is None else limits.max_acceleration)
        self.predictors = {r: ReferencePredictor(config.max_prediction) for r in self.refs}
        uplink = None if config.uplink_delay < 0 else round(config.uplink_delay * 1e9)
        self.link = LinkClock(self.dt_ns, uplink)
        self.own_motion = OwnMotionPredictor(self.dt)
        self.own_history = ReferencePredictor(0.0, keep=2)   # own measured motion (start)
        self.checkpoint = Checkpoint(config.checkpoint_file, config.checkpoint_period)
        self.checkpoint.restore(self.controller, self.log)
        self.guards = {name: PoseGuard(name, config.frame_id) for name in self.refs + ["own"]}
        self.health = HealthMonitor(config.health, self.dt)
        self.learned = LearnedStateHistory(config.health.snapshot_period)
        self.ref_poses: dict[str, tuple[int, np.ndarray]] = {}
        self.ref_accepted_at: dict[str, int] = {}   # receiver clock (ns) at each one's last acceptance
        self.own: tuple[int, np.ndarray] | None = None
        self.neighbors: tuple[int, np.ndarray] | None = None
        self.leader_twist: tuple[int, np.ndarray] | None = None
        self.last_stepped = -1
        self.target_ns = 0
        self.controller_target = -1        # target stamp (ns) of the last controller step
        self.healthy_status: dict[str, Any] = {}   # the controller's status of its last healthy step
        self.last_output: StepOutput | None = None
        self.first_try_ns: int | None = None
        self.pending = False
        self.stepped = False
        self.rejected_since_step = False

    # --- inputs ----------------------------------------------------------------------------
    def _accept(self, who: str, stamp_ns: int, frame_id: str, pose: np.ndarray,
                clock_ns: int | None) -> tuple[int, np.ndarray] | None:
        if not self.config.input_guard:
            return stamp_ns, pose
        known = clock_ns is not None and clock_ns > 0        # 0: no clock received yet
        checked, problem = self.guards[who].check(stamp_ns, frame_id, pose,
                                                  clock_ns if known else None)
        if problem:
            self.rejected_since_step = True
            self.log.warning(f"{self.config.name}: {who} pose rejected: {problem}",
                             key="rejected", throttle_s=1.0)
            return None
        return stamp_ns, checked

    def on_reference(self, name: str, stamp_ns: int, frame_id: str, pose: np.ndarray,
                     clock_ns: int | None = None) -> None:
        """A pose ``(7,)`` of reference ``name`` (stamp ns, frame ``map``); ``clock_ns``: the
        receiver's ROS clock (ns) for the future-stamp check (None: not checked)."""
        accepted = self._accept(name, stamp_ns, frame_id, pose, clock_ns)
        if accepted is not None:
            self.ref_accepted_at[name] = clock_ns if clock_ns else stamp_ns
            self.ref_poses[name] = accepted
            self.predictors[name].add(*accepted)
            self.pending = True

    def on_own_pose(self, stamp_ns: int, frame_id: str, pose: np.ndarray, now_ns: int,
                    clock_ns: int | None = None) -> None:
        """The own pose ``(7,)`` (stamp ns), received at host time ``now_ns`` (system clock,
        for the link delay); ``clock_ns`` as in :meth:`on_reference`."""
        accepted = self._accept("own", stamp_ns, frame_id, pose, clock_ns)
        if accepted is not None:
            self.link.arrival(stamp_ns, now_ns)
            self.own_history.add(*accepted)
            self.own = accepted
            self.pending = True

    def on_neighbors(self, stamp_ns: int, positions: np.ndarray) -> None:
        """The own range sensor's detections ``(m, 3)`` (body frame, m), for a safety filter."""
        if not np.all(np.isfinite(positions)):
            self.rejected_since_step = True
            self.log.warning(f"{self.config.name}: non-finite neighbour detections ignored",
                             key="neighbors", throttle_s=1.0)
            return
        self.neighbors = (stamp_ns, positions)
        self.pending = True

    def on_leader_twist(self, stamp_ns: int, twist: np.ndarray) -> None:
        """The first reference's true body twist ``(6,)`` (comparison baselines only)."""
        self.leader_twist = (stamp_ns, twist)
        self.pending = True

    def on_time_origin(self, origin_ns: int) -> None:
        """Host time (ns) at which the world published step 0 (for delay compensation)."""
        if self.link.origin_ns is None:
            self.log.info(f"{self.config.name}: world time origin received; delay "
                          "compensation on")
        self.link.set_origin(origin_ns)

    def last_command(self) -> np.ndarray:
        """The last command sent ``(6,)`` (zero before the first): what the world holds."""
        last = self.watchdog.last
        return np.zeros(6) if last is None else last.copy()

    def update_params(self, changed: Mapping[str, Any]) -> None:
        """Runtime change of controller parameters: only ``runtime`` ones
        (:func:`~formation_ctrl.params.check_update`), then the controller's own checks
        (raises ParameterError, nothing changed). A controller rebuilt after a fault keeps it."""
        check_update(self.scheme.parameters, self.params, changed)
        self.controller.update_params(dict(changed))
        self.params.update(changed)

    # --- stepping --------------------------------------------------------------------------
    def step(self, now_ns: int) -> StepOutput | None:
        """The step for the newest inputs (if new inputs came and one is due), else None.

        Inputs are only stored by the ``on_*`` calls; stepping once after a batch of them
        means a follower that fell behind answers its newest own pose, not a stale backlog.
        """
        if not self.pending:
            return None
        self.pending = False
        ns = self.ready_stamp()
        if ns is None:
            return None
        inputs = self.take_inputs(ns, now_ns)
        if not isinstance(inputs, StepInputs):
            return inputs
        command = self.controller.step(inputs.t, inputs.references, inputs.own, **inputs.extra)
        return self.finish_step(ns, command, self.controller.status())

    def ready_stamp(self) -> int | None:
        """Stamp (ns) of the step this follower can take now, or None (no side effects)."""
        if self.own is None or self.own[0] <= self.last_stepped:
            return None
        ns = self.own[0]
        if len(self.ref_poses) < len(self.refs):
            return None
        exact = self.config.sync == "exact"
        if exact and any(self.ref_poses[r][0] != ns for r in self.refs):
            return None
        if self.needs.leader_twist and (self.leader_twist is None
                                        or (exact and self.leader_twist[0] != ns)):
            return None
        if self.needs.neighbors and exact and (self.neighbors is None
                                               or self.neighbors[0] != ns):
            return None
        return ns

    def command_target(self, ns: int, now_ns: int) -> int:
        """Stamp (ns) of the world step the command answering pose ``ns`` will act on: ``ns``
        itself, or later with delay compensation (the step it reaches the world in; never
        earlier than the previous step's, so the controller's time does not go back)."""
        if not self.compensate:
            return ns
        return max(self.link.apply_stamp(ns, now_ns), self.target_ns)

    def _waiting_to_start(self, ns: int, now_ns: int) -> bool:
        """Real time, before the first step: wait (up to START_WAIT_NS of host time) for the
        world's time origin when compensating, and for a fresh own pose (a restarted follower
        first receives seconds of history; an NN warm-up on that, predicted forward without
        knowing what moved the vehicle meanwhile, would learn the wrong thing). Then start,
        with the own-motion prediction primed with the measured motion."""
        if not self.compensate or self.stepped:
            return False
        self.first_try_ns = now_ns if self.first_try_ns is None else self.first_try_ns
        origin = self.link.origin_ns
        fresh = origin is not None and now_ns - origin - ns < STALE_AT_START_NS
        if not fresh and now_ns - self.first_try_ns < START_WAIT_NS:
            return True
        if origin is None:
            self.log.warning(f"{self.config.name}: no /formation/time_origin from the world: "
                             "running without delay compensation", key="no origin", once=True)
        self.own_motion.prior = self.own_history.body_twist()
        return False

    def take_inputs(self, ns: int, now_ns: int, references: bool = True,
                    target: int | None = None) -> StepInputs | StepOutput | None:
        """Consume the inputs of step ``ns``: the controller's :class:`StepInputs`, or the
        braking :class:`StepOutput` when a reference is stale, or None (waiting to start, or
        stale before the first step: nothing to brake from). All inputs are for the ``target``
        step (default :meth:`command_target`): predicted there when it is later than ``ns``.
        ``references=False`` skips building the reference poses (a group needs them once)."""
        self.last_stepped = ns
        if self._waiting_to_start(ns, now_ns):
            return None
        self.target_ns = self.command_target(ns, now_ns) if target is None else target
        latest = self.config.sync == "latest"
        if latest and (self.watchdog.is_stale(ns, [self.ref_poses[r][0] for r in self.refs])
                       or self.watchdog.is_stale(ns, [self.ref_accepted_at.get(r, ns)
                                                      for r in self.refs])):
            # a reference is old, or every sample of it was rejected for stale_timeout
            # before the first step: a (re)started follower still receiving the reference's
            # history has commanded nothing yet, so there is nothing to brake from
            if self.health.tripped[0]:
                self.health.inputs(time_of_ns(ns, self.config.t_start, self.dt), False)
            return self._brake(ns) if self.stepped else None
        if self.health.tripped[0] and not self._recovers(ns):
            return self._brake(ns, fault=True)
        if self.target_ns == self.controller_target and self.last_output is not None:
            return self._repeat(ns)
        self._note_outage(self.target_ns)
        self.controller_target = self.target_ns
        extra: dict[str, Any] = {}
        if self.needs.leader_twist:
            extra["leader_twist"] = self.leader_twist[1]
        if self.needs.neighbors:
            extra["neighbors"] = (self.neighbors[1] if self.neighbors is not None
                                  else np.zeros((0, 3)))
        target = self.target_ns
        t = time_of_ns(target, self.config.t_start, self.dt)
        if not references:
            refs = None
        elif latest and (self.config.predict_references or target > ns):
            refs = np.stack([self.predictors[r].predict(target) for r in self.refs])
        else:
            refs = np.stack([self.ref_poses[r][1] for r in self.refs])
        own = self.own_motion.predict(self.own[1], ns // self.dt_ns, target // self.dt_ns)
        return StepInputs(t, refs, own, extra)

    def finish_step(self, ns: int, command: np.ndarray, status: dict[str, Any]) -> StepOutput:
        """The output of step ``ns`` from the controller's command and status: the health check
        (a trip brakes instead), checkpoint, then the command through the watchdog
        (rate-limited right after a stale or fault period)."""
        self.stepped = True
        t = time_of_ns(self.target_ns, self.config.t_start, self.dt)
        reason = self.health.check(t, np.asarray(command, float)[None], status_rows(status))[0]
        if reason:
            self.log.error(f"{self.config.name}: controller fault: {reason}: braking to rest",
                           key="fault", throttle_s=1.0)
            return self._brake(ns, fault=True)
        self.healthy_status = status
        self.learned.record(t, self.controller)
        self.checkpoint.maybe_save(self.controller, ns * 1e-9, self.log)
        kind = self.config.command_kind
        limited = command if self.limiter is None else self.limiter.limit(kind, command)
        sent = self.watchdog.passthrough(kind, limited, self.dt)
        if not np.array_equal(sent, limited):
            self.controller.resync()       # rate-limited: the vehicle does not do what it said
        if self.limiter is not None:
            self.limiter.sent(sent)
        return self._output(ns, sent, status)

    def _recovers(self, ns: int) -> bool:
        """While tripped: True once the inputs were healthy for ``health.recover_time`` s (never
        after ``health.max_trips`` trips; the vehicle brakes meanwhile); the controller is then
        rebuilt from the last good learned state (a member of a batch: that state restored into
        its row where the scheme supports it), replans from the measured state and rejoins its
        slot (:meth:`HealthMonitor.start_rejoin`)."""
        t = time_of_ns(ns, self.config.t_start, self.dt)
        if not self.health.may_recover(0) or not self.health.inputs(
                t, not self.rejected_since_step)[0]:
            return False
        good = self.learned.good
        if self.owns_controller:
            self.controller = self.scheme.controller_from_params(self.params)
        if good is not None:
            self.controller.restore_learned_state(good)
        self.controller.resync()
        self.health.recovered(0, time_of_ns(self.target_ns, self.config.t_start, self.dt))
        self.log.info(f"{self.config.name}: inputs healthy for {self.config.health.recover_time} "
                      f"s: controller rebuilt{' from its last good learned state' if good else ''}"
                      f", rejoining its slot (trip {int(self.health.trips[0])})")
        return True

    def _brake(self, ns: int, fault: bool = False) -> StepOutput:
        """Reference lost, or the controller faulted: brake to a stop (controller not stepped)
        and say so in the status (the controller's fields those of its last healthy step: a
        faulted controller's may be non-finite)."""
        command = self.watchdog.braking(self.config.command_kind, self.dt)
        if self.limiter is not None:
            self.limiter.sent(command)
        if self.stepped:
            self.controller.resync()      # braking, not the controller's command
        if not fault:
            self.log.warning(f"{self.config.name}: reference pose older than "
                             f"{self.watchdog.timeout} s: braking", key="stale", throttle_s=1.0)
        return self._output(ns, command, dict(self.healthy_status), stale=not fault)

    def _note_outage(self, target_ns: int) -> None:
        """The controller steps for ``target_ns``: after more than REJOIN_AFTER s without a
        step of it (braking for a stale reference, a pause of this process or of its inputs) the
        follower rejoins its slot (the health monitor's rejoin mode)."""
        if self.controller_target < 0 or self.health.rejoining[0]:
            return
        if (target_ns - self.controller_target) * 1e-9 > REJOIN_AFTER:
            self.health.start_rejoin(0, time_of_ns(target_ns, self.config.t_start, self.dt))

    def _repeat(self, ns: int) -> StepOutput:
        """The answer to a second pose for the world step already commanded (delay
        compensation: both act on the same step, the follower fell behind): the command of
        that step again, the controller not stepped (a discrete-time law stepped twice for
        one world step runs its filters ahead of the vehicle)."""
        last = self.last_output
        return self._output(ns, last.command, last.controller_status, stale=last.leader_stale)

    def _output(self, ns: int, command: np.ndarray, status: dict[str, Any],
                stale: bool = False) -> StepOutput:
        out = StepOutput(ns, self.target_ns, command, status, leader_stale=stale,
                         input_rejected=self.rejected_since_step,
                         missed_inputs=sum(g.rejected for g in self.guards.values()),
                         fault=self.health.reason[0], fault_trips=int(self.health.trips[0]))
        self.rejected_since_step = False
        self.last_output = out
        if self.compensate:
            self.own_motion.record(self.target_ns // self.dt_ns, command)
        return out


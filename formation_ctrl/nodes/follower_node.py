"""Follower node: one process per follower vehicle, thin wiring around a ROS-free controller.

Subscribes only to the reference poses (``/leader/pose``, or ``/vl1/pose`` and ``/vl2/pose``) and
its own pose (``pose`` in its namespace); publishes its command (``cmd_vel`` TwistStamped in the body frame, or for
cars ``cmd_drive`` msg_defs/DriveCommand, see :mod:`formation_ctrl.commands`; stamp = the own-pose
stamp it answers) and ``status`` (msg_defs/FollowerStatus). It never subscribes to
another follower or to any velocity of the leader.

    follower --ros-args -r __ns:=/f1 --params-file f1.yaml      (ros2 run formation_ctrl follower ...)

Parameters are the controller's (``PARAMETERS`` of its module, declared with descriptors) plus
``scheme``, ``references``, ``t_start`` and ``sync``. The formation specification (and any other
controller parameter) can be changed at runtime with a parameter update; an invalid update is
rejected with a message naming the parameter and its range, and the running configuration stays.

Sync: ``exact`` (lockstep) steps when its own pose and every reference pose of the same stamp are
in; ``latest`` (real time) steps on each own pose with the newest reference poses.

Real time across slow links (``latest``): the node announces itself on ``/formation/ready`` once
its link works both ways (the world starts when all followers did), and with
``delay_compensation`` (default on, twist commands) it answers the pose of step s with the
command for the step k at which that command will reach the world: its own pose is predicted
from s to k by replaying the commands it sent (a Smith predictor,
:class:`~formation_ctrl.prediction.OwnMotionPredictor`), the references are extrapolated to k,
and the controller steps at t(k). k comes from the world's ``/formation/time_origin``, the host
clock (synchronised between hosts, NTP/PTP) and the link delay (measured world->follower,
assumed the same back unless ``uplink_delay`` says otherwise; :class:`~formation_ctrl.
prediction.LinkClock`). On loopback k = s and nothing changes.
"""

from __future__ import annotations

import sys
import time

from formation_ctrl import rosenv

rosenv.apply_defaults()

import numpy as np  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import SetParametersResult  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from formation_ctrl.commands import command_kind  # noqa: E402
from formation_ctrl.input_guard import PoseGuard  # noqa: E402
from msg_defs.msg import FollowerStatus  # noqa: E402
from formation_ctrl.nodes import ros_common as rc  # noqa: E402
from formation_ctrl.nodes.status_msg import status_message  # noqa: E402
from formation_ctrl.params import ParameterError  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from formation_ctrl.prediction import LinkClock, OwnMotionPredictor, ReferencePredictor  # noqa: E402
from formation_ctrl.watchdog import ReferenceWatchdog  # noqa: E402
from formation_ctrl.schemes import SchemeError, get_scheme, scheme_names  # noqa: E402

NODE_PARAMS = ("scheme", "references", "t_start", "sync", "qos_reliability", "command_kind", "use_sim_time",
               "stale_timeout", "brake_deceleration", "resume_acceleration",
               "predict_references", "max_prediction", "checkpoint_file", "checkpoint_period",
               "delay_compensation", "uplink_delay")
USAGE = ("usage: follower [--vehicles f1,f2,... [--batched]] --ros-args [-r __ns:=/f1] "
         "--params-file FILE\n  --batched: the followers of this process step one vectorized "
         "controller (same numbers, much less CPU)")
START_WAIT_NS = 2 * 10**9        # wall time (ns) a compensating follower waits for a fresh start
STALE_AT_START_NS = 3 * 10**8    # an own pose older than this (ns) is history, not a start


class FollowerNode(Node):
    """Converts pose messages to arrays, calls the controller, publishes the command."""

    def __init__(self, namespace: str | None = None) -> None:
        super().__init__("follower", **({"namespace": namespace} if namespace else {}))
        scheme_name = rc.declare(self, "scheme", "",
                                 "formation scheme (required): " + ", ".join(scheme_names()))
        try:
            self.scheme = get_scheme(scheme_name)
        except SchemeError:
            raise ParameterError(f"parameter 'scheme': {scheme_name!r} is not one of "
                                 f"{', '.join(scheme_names())}") from None
        self.refs = list(rc.declare(self, "references", ["leader"],
                                       "vehicles whose poses this follower uses"))
        self.t_start = rc.declare(self, "t_start", 0.0, "scenario time of ROS time 0 (s)")
        self.sync = rc.declare(self, "sync", "exact", "exact (lockstep) or latest (real time)")
        if self.sync not in ("exact", "latest"):
            raise ParameterError(f"parameter 'sync': {self.sync!r} is not one of exact, latest")
        qos_reliability = rc.declare(self, "qos_reliability", "reliable",
                                        "pose subscriptions: reliable or best_effort")
        try:
            self.control_qos = rc.control_qos(qos_reliability)
        except ValueError as err:
            raise ParameterError(str(err)) from None
        kind = rc.declare(self, "command_kind", "twist", "command message: twist (cmd_vel), "
                             "drive (cmd_drive, cars) or wrench (cmd_wrench)")
        try:
            self.command = command_kind(kind)
        except ValueError as err:
            raise ParameterError(f"parameter 'command_kind': {err}") from None
        rc.declare_specs(self, self.scheme.parameters)
        values = {s.name: self.get_parameter(s.name).value for s in self.scheme.parameters}
        self.controller = self.scheme.controller_from_params(values)
        self.values = values
        needs = self.scheme.needs(values)
        self.needs_twist, self.needs_neighbors = needs.leader_twist, needs.neighbors
        self.dt = float(values.get("dt", 0.01))
        self.vehicle = self.get_namespace().strip("/") or self.get_name()
        self.watchdog = ReferenceWatchdog(
            timeout=rc.declare(self, "stale_timeout", 0.3, "reference pose older than this (s) "
                                  "relative to the own pose: brake to a stop"),
            brake_decel=rc.declare(self, "brake_deceleration", 3.0, "braking when stale (m/s^2)"),
            resume_accel=rc.declare(self, "resume_acceleration", 3.0, "speed-up limit after a "
                                       "stale period (m/s^2)"))
        self.predict = rc.declare(self, "predict_references", True, "real time: extrapolate a "
                                     "reference pose older than the own pose to its stamp")
        horizon = rc.declare(self, "max_prediction", 0.5, "longest extrapolation of a reference (s)")
        self.predictors = {r: ReferencePredictor(horizon) for r in self.refs}
        self._declare_delay_compensation()
        self.checkpoint = Checkpoint(
            rc.declare(self, "checkpoint_file", "", "file where the controller's learned state "
                       "is saved, and restored from at start ('' = none)"),
            rc.declare(self, "checkpoint_period", 1.0, "save the learned state this often "
                       "(s, scenario time)"))
        self.checkpoint.restore(self.controller, self.get_logger())
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.ref_poses: dict[str, tuple[int, np.ndarray]] = {}
        self.pose_guards = {name: PoseGuard(name) for name in self.refs + ["own"]}
        self.last_stepped = -1
        self.pending = False
        self.stepped = False
        self.rejected_since_step = False
        self.own: tuple[int, np.ndarray] | None = None
        self.cmd_type = rc.message_class(self.command.type_name)
        self.cmd_pub = self.create_publisher(self.cmd_type, self.command.topic_suffix, rc.DATA_QOS)
        self.status_pub = self.create_publisher(FollowerStatus, "status",
                                                rc.DATA_QOS)
        self.reference_subs = [self.create_subscription(
            PoseStamped, rc.pose_topic(ref), lambda m, r=ref: self._on_reference(r, m),
            self.control_qos) for ref in self.refs]
        self.own_sub = self.create_subscription(PoseStamped, "pose", self._on_own_pose,
                                                self.control_qos)
        self.input_subs = self.reference_subs + [self.own_sub]
        self.neighbors: tuple[int, np.ndarray] | None = None
        if self.needs_neighbors:
            from msg_defs.msg import Neighbors
            self.input_subs.append(self.create_subscription(
                Neighbors, "neighbors", self._on_neighbors, self.control_qos))
        self.leader_twist: tuple[int, np.ndarray] | None = None
        if self.needs_twist:
            # Comparison baseline only (true_delta): reads the leader's ground-truth odometry,
            # which a real follower does not have.
            self.get_logger().warn("baseline controller: subscribing to the leader's true "
                                   "odometry (for comparison only)")
            self.input_subs.append(self.create_subscription(
                Odometry, rc.odom_topic(self.refs[0]), self._on_leader_odom, self.control_qos))
        if self.compensate:
            self.input_subs.append(self.create_subscription(
                Time, rc.TIME_ORIGIN_TOPIC, self._on_time_origin, rc.LATCHED_QOS))
        self.ready_pub = self.create_publisher(String, rc.READY_TOPIC, rc.LATCHED_QOS)
        self.ready_timer = self.create_timer(      # steady clock: /clock starts with the run
            0.05, self._announce_when_ready, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"{self.vehicle}: {self.scheme.name} controller, references {self.refs}, "
                               f"sync {self.sync}")

    def _declare_delay_compensation(self) -> None:
        """Smith-predictor parameters (real time with twist commands only, see
        :class:`~formation_ctrl.prediction.OwnMotionPredictor`)."""
        wanted = rc.declare(self, "delay_compensation", True, "real time: predict the own pose "
                            "(replaying the commands sent) and the references to the world step "
                            "the command will act on; needs the world's /formation/time_origin "
                            "and host clocks synchronised (NTP/PTP)")
        uplink = rc.declare(self, "uplink_delay", -1.0, "follower->world delay (s) for the "
                            "compensation; < 0: equal to the measured world->follower delay")
        self.compensate = bool(wanted and self.sync == "latest" and self.command.name == "twist")
        self.dt_ns = rc.dt_to_ns(self.dt)
        self.link = LinkClock(self.dt_ns, None if uplink < 0 else round(uplink * 1e9))
        self.own_motion = OwnMotionPredictor(self.dt)
        self.own_history = ReferencePredictor(0.0, keep=2)   # own measured motion (start)
        self.target_ns = 0
        self.first_try_ns: int | None = None

    def _waiting_to_start(self, ns: int) -> bool:
        """Real time, before the first step: wait (up to START_WAIT s of wall time) for the
        world's time origin when compensating, and for a fresh own pose (a restarted follower
        first receives seconds of history; an NN warm-up on that, predicted forward without
        knowing what moved the vehicle meanwhile, would learn the wrong thing). Then start,
        with the own-motion prediction primed with the measured motion."""
        if not self.compensate or self.stepped:
            return False
        now = time.time_ns()
        self.first_try_ns = now if self.first_try_ns is None else self.first_try_ns
        origin = self.link.origin_ns
        fresh = origin is not None and now - origin - ns < STALE_AT_START_NS
        if not fresh and now - self.first_try_ns < START_WAIT_NS:
            return True
        if origin is None:
            self.get_logger().warn(f"{self.vehicle}: no /formation/time_origin from the world: "
                                   "running without delay compensation", once=True)
        self.own_motion.prior = self.own_history.body_twist()
        return False

    def _announce_when_ready(self) -> None:
        """Timer: publish this vehicle's name on ``/formation/ready`` (latched) once the link
        works both ways: every pose it needs has a matched publisher, and the world's command
        reader is known to its command writer. The real-time world starts when every follower
        is ready: over a lossy link discovery can finish on one side seconds before the other,
        and a follower commanding into the void would learn from motion that never happens."""
        if not all(sub.get_publisher_count() >= 1 for sub in self.reference_subs + [self.own_sub]):
            return
        if not any(e.node_name == rc.WORLD_NODE for e in
                   self.get_subscriptions_info_by_topic(self.cmd_pub.topic_name)):
            return
        self.ready_pub.publish(String(data=self.vehicle))
        self.ready_timer.cancel()

    def _on_time_origin(self, msg: Time) -> None:
        if self.link.origin_ns is None:
            self.get_logger().info(f"{self.vehicle}: world time origin received; delay "
                                   "compensation on")
        self.link.set_origin(rc.stamp_ns(msg))

    # --- parameters ------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        changed = {p.name: p.value for p in params if p.name not in NODE_PARAMS}
        fixed = [p.name for p in params if p.name in NODE_PARAMS and p.name != "use_sim_time"]
        if fixed:
            return SetParametersResult(successful=False,
                                       reason=f"parameter(s) {', '.join(fixed)} are fixed at start-up")
        if not changed:
            return SetParametersResult(successful=True)
        try:
            self.controller.update_params(changed)
        except ParameterError as err:
            self.get_logger().warn(f"rejected parameter update: {err}")
            return SetParametersResult(successful=False, reason=str(err))
        self.get_logger().info(f"parameters updated: {changed}")
        return SetParametersResult(successful=True)

    # --- inputs ----------------------------------------------------------------------------
    def _accept(self, who: str, msg: PoseStamped) -> tuple[int, np.ndarray] | None:
        ns = rc.stamp_ns(msg.header.stamp)
        pose, problem = self.pose_guards[who].check(ns, msg.header.frame_id, rc.pose_from_msg(msg))
        if problem:
            self.rejected_since_step = True
            self.get_logger().warn(f"{self.vehicle}: {who} pose rejected: {problem}",
                                   throttle_duration_sec=1.0)
            return None
        return ns, pose

    def _on_reference(self, ref: str, msg: PoseStamped) -> None:
        accepted = self._accept(ref, msg)
        if accepted is not None:
            self.ref_poses[ref] = accepted
            self.predictors[ref].add(*accepted)
            self.pending = True

    def _on_neighbors(self, msg) -> None:
        """The own range sensor's detections (body frame), for the safety filter."""
        seen = np.array([[p.x, p.y, p.z] for p in msg.positions], float).reshape(-1, 3)
        if not np.all(np.isfinite(seen)):
            self.rejected_since_step = True
            self.get_logger().warn(f"{self.vehicle}: non-finite neighbour detections ignored",
                                   throttle_duration_sec=1.0)
            return
        self.neighbors = (rc.stamp_ns(msg.header.stamp), seen)
        self.pending = True

    def _on_leader_odom(self, msg: Odometry) -> None:
        self.leader_twist = (rc.stamp_ns(msg.header.stamp), rc.twist_from_msg(msg))
        self.pending = True

    def _on_own_pose(self, msg: PoseStamped) -> None:
        accepted = self._accept("own", msg)
        if accepted is not None:
            self.link.arrival(accepted[0], time.time_ns())
            self.own_history.add(*accepted)
            self.own = accepted
            self.pending = True

    def step_pending(self) -> None:
        """Step once for the newest inputs, after a batch of messages was taken.

        Inputs are only stored by the callbacks; stepping after the batch means a follower that
        fell behind answers its newest own pose instead of working through a stale backlog.
        """
        if self.pending:
            self.pending = False
            self._try_step()

    def ready_stamp(self) -> int | None:
        """Stamp (ns) of the step this follower can take now, or None (no side effects)."""
        if self.own is None or self.own[0] <= self.last_stepped:
            return None
        ns = self.own[0]
        if len(self.ref_poses) < len(self.refs):
            return None
        exact = self.sync == "exact"
        if exact and any(self.ref_poses[r][0] != ns for r in self.refs):
            return None
        if self.needs_twist and (self.leader_twist is None
                                 or (exact and self.leader_twist[0] != ns)):
            return None
        if self.needs_neighbors and exact and (self.neighbors is None or self.neighbors[0] != ns):
            return None
        return ns

    def command_target(self, ns: int) -> int:
        """Stamp (ns) of the world step the command answering pose ``ns`` will act on: ``ns``
        itself, or later with delay compensation (the step it reaches the world in; never
        earlier than the previous step's, so the controller's time does not go back)."""
        if not self.compensate:
            return ns
        return max(self.link.apply_stamp(ns, time.time_ns()), self.target_ns)

    def take_inputs(self, ns: int, references: bool = True, target: int | None = None
                    ) -> tuple[float, np.ndarray | None, np.ndarray, dict] | None:
        """Consume the inputs of step ``ns``: (t, reference poses, own pose, extra kwargs) for
        the controller, or None when the references are stale (then it has braked instead).
        All three are for the ``target`` step (default :meth:`command_target`): predicted there
        when it is later than ``ns``. ``references=False`` skips building the reference poses
        (a group needs them once)."""
        self.last_stepped = ns
        if self._waiting_to_start(ns):
            return None
        self.target_ns = self.command_target(ns) if target is None else target
        if self.sync == "latest" and self.watchdog.is_stale(ns, [self.ref_poses[r][0]
                                                                  for r in self.refs]):
            if self.stepped:
                self._brake(ns)
            # else: a (re)started follower still receiving the reference's history: it has
            # commanded nothing yet, so there is nothing to brake from; wait for fresh data
            return None
        extra: dict = {}
        if self.needs_twist:
            extra["leader_twist"] = self.leader_twist[1]
        if self.needs_neighbors:
            extra["neighbors"] = (self.neighbors[1] if self.neighbors is not None
                                  else np.zeros((0, 3)))
        target = self.target_ns
        t = rc.time_of_ns(target, self.t_start, self.dt)
        if not references:
            refs = None
        elif self.sync == "latest" and (self.predict or target > ns):
            refs = np.stack([self.predictors[r].predict(target) for r in self.refs])
        else:
            refs = np.stack([self.ref_poses[r][1] for r in self.refs])
        own = self.own_motion.predict(self.own[1], ns // self.dt_ns, target // self.dt_ns)
        return t, refs, own, extra

    def finish_step(self, ns: int, command: np.ndarray, status: dict) -> None:
        """Publish the controller's command (through the watchdog) and status of step ``ns``."""
        self.stepped = True
        self.checkpoint.maybe_save(self.controller, ns * 1e-9, self.get_logger())
        command = self.watchdog.passthrough(self.command.name, command, self.dt)
        self._publish(ns, command, status)

    def _try_step(self) -> None:
        ns = self.ready_stamp()
        if ns is None:
            return
        inputs = self.take_inputs(ns)
        if inputs is None:
            return
        t, refs, own, extra = inputs
        command = self.controller.step(t, refs, own, **extra)
        self.finish_step(ns, command, self.controller.status())

    def _brake(self, ns: int) -> None:
        """Reference lost: brake to a stop (controller not stepped) and say so in the status.
        Called from :meth:`take_inputs`, which has set the step and its target."""
        command = self.watchdog.braking(self.command.name, self.dt)
        self.get_logger().warn(f"{self.vehicle}: reference pose older than "
                               f"{self.watchdog.timeout} s: braking", throttle_duration_sec=1.0)
        status = dict(self.controller.status()) if self.stepped else {}
        status.update(leader_stale=True, commanded_speed=float(command[0]),
                      commanded_yaw_rate=0.0)
        self._publish(ns, command, status)

    def _publish(self, ns: int, command: np.ndarray, status: dict) -> None:
        if not self.context.ok():
            return          # shutting down: never publish on an invalid context
        status = {**status, "input_rejected": self.rejected_since_step,
                  "missed_inputs": sum(g.rejected for g in self.pose_guards.values())}
        self.rejected_since_step = False
        if self.compensate:
            self.own_motion.record(self.target_ns // self.dt_ns, command)
        stamp = rc.step_stamp(ns, 1)
        out = self.cmd_type()
        out.header.stamp, out.header.frame_id = stamp, f"{self.vehicle}/base_link"
        self.command.fill(out, command)
        if hasattr(out, "speed"):
            out.speed = float(status.get("commanded_speed", 0.0))
        self.cmd_pub.publish(out)
        self.status_pub.publish(status_message(status, self.vehicle, stamp))


class Checkpoint:
    """Periodic save of a controller's learned state, restored when the follower restarts.

    A restarted adaptive controller would otherwise learn from zero while the leader drives at
    speed (and may not re-converge). Saved atomically (write, then rename), so a crash never
    leaves a torn file; controllers without ``learned_state`` are simply not checkpointed.
    """

    def __init__(self, path: str, period: float) -> None:
        self.path = path
        self.period = period
        self.last = -float("inf")

    def restore(self, controller, logger) -> None:
        import os
        if not self.path or not os.path.exists(self.path) or not hasattr(
                controller, "restore_learned_state"):
            return
        try:
            with np.load(self.path) as data:
                controller.restore_learned_state(dict(data))
            logger.info(f"restored the learned state from {self.path}")
        except (OSError, ValueError, KeyError) as err:
            logger.warning(f"checkpoint {self.path} not used: {err}")

    def maybe_save(self, controller, t: float, logger) -> None:
        import os
        if not self.path or t - self.last < self.period or not hasattr(controller,
                                                                        "learned_state"):
            return
        self.last = t
        tmp = f"{self.path}.tmp.npz"
        try:
            np.savez(tmp, **controller.learned_state())
            os.replace(tmp, self.path)
        except OSError as err:
            logger.warning(f"cannot save checkpoint {self.path}: {err}")


class FollowerGroup:
    """Follower nodes of one process that step one batched controller together.

    Same numbers as one controller per follower (the batch is the same math, vectorized), at a
    fraction of the cost: the way to run dozens of followers on few cores. Every member steps
    on the same stamp, with the same reference poses (taken once for the group); a runtime
    parameter update goes to the member's row of the batch where the scheme supports it.
    """

    def __init__(self, nodes: list[FollowerNode]) -> None:
        self.nodes = nodes
        scheme = nodes[0].scheme
        if scheme.batch_from_params is None:
            raise ParameterError(f"scheme {scheme.name!r} has no batched controller")
        self.batch = scheme.batch_from_params([n.values for n in nodes])
        for i, node in enumerate(nodes):
            node.controller = _BatchMember(self.batch, i)
        self._share_references()

    def _share_references(self) -> None:
        """Every member steps on the same reference poses: the first member alone subscribes to
        them, and the others use its validated samples and predictors (one DDS take per
        reference pose instead of one per member)."""
        first = self.nodes[0]
        for node in self.nodes[1:]:
            if node.refs != first.refs:
                continue
            for sub in node.reference_subs:
                node.input_subs.remove(sub)
                node.destroy_subscription(sub)
            node.reference_subs = []
            node.ref_poses, node.predictors = first.ref_poses, first.predictors
            node.pose_guards.update({r: first.pose_guards[r] for r in first.refs})

    def step_pending(self) -> None:
        if not any(n.pending for n in self.nodes):
            return
        stamps = [n.ready_stamp() for n in self.nodes]
        if stamps[0] is None or any(s != stamps[0] for s in stamps):
            return          # members wait for each other (the world sends all poses at once)
        for n in self.nodes:
            n.pending = False
        ns = stamps[0]
        target = self.nodes[0].command_target(ns)     # one step for the whole batch
        inputs = [n.take_inputs(ns, references=i == 0, target=target)
                  for i, n in enumerate(self.nodes)]
        if any(i is None for i in inputs):
            return          # stale references: every member braked
        t, refs, _, extra = inputs[0]
        if "neighbors" in extra:
            extra = {**extra, "neighbors": [i[3]["neighbors"] for i in inputs]}
        own = np.stack([i[2] for i in inputs])
        commands = self.batch.step(t, refs, own, **extra)
        for n, command, status in zip(self.nodes, commands, self.batch.statuses()):
            n.finish_step(ns, command, status)


class _BatchMember:
    """A member's view of a :class:`FollowerGroup` batch (parameter updates, status)."""

    def __init__(self, batch, index: int) -> None:
        self.batch, self.index = batch, index
        self.needs_leader_twist = getattr(batch, "needs_leader_twist", False)
        self.needs_neighbors = getattr(batch, "needs_neighbors", False)

    def update_params(self, changed: dict) -> None:
        try:
            self.batch.update_params(changed, index=self.index)
        except (TypeError, AttributeError):
            raise ParameterError("this scheme's batched followers cannot change parameters one "
                                 "at a time; run one follower per process for that") from None

    def status(self) -> dict:
        return self.batch.statuses()[self.index]


def parse_vehicles(argv: list[str]) -> tuple[list[str], list[str]]:
    """Split ``--vehicles f1,f2`` (before ``--ros-args``) from the remaining arguments."""
    ros_at = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    head, tail = argv[:ros_at], argv[ros_at:]
    vehicles: list[str] = []
    if "--vehicles" in head:
        i = head.index("--vehicles")
        if i + 1 >= len(head):
            raise ParameterError("--vehicles needs a comma-separated list, e.g. f1,f2")
        vehicles = [v.strip().strip("/") for v in head[i + 1].split(",") if v.strip()]
        head = head[:i] + head[i + 2:]
    return vehicles, head + tail


def main(argv: list[str] | None = None) -> int:
    """One follower (namespace from ``-r __ns:=/f1``), or several in one process with
    ``--vehicles f1,f2,...`` (each node ``/<fi>/follower`` takes its section of the params file)."""
    argv = list(argv if argv is not None else sys.argv)
    try:
        vehicles, argv = parse_vehicles(argv)
    except ParameterError as err:
        print(f"follower: {err}", file=sys.stderr)
        return 2
    head = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    batched = "--batched" in head
    argv = [a for a in argv if a != "--batched"]

    def build(nodes: list) -> None:
        for vehicle in vehicles or [None]:
            nodes.append(FollowerNode(namespace=f"/{vehicle}" if vehicle else None))

    def body(nodes: list) -> None:
        steppers = nodes
        if batched and len(nodes) > 1:
            try:
                steppers = [FollowerGroup(nodes)]
            except (ParameterError, AttributeError) as err:   # different gains; no batch form
                nodes[0].get_logger().warn(f"followers not batched: {err}")
        inputs = [sub for node in nodes for sub in node.input_subs]
        rc.spin_with_fast_path(nodes, inputs,
                               after=lambda: [stepper.step_pending() for stepper in steppers])

    return rc.run_nodes(argv, "follower", build, body, (ParameterError,), doc=__doc__,
                        usage=USAGE)


if __name__ == "__main__":
    sys.exit(main())

"""Follower node: one process per follower vehicle, thin wiring around the ROS-free follower
runtime (:class:`~formation_ctrl.runtime.FollowerRuntime`: checks, sync, watchdog, prediction,
delay compensation, start wait, checkpoint).

Subscribes only to the poses of its references (its scheme's: ``/leader/pose``, or ``/vl1/pose``
and ``/vl2/pose``; the consensus baseline also its neighbours') and its own pose (``pose`` in its
namespace; a reference named like the vehicle itself is its own pose); publishes its command
(``cmd_vel`` TwistStamped in the body frame, or for cars
``cmd_drive`` msg_defs/DriveCommand, see :mod:`formation_ctrl.commands`; stamp = the own-pose
stamp it answers) and ``status`` (msg_defs/FollowerStatus). It reads the leader's velocity only
in the ``true_delta`` comparison baseline.

    follower --ros-args -r __ns:=/f1 --params-file f1.yaml      (ros2 run formation_ctrl follower ...)

Parameters are the controller's (``PARAMETERS`` of its module, declared with descriptors) plus
``scheme``, ``references``, ``t_start`` and ``sync``. Message types (:mod:`.adapters`):
``pose_type`` / ``reference_pose_type`` PoseStamped (default), PoseWithCovarianceStamped,
Odometry (topic ``odom``) or tf (``/tf``, the direct transform ``pose_frame_pair`` /
``reference_child_frames``); ``cmd_type`` TwistStamped (default) or Twist; ``frame_id`` the frame
every pose must be in (``map``). Input
subscriptions are volatile, best effort unless ``qos_reliability: reliable`` (README, QoS). The
formation specification (and any other controller parameter) can be changed at runtime with a
parameter update; an invalid update is rejected with a message naming the parameter and its
range, and the running configuration stays. ``health.*`` parameters: the health monitor
(:mod:`formation_ctrl.runtime.health`).

Sync: ``exact`` (lockstep) steps when its own pose and every reference pose of the same stamp are
in; ``latest`` (real time) steps on each own pose with the newest reference poses.

Real time across slow links (``latest``): the node announces itself on ``/formation/ready`` once
its link works both ways (the world starts when all followers did), and with
``delay_compensation`` (default on, twist commands) it answers the pose of step s with the
command for the step k at which that command will reach the world: its own pose is predicted
from s to k by replaying the commands it sent (a Smith predictor,
:class:`~formation_ctrl.runtime.prediction.OwnMotionPredictor`), the references are
extrapolated to k, and the controller steps at t(k). k comes from the world's
``/formation/time_origin``, the host clock (synchronised between hosts, NTP/PTP) and the link
delay (measured world->follower, assumed the same back unless ``uplink_delay`` says otherwise;
:class:`~formation_ctrl.runtime.prediction.LinkClock`). On loopback k = s and nothing changes.
All of this is the runtime's; the node declares the parameters, converts messages to arrays
and publishes what the runtime returns.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

from formation_ctrl import rosenv

rosenv.apply_defaults()

import numpy as np
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

from formation_ctrl import ros as rc
from formation_ctrl.bag.codec import encode_command
from formation_ctrl.commands import command_kind
from formation_ctrl.nodes.status_msg import status_cdr
from formation_ctrl.params import ParameterError, ParamSpec, check_update
from formation_ctrl.ros import adapters
from formation_ctrl.runtime import FollowerRuntime, RuntimeConfig, RuntimeGroup, StepOutput
from formation_ctrl.runtime.follower import SYNC_MODES
from formation_ctrl.runtime.health import PARAMETERS as HEALTH_PARAMETERS
from formation_ctrl.runtime.health import HealthLimits
from formation_ctrl.runtime.limits import PARAMETERS as LIMIT_PARAMETERS
from formation_ctrl.runtime.limits import CommandLimits
from formation_ctrl.schemes import SchemeError, get_scheme, scheme_names
from formation_ctrl.vehicle_class import VehicleClassError
from msg_defs.msg import FollowerStatus

USAGE = ("usage: follower [--vehicles f1,f2,... [--batched]] --ros-args [-r __ns:=/f1] "
         "--params-file FILE\n  --batched: the followers of this process step one vectorized "
         "controller (same numbers, much less CPU)")


class RosLogger:
    """:class:`~formation_ctrl.runtime.RuntimeLogger` over a node's ROS logger; throttled per
    message key (steady clock), as each warning had its own throttle before."""

    def __init__(self, logger) -> None:
        self.logger = logger
        self.last: dict[str, float] = {}

    def info(self, msg: str) -> None:
        self.logger.info(msg)

    def warning(self, msg: str, key: str = "", throttle_s: float = 0.0,
                once: bool = False) -> None:
        if self._due(key, throttle_s, once):
            self.logger.warning(msg)

    def error(self, msg: str, key: str = "", throttle_s: float = 0.0) -> None:
        if self._due(key, throttle_s):
            self.logger.error(msg)

    def _due(self, key: str, throttle_s: float, once: bool = False) -> bool:
        now = time.monotonic()
        last = self.last.get(key)
        if last is not None and (once or now - last < throttle_s):
            return False
        self.last[key] = now
        return True


class FollowerNode(Node):
    """Converts messages to arrays, calls the follower runtime, publishes its output."""

    def __init__(self, namespace: str | None = None) -> None:
        super().__init__("follower", **({"namespace": namespace} if namespace else {}))
        scheme_name = rc.declare(self, "scheme", "",
                                 "formation scheme (required): " + ", ".join(scheme_names()))
        try:
            self.scheme = get_scheme(scheme_name)
        except SchemeError:
            raise ParameterError(f"parameter 'scheme': {scheme_name!r} is not one of "
                                 f"{', '.join(scheme_names())}") from None
        self.vehicle = self.get_namespace().strip("/") or self.get_name()
        config = self._declare_config()
        qos_reliability = rc.declare(self, "qos_reliability", rc.DEFAULT_RELIABILITY,
                                     "input subscriptions (volatile): best_effort (matches "
                                     "every publisher) or reliable (lockstep)")
        try:
            self.control_qos = rc.control_qos(qos_reliability)
        except ValueError as err:
            raise ParameterError(str(err)) from None
        self._declare_adapters(config.references)
        self.announce_ready = rc.declare(self, "announce_ready", True, "announce on "
                                         "/formation/ready once the link to the world works "
                                         "both ways (false on a robot: no world)")
        self.recorded = rc.declare(self, "recorded", False, "a recorder records this run: the "
                                   "ready announcement waits until its readers of the command "
                                   "and status topics are matched too (volatile samples "
                                   "published before would be missing from the bag)")
        period = rc.declare(self, "status_period", 0.0, "publish the status at most this often "
                            "(s, ROS time; 0 = every step); a fault status, and the step a "
                            "fault ends, go out at once")
        self.status_period_ns = round(max(0.0, float(period)) * 1e9)
        self._status_stamp: int | None = None       # stamp (ns) of the last status sent
        self._status_fault = False
        rc.declare_specs(self, self.scheme.parameters)
        values = {s.name: self.get_parameter(s.name).value for s in self.scheme.parameters}
        config = replace(config, dt=float(values.get("dt", 0.01)))
        self.runtime = FollowerRuntime(self.scheme, values, config, RosLogger(self.get_logger()))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._create_endpoints()
        self.get_logger().info(f"{self.vehicle}: {self.scheme.name} controller, references "
                               f"{self.runtime.refs}, sync {config.sync}")

    def _declare_config(self) -> RuntimeConfig:
        """The runtime's parameters (all fixed at start-up)."""
        refs = rc.declare(self, "references", ["leader"], "vehicles whose poses this follower uses")
        t_start = rc.declare(self, "t_start", 0.0, "scenario time of ROS time 0 (s)")
        sync = rc.declare(self, "sync", "exact", "exact (lockstep) or latest (real time)")
        if sync not in SYNC_MODES:
            raise ParameterError(f"parameter 'sync': {sync!r} is not one of exact, latest")
        kind = rc.declare(self, "command_kind", "twist", "command message: twist (cmd_vel), "
                             "drive (cmd_drive, cars) or wrench (cmd_wrench)")
        try:
            self.command = command_kind(kind)
        except ValueError as err:
            raise ParameterError(f"parameter 'command_kind': {err}") from None
        return RuntimeConfig(
            name=self.vehicle, references=tuple(refs), sync=sync, t_start=t_start,
            command_kind=self.command.name,
            stale_timeout=rc.declare(self, "stale_timeout", 0.3, "reference pose older than "
                                     "this (s) relative to the own pose: brake to a stop"),
            brake_deceleration=rc.declare(self, "brake_deceleration", 3.0,
                                          "braking when stale or tripped (m/s^2; with a "
                                          "vehicle_class: its max_deceleration)"),
            resume_acceleration=rc.declare(self, "resume_acceleration", 3.0, "speed-up limit "
                                           "after a stale period (m/s^2; with a vehicle_class: "
                                           "its max_acceleration)"),
            predict_references=rc.declare(self, "predict_references", True, "real time: "
                                          "extrapolate a reference pose older than the own "
                                          "pose to its stamp"),
            max_prediction=rc.declare(self, "max_prediction", 0.5,
                                      "longest extrapolation of a reference (s)"),
            checkpoint_file=rc.declare(self, "checkpoint_file", "", "file where the "
                                       "controller's learned state is saved, and restored from "
                                       "at start ('' = none)"),
            checkpoint_period=rc.declare(self, "checkpoint_period", 1.0, "save the learned "
                                         "state this often (s, scenario time)"),
            delay_compensation=rc.declare(self, "delay_compensation", True, "real time: "
                                          "predict the own pose (replaying the commands sent) "
                                          "and the references to the world step the command "
                                          "will act on; needs the world's "
                                          "/formation/time_origin and host clocks synchronised "
                                          "(NTP/PTP)"),
            uplink_delay=rc.declare(self, "uplink_delay", -1.0, "follower->world delay (s) for "
                                    "the compensation; < 0: equal to the measured "
                                    "world->follower delay"),
            frame_id=rc.declare(self, "frame_id", rc.MAP_FRAME, "frame every pose input must "
                                "be in (the world's map; on robots the frame leader and follower "
                                "share, e.g. odom or a GNSS frame)"),
            health=self._declare_health(), limits=self._declare_limits())

    def _declare_adapters(self, refs: tuple[str, ...]) -> None:
        """Message types of the pose inputs and of the command (:mod:`.adapters`)."""
        own = rc.declare(self, "pose_type", "PoseStamped", "own pose message: "
                         + ", ".join(adapters.POSE_TYPES) + " (tf: the transform pose_frame_pair)")
        ref = rc.declare(self, "reference_pose_type", "PoseStamped", "reference pose messages: "
                         + ", ".join(adapters.POSE_TYPES) + " (tf: pose_frame_pair's parent -> "
                         "reference_child_frames)")
        pair = rc.declare(self, "pose_frame_pair", ["map", "base_link"],
                          "tf: [parent, child] frames of the own pose")
        children = rc.declare(self, "reference_child_frames", [""], "tf: child frame of each "
                              "reference, in the order of 'references' ([''] = <ref>/base_link)")
        cmd = rc.declare(self, "cmd_type", "TwistStamped", "twist command message: "
                         + ", ".join(adapters.CMD_TYPES))
        try:
            parent_child = adapters.frame_pair(list(pair), "pose_frame_pair")
            children = [c for c in children if c] or [f"{r}/base_link" for r in refs]
            if len(children) != len(refs):
                raise adapters.AdapterError(f"parameter 'reference_child_frames': one frame per "
                                            f"reference {list(refs)} expected, got {children}")
            self.own_input = adapters.pose_input(own, None, parent_child, "pose_type")
            self.ref_inputs = {r: adapters.pose_input(ref, r, (parent_child[0], c),
                                                      "reference_pose_type")
                               for r, c in zip(refs, children)}
            if cmd != "TwistStamped" and self.command.name != "twist":
                raise adapters.AdapterError(f"parameter 'cmd_type': {cmd!r} applies to "
                                            "command_kind twist only")
            self.cmd_type_name = (adapters.command_type(cmd) if self.command.name == "twist"
                                  else self.command.type_name)
            self.own_class = self.own_input.msg_class()
            self.ref_classes = {r: i.msg_class() for r, i in self.ref_inputs.items()}
        except adapters.AdapterError as err:
            raise ParameterError(str(err)) from None

    def _declare_limits(self) -> CommandLimits | None:
        """The vehicle's command limits (``vehicle_class``, fixed at start-up)."""
        rc.declare_specs(self, LIMIT_PARAMETERS)
        try:
            return CommandLimits.from_params({p.name: self.get_parameter(p.name).value
                                              for p in LIMIT_PARAMETERS})
        except VehicleClassError as err:
            raise ParameterError(f"parameter 'vehicle_class': {err}") from None

    def _declare_health(self) -> HealthLimits:
        """The health monitor's ``health.*`` parameters (fixed at start-up)."""
        rc.declare_specs(self, HEALTH_PARAMETERS)
        return HealthLimits.from_params({p.name: self.get_parameter(p.name).value
                                         for p in HEALTH_PARAMETERS})

    def _create_endpoints(self) -> None:
        """Publishers, the subscriptions the scheme needs, and the ready announcement."""
        runtime = self.runtime
        self.cmd_type = rc.message_class(self.cmd_type_name)
        self.cmd_pub = self.create_publisher(self.cmd_type, self.command.topic_suffix, rc.DATA_QOS)
        self.status_pub = self.create_publisher(FollowerStatus, "status", rc.DATA_QOS)
        self.cmd_frame = f"{self.vehicle}/base_link"
        self.cmd_raw = hasattr(self.cmd_type(), "header")   # stamped: published serialized
        self.reference_subs = [self.create_subscription(
            self.ref_classes[ref], self.ref_inputs[ref].topic,
            lambda m, r=ref: self._on_reference(r, m), self.control_qos,
            raw=self.ref_inputs[ref].raw) for ref in runtime.refs if ref != self.vehicle]
        self.own_sub = self.create_subscription(self.own_class, self.own_input.topic,
                                                self._on_own_pose, self.control_qos,
                                                raw=self.own_input.raw)
        self.input_subs = self.reference_subs + [self.own_sub]
        if runtime.needs.neighbors:
            from msg_defs.msg import Neighbors
            self.input_subs.append(self.create_subscription(
                Neighbors, "neighbors", self._on_neighbors, self.control_qos))
        if runtime.needs.leader_twist:
            # Comparison baseline only (true_delta): reads the leader's ground-truth odometry,
            # which a real follower does not have.
            self.get_logger().warn("baseline controller: subscribing to the leader's true "
                                   "odometry (for comparison only)")
            self.input_subs.append(self.create_subscription(
                Odometry, rc.odom_topic(runtime.refs[0]), self._on_leader_odom,
                self.control_qos))
        if runtime.compensate:
            self.input_subs.append(self.create_subscription(
                Time, rc.TIME_ORIGIN_TOPIC, self._on_time_origin, rc.LATCHED_QOS))
        if not self.announce_ready:
            return
        self.ready_pub = self.create_publisher(String, rc.READY_TOPIC, rc.LATCHED_QOS)
        self.ready_timer = self.create_timer(      # steady clock: /clock starts with the run
            0.05, self._announce_when_ready, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _announce_when_ready(self) -> None:
        """Timer: publish this vehicle's name on ``/formation/ready`` (latched) once the link
        works both ways: every pose it needs has a matched publisher, and the world's command
        reader is known to its command writer. The real-time world starts when every follower
        is ready: over a lossy link discovery can finish on one side seconds before the other,
        and a follower commanding into the void would learn from motion that never happens."""
        if not all(sub.get_publisher_count() >= 1 for sub in self.reference_subs + [self.own_sub]):
            return
        readers = {rc.WORLD_NODE, rc.RECORDER_NODE} if self.recorded else {rc.WORLD_NODE}
        if not readers <= self._reader_nodes(self.cmd_pub):
            return
        recorder = {rc.RECORDER_NODE} if self.recorded else set()
        if not recorder <= self._reader_nodes(self.status_pub):
            return
        if not (rc.writers_matched(self, [self.cmd_pub], expected=len(readers))
                and rc.writers_matched(self, [self.status_pub], expected=len(recorder))):
            return      # volatile: a reader (world, recorder) not matched yet would miss samples
        self.ready_pub.publish(String(data=self.vehicle))
        self.ready_timer.cancel()

    def _reader_nodes(self, pub) -> set[str]:
        """Names of the nodes the graph knows to read ``pub``'s topic."""
        return {e.node_name for e in self.get_subscriptions_info_by_topic(pub.topic_name)}

    # --- parameters ------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        """A parameter update: the node's own parameters are fixed at start-up (ParamSpec
        ``runtime`` false), the controller's go to the runtime; both through
        :func:`~formation_ctrl.params.check_update`."""
        controller = {s.name for s in self.scheme.parameters}
        changed = {p.name: p.value for p in params if p.name in controller}
        own = {p.name: p.value for p in params if p.name not in controller
               and p.name != "use_sim_time"}          # rclpy's own, applied by rclpy
        current = {name: p.value for name, p in self.get_parameters_by_prefix("").items()}
        try:
            check_update([ParamSpec(name, value, "node parameter") for name, value
                          in current.items() if name not in controller], current, own)
            if changed:
                self.runtime.update_params(changed)
        except ParameterError as err:
            self.get_logger().warn(f"rejected parameter update: {err}")
            return SetParametersResult(successful=False, reason=str(err))
        if changed:
            self.get_logger().info(f"parameters updated: {changed}")
        return SetParametersResult(successful=True)

    # --- inputs (messages -> arrays) -------------------------------------------------------
    def _on_reference(self, ref: str, msg) -> None:
        pose_input = self.ref_inputs[ref]
        for stamp_ns, frame_id, pose in self._samples(pose_input, self.ref_classes[ref], msg):
            self.runtime.on_reference(ref, stamp_ns, frame_id, pose, self._clock_ns())

    def _on_own_pose(self, msg) -> None:
        """The own pose; also the reference row of the own vehicle where the scheme has one
        (consensus: no second subscription to the own pose)."""
        own_ref = self.vehicle in self.runtime.refs
        for stamp_ns, frame_id, pose in self._samples(self.own_input, self.own_class, msg):
            clock = self._clock_ns()
            if own_ref:
                self.runtime.on_reference(self.vehicle, stamp_ns, frame_id, pose, clock)
            self.runtime.on_own_pose(stamp_ns, frame_id, pose, time.time_ns(), clock)

    @staticmethod
    def _samples(pose_input: adapters.PoseInput, msg_class: type, msg) -> list[adapters.Sample]:
        """The samples of a message (a raw input's serialized bytes: :func:`rc.from_raw`)."""
        if not pose_input.raw:
            return pose_input.convert(msg)
        return rc.from_raw(msg, pose_input.convert, msg_class, pose_input.convert)

    def _clock_ns(self) -> int:
        """This node's ROS clock (ns; sim time from /clock under use_sim_time, 0 before the
        first /clock): the receiver's clock a pose stamp must not be ahead of.

        Under use_sim_time the newest ``/clock`` is taken here, when a pose needs it: rclpy's
        ``/clock`` subscription (depth 1) is not in the node loop, so ``/clock`` wakes nothing;
        only the future-stamp check and, in ``latest`` sync, the staleness of
        rejected references read this clock."""
        rc.NodeLoop.take(sub for sub in self.subscriptions if sub.topic_name == rc.CLOCK_TOPIC)
        return self.get_clock().now().nanoseconds

    def _on_neighbors(self, msg) -> None:
        seen = np.array([[p.x, p.y, p.z] for p in msg.positions], float).reshape(-1, 3)
        self.runtime.on_neighbors(rc.stamp_ns(msg.header.stamp), seen)

    def _on_leader_odom(self, msg: Odometry) -> None:
        self.runtime.on_leader_twist(rc.stamp_ns(msg.header.stamp), rc.twist_from_msg(msg))

    def _on_time_origin(self, msg: Time) -> None:
        self.runtime.on_time_origin(rc.stamp_ns(msg))

    # --- output ----------------------------------------------------------------------------
    def step_pending(self) -> None:
        """Step once for the newest inputs, after a batch of messages was taken."""
        out = self.runtime.step(time.time_ns())
        if out is not None:
            self.publish(out)

    def publish(self, out: StepOutput) -> None:
        """Publish the command of one step and, when due (:meth:`_status_due`), its status
        (stamp: the own pose answered), both serialized here (fixed-layout CDR) and published
        raw; nothing once the context is shut down (a stop signal arrived)."""
        if not self.context.ok():
            return
        status = out.status
        if not self.cmd_raw:                  # a plain Twist (no header): a message
            self.cmd_pub.publish(self.command.fill(self.cmd_type(), out.command))
        else:
            self.cmd_pub.publish(encode_command(
                self.command.name, out.command, out.stamp_ns, self.cmd_frame,
                speed=float(status.get("commanded_speed", 0.0))))
        if self._status_due(out.stamp_ns, bool(status.get("fault", False))):
            self.status_pub.publish(status_cdr(status, self.vehicle, out.stamp_ns))

    def _status_due(self, stamp_ns: int, fault: bool) -> bool:
        """Whether this step's status goes out: every ``status_period`` (s of ROS time, from
        the stamps; 0: every step), and at once while faulted or when the fault state changes."""
        last = self._status_stamp
        due = (last is None or fault or fault != self._status_fault or stamp_ns < last
               or stamp_ns - last >= self.status_period_ns)
        if due:
            self._status_stamp, self._status_fault = stamp_ns, fault
        return due


class FollowerGroup:
    """Follower nodes of one process that step one batched controller together
    (:class:`~formation_ctrl.runtime.RuntimeGroup`): same numbers as one controller per
    follower, at a fraction of the cost. Members sharing the first member's references drop
    their own reference subscriptions (one DDS take per reference pose instead of one per
    member)."""

    def __init__(self, nodes: list[FollowerNode]) -> None:
        self.nodes = nodes
        self.group = RuntimeGroup([n.runtime for n in nodes])
        for i in self.group.shared:
            node = nodes[i]
            for sub in node.reference_subs:
                node.input_subs.remove(sub)
                node.destroy_subscription(sub)
            node.reference_subs = []

    def step_pending(self) -> None:
        for i, out in self.group.step(time.time_ns()):
            self.nodes[i].publish(out)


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
            except ParameterError as err:     # different gains; no batched controller
                nodes[0].get_logger().warn(f"followers not batched: {err}")
        inputs = [sub for node in nodes for sub in node.input_subs]   # not /clock: on demand
        rc.NodeLoop(nodes, inputs).spin(
            after=lambda: [stepper.step_pending() for stepper in steppers])

    return rc.run_nodes(argv, "follower", build, body, (ParameterError,), doc=__doc__,
                        usage=USAGE)


if __name__ == "__main__":
    sys.exit(main())

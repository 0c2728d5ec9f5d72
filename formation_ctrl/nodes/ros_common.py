"""Wiring shared by the project's nodes: QoS, topic names, message <-> array conversion, the
process life (:func:`run_nodes`) and the one event loop of every node (:class:`NodeLoop`).

Only this package's ``nodes`` (and ``sim_world.world_node``) import rclpy. Arrays follow
:mod:`formation_ctrl.pose`: pose ``(7,)`` [x, y, z, qx, qy, qz, qw] in ``map``, twist ``(6,)`` body.
"""

from __future__ import annotations

import math
import time
from typing import Any, Iterable

from builtin_interfaces.msg import Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from formation_ctrl import shutdown
from formation_ctrl.bag import (  # noqa: F401
    RUN_INFO_TOPIC, SUMMARY_TOPIC, BagError, fill_pose, fill_twist, pose_from_msg, twist_from_msg)
from formation_ctrl.params import ParamSpec
from formation_ctrl.runtime.stamps import dt_to_ns, time_of_ns  # noqa: F401

MAP_FRAME = "map"
WORLD_NODE = "world"          # node name of sim_world.world_node (followers check it hears them)
RECORDER_PROGRESS_TOPIC = "/formation/recorder_progress"
# builtin_interfaces/Time, latched: system time (CLOCK_REALTIME) at which the real-time world
# published step 0; followers use it for delay compensation (formation_ctrl.runtime.prediction.LinkClock)
TIME_ORIGIN_TOPIC = "/formation/time_origin"
# std_msgs/String, latched per follower: its vehicle name once its link works both ways
READY_TOPIC = "/formation/ready"
# QoS (the table of every topic is docs/qos.md). Matching: a reliable reader does not match a
# best-effort writer; a transient-local reader does not match a volatile writer. So readers of
# data are volatile, and best effort by default: they match every publisher, including ordinary
# ROS nodes (reliable or sensor-data QoS).

# Latched one-off topics (run info, summary, time origin, recorder progress, readiness):
# reliable, transient local, so a reader that comes later still gets the last sample.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Reader of /formation/ready: latched, one sample per follower (each follower is its writer).
READY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Send buffer of a data writer, in samples: a reliable reader may lag this far before it loses a
# sample (the recorder: a lockstep world stays within ``recorder_window`` (400) steps of it; in
# real time 10 s at 100 Hz). Volatile: it is never re-sent to a reader that joins late.
DATA_DEPTH = 1000
# Every data publisher (poses, odometry, /clock, commands, status, neighbours, markers):
# reliable and volatile. Matches every volatile reader, reliable or best effort (ROS default
# and sensor-data QoS), and delivers every sample published after a reliable reader matched.
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DATA_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# Readers of the control loop (followers, world) by default: best effort and volatile, so they
# match every publisher; a lost sample stays lost and the newest is delivered at once (the
# readers act on the newest sample). ``qos_reliability: reliable`` (formation-run) makes them
# reliable: lockstep needs every sample, in order.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                         reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
QOS_RELIABILITY = ("best_effort", "reliable")
DEFAULT_RELIABILITY = "best_effort"


def control_qos(reliability: str = DEFAULT_RELIABILITY) -> QoSProfile:
    """CONTROL_QOS with the reliability named by the ``qos_reliability`` parameter.

    ``best_effort`` (default): matches every publisher (reliable or best effort); a lost sample
    stays lost and the newest is delivered at once. ``reliable``: lost samples are re-sent and
    delivered in order (over a lossy link newer samples wait behind a lost one); matches only
    reliable publishers (every publisher of this project, ROS's default QoS; not sensor-data
    QoS). Both are volatile: a reader that starts late receives only new samples.
    """
    if reliability not in QOS_RELIABILITY:
        raise ValueError(f"parameter 'qos_reliability': {reliability!r} is not one of "
                         f"{', '.join(QOS_RELIABILITY)}")
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=CONTROL_QOS.depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliability == "reliable"
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=DurabilityPolicy.VOLATILE)


def writers_matched(node: Any, publishers: Iterable[Any], expected: int = 0) -> bool:
    """Every publisher has matched at least ``expected`` readers and every reader of its topic
    that the graph knows (volatile data reaches only readers matched before it is published)."""
    return all(pub.get_subscription_count() >= max(expected, node.count_subscribers(pub.topic_name))
               for pub in publishers)


def pose_topic(vehicle: str) -> str:
    return f"/{vehicle}/pose"


def odom_topic(vehicle: str) -> str:
    return f"/{vehicle}/odom"


def status_topic(vehicle: str) -> str:
    return f"/{vehicle}/status"


def message_class(type_name: str):
    """The rclpy message class of ``package/msg/Type``."""
    import importlib
    package, _, name = type_name.replace("/msg/", "/").partition("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def step_stamp(k: int, dt_ns: int) -> Time:
    """Header stamp of world step k: ROS time = k * dt (scenario time - t_start)."""
    ns = k * dt_ns
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def scenario_time(stamp: Time, t_start: float, dt: float) -> float:
    """Scenario time (s) of a ``builtin_interfaces/Time`` stamp (see :func:`time_of_ns`)."""
    return time_of_ns(stamp_ns(stamp), t_start, dt)


def declare_specs(node: Any, specs: Iterable[ParamSpec]) -> None:
    """Declare each :class:`ParamSpec` as a ROS parameter with a descriptor (range in the text).

    Range checking is done by the node's set-parameters callback with ``ParamSpec.check``, so a
    bad value gets a message naming the parameter and the allowed range, not an exception.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    from formation_ctrl.params import ParameterError
    for spec in specs:
        descriptor = ParameterDescriptor(
            description=f"{spec.description} (allowed: {spec.range_text()})")
        try:
            node.declare_parameter(spec.name, spec.default, descriptor)
        except (InvalidParameterTypeException, InvalidParameterValueException) as err:
            raise ParameterError(f"parameter '{spec.name}': expected "
                                 f"{type(spec.default).__name__} ({spec.range_text()}): "
                                 f"{err}") from None


def params_file_text(node_fqn: str, params: dict[str, Any]) -> str:
    """A ROS 2 ``--params-file`` YAML document for one node."""
    import yaml
    return yaml.safe_dump({node_fqn: {"ros__parameters": dict(params)}}, sort_keys=True)


def from_raw(raw: bytes, decode: Any, msg_class: type, convert: Any) -> Any:
    """What a raw subscription took, read: ``decode(raw)`` (numpy on little-endian plain CDR,
    :mod:`formation_ctrl.bag.codec`); from a writer with another CDR encapsulation (``decode``
    raises BagError) rclpy deserializes it into ``msg_class`` and ``convert`` reads that."""
    try:
        return decode(raw)
    except BagError:
        from rclpy.serialization import deserialize_message
        return convert(deserialize_message(raw, msg_class))


def declare(node: Any, name: str, default: Any, description: str) -> Any:
    """Declare one ROS parameter with a description and return its value."""
    from rcl_interfaces.msg import ParameterDescriptor
    node.declare_parameter(name, default, ParameterDescriptor(description=description))
    return node.get_parameter(name).value


def wants_help(argv: list[str] | None, name: str, doc: str | None,
               usage: str | None = None) -> bool:
    """Print the node's documentation for ``-h``/``--help`` (before ``--ros-args``);
    ``usage`` replaces the generic usage line."""
    import sys
    args = list(argv if argv is not None else sys.argv)[1:]
    head = args[:args.index("--ros-args")] if "--ros-args" in args else args
    if "-h" not in head and "--help" not in head:
        return False
    print(f"{name}: a formation_ctrl ROS 2 node\n\n{(doc or '').strip()}\n\n"
          f"{usage or f'usage: {name} --ros-args [-p NAME:=VALUE ...] [--params-file FILE]'}\n"
          "Every parameter is declared with a description: list them with "
          f"`ros2 param describe /{name} ...` on a ROS 2 install.")
    return True


def run_nodes(argv: list[str] | None, name: str, build: Any, body: Any,
              config_errors: tuple[type[BaseException], ...] = (),
              cleanup: Any = None, interrupted: int = 0, doc: str | None = None,
              usage: str | None = None) -> int:
    """The life of a node process: init, build the nodes, run, always shut down cleanly.

    SIGINT and SIGTERM only request the stop (:mod:`formation_ctrl.shutdown`; rclpy's own
    handlers, which invalidate the context at once, are not installed): a :class:`NodeLoop`
    ends its ``spin`` after the iteration, any other ``body`` is interrupted by
    :class:`~formation_ctrl.shutdown.StopRequested`. ``build`` and ``cleanup`` are never
    interrupted, a second signal is ignored, and the context is shut down only after the nodes
    are destroyed, so nothing publishes on an invalid context.

    Args:
        build: ``build(nodes)`` appends the nodes it creates to ``nodes`` (so a partly built
            set is still destroyed on error).
        body: ``body(nodes) -> exit code | None``, the process's loop.
        config_errors: exceptions that mean bad configuration: one line on stderr, exit 2.
        cleanup: ``cleanup(nodes)`` before the nodes are destroyed (e.g. close a bag).
        interrupted: exit code after Ctrl-C / SIGTERM.
        doc, usage: what ``--help`` prints (:func:`wants_help`).
    """
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    if wants_help(argv, name, doc, usage):
        return 0
    shutdown.install()
    rclpy.init(args=argv if argv is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Any] = []
    code = 0
    try:
        build(nodes)
        settle_garbage_collector()
        if not shutdown.requested():
            with shutdown.raising():
                code = body(nodes) or 0
    except config_errors as err:
        print(f"{name}: {err}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = interrupted
    finally:
        if cleanup is not None:
            cleanup(nodes)
        for node in nodes:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return interrupted if shutdown.requested() and code != 2 else code


def settle_garbage_collector() -> None:
    """Collect once and freeze what start-up made (imports, nodes, the scenario's tables) into
    the collector's permanent generation: a full collection during the run then walks only what
    the run itself keeps. Unfrozen, the world's first full collections came in the run's first
    second (3 of 134-150 ms on a loaded host), each a burst of missed commands."""
    import gc
    gc.collect()
    gc.freeze()


STOP_POLL = 0.1      # s: longest single wait of NodeLoop.spin, so a stop is honoured within it
SERVICE_POLL = 0.1   # s: how often a NodeLoop looks for service requests and due timers


class NodeLoop:
    """The one event loop of every node process: one persistent rclpy wait set over the given
    subscriptions; it blocks until one is ready and takes only the ready ones (every message
    waiting on a ready subscription, each through its callback).

    rclpy's executor rebuilds its wait set and a generator of handlers per callback; that was
    the dominant per-message cost (issue 14). Services (the parameter services of
    ``ros2 param``) and timers are not in that wait set (a batched process has six services
    per node: adding them to every wait would cost more than the messages): every
    :data:`SERVICE_POLL` s a second wait set over them is polled (no wait), and only if one is
    ready an executor serves it (``spin_once(0)``), so their rclpy semantics stay; a request
    or a timer is late by at most that. Subscriptions not listed (e.g. the ``/clock`` of
    ``use_sim_time``) never wake the loop; :meth:`take` reads one on demand. Entities created
    after the loop are not waited on.

    Args:
        nodes: the process's nodes (one context).
        subscriptions: what wakes the loop (default: every subscription of ``nodes``).
    """

    def __init__(self, nodes: Iterable[Any], subscriptions: Iterable[Any] | None = None) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        self.nodes = list(nodes)
        subs = (list(subscriptions) if subscriptions is not None
                else [s for node in self.nodes for s in node.subscriptions])
        self.context = self.nodes[0].context
        self._subs = {s.handle.pointer: (s.handle, s.msg_type, s.raw, s.callback) for s in subs}
        self._sub_handles = [s.handle for s in subs]
        self._wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, self.context.handle)
        self._services = [s.handle for node in self.nodes for s in node.services]
        self._timers = [t.handle for node in self.nodes for t in node.timers]
        self._service_set = _rclpy.WaitSet(0, 0, len(self._timers), 0, len(self._services), 0,
                                           self.context.handle)
        self._next_poll = 0.0
        self._executor: Any = None

    def spin_once(self, timeout: float) -> int:
        """Wait at most ``timeout`` s (0: poll) for a ready subscription and take what is
        ready; then serve services and timers if :data:`SERVICE_POLL` s passed since the last
        look.

        Returns:
            Number of messages taken.
        """
        ws = self._wait_set
        ws.clear_entities()
        for handle in self._sub_handles:
            ws.add_subscription(handle)
        ws.wait(max(0, int(timeout * 1e9)))
        handled = 0
        for pointer in ws.get_ready_entities("subscription"):
            handle, msg_type, raw, callback = self._subs[pointer]
            while (info := handle.take_message(msg_type, raw)) is not None:
                callback(info[0])
                handled += 1
        if (self._services or self._timers) and time.monotonic() >= self._next_poll:
            self._next_poll = time.monotonic() + SERVICE_POLL
            self._serve()
        return handled

    def _serve(self) -> None:
        """Ready service requests and timers (no wait): the executor runs them."""
        ws = self._service_set
        ws.clear_entities()
        for handle in self._timers:
            ws.add_timer(handle)
        for handle in self._services:
            ws.add_service(handle)
        ws.wait(0)
        work = len(ws.get_ready_entities("timer")) + len(ws.get_ready_entities("service"))
        if work and self._executor is None:
            from rclpy.executors import SingleThreadedExecutor
            self._executor = SingleThreadedExecutor(context=self.context)
            for node in self.nodes:
                self._executor.add_node(node)
        for _ in range(work):
            self._executor.spin_once(timeout_sec=0.0)

    def running(self) -> bool:
        """True until a stop is requested (signal) or the nodes' context is shut down."""
        return not shutdown.requested() and self.context.ok()

    def spin(self, until: Any = None, after: Any = None, timeout: float = math.inf) -> bool:
        """Handle what arrives until ``until()`` is true (returns True), ``timeout`` s pass, a
        stop is requested or the context is shut down (False). ``after()`` runs after every
        wake (a batch of messages, or a wait of at most :data:`STOP_POLL` s). A signal never
        interrupts an iteration; a stop is honoured within :data:`STOP_POLL` s."""
        deadline = time.monotonic() + timeout
        with shutdown.polled():
            while until is None or not until():
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self.running():
                    return False
                self.spin_once(min(remaining, STOP_POLL))
                if after is not None:
                    after()
        return True

    @staticmethod
    def take(subscriptions: Iterable[Any]) -> int:
        """Take every message waiting on ``subscriptions`` now (no wait) through each one's
        callback; for subscriptions read on demand rather than waited on. Returns the count."""
        handled = 0
        for sub in subscriptions:
            while (info := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                sub.callback(info[0])
                handled += 1
        return handled

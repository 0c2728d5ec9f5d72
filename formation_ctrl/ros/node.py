"""What every node of the project does the same way: declare its parameters, answer ``--help``,
live and stop (:func:`run_nodes`), match its writers, read a raw subscription.

Arrays follow :mod:`formation_ctrl.pose`: pose ``(7,)`` [x, y, z, qx, qy, qz, qw] in ``map``,
twist ``(6,)`` body.
"""

from __future__ import annotations

import importlib
from typing import Any, Iterable

from builtin_interfaces.msg import Time

from formation_ctrl import shutdown
from formation_ctrl.bag.types import BagError
from formation_ctrl.params import ParamSpec
from formation_ctrl.stamps import split_ns, stamp_ns, time_of_ns

MAP_FRAME = "map"
WORLD_NODE = "world"          # node name of sim_world.world_node (followers check it hears them)
RECORDER_NODE = "recorder"    # node name of formation_ctrl.nodes.recorder_node (the same, recorded)


def writers_matched(node: Any, publishers: Iterable[Any], expected: int = 0) -> bool:
    """Every publisher has matched at least ``expected`` readers and every reader of its topic
    that the graph knows (volatile data reaches only readers matched before it is published)."""
    return all(pub.get_subscription_count() >= max(expected, node.count_subscribers(pub.topic_name))
               for pub in publishers)


def message_class(type_name: str):
    """The rclpy message class of ``package/msg/Type`` (``package/Type`` accepted).

    Raises:
        ImportError, AttributeError: the type is not available in this environment.
    """
    package, _, name = type_name.replace("/msg/", "/").partition("/")
    if not package or not name:
        raise ImportError(f"bad message type name {type_name!r}")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def step_stamp(k: int, dt_ns: int) -> Time:
    """Header stamp of world step k: ROS time = k * dt (scenario time - t_start)."""
    sec, nanosec = split_ns(k * dt_ns)
    return Time(sec=sec, nanosec=nanosec)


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
              usage: str | None = None,
              failures: tuple[type[BaseException], ...] = ()) -> int:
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
        failures: exceptions that are an internal error the message explains (e.g. a world
            builder's bug): one line on stderr, exit 1.
        cleanup: ``cleanup(nodes)`` before the nodes are destroyed (e.g. close a bag); an exit
            code it returns replaces the body's (e.g. the bag could not be finished).
        interrupted: exit code after Ctrl-C / SIGTERM.
        doc, usage: what ``--help`` prints (:func:`wants_help`).
    """
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    if wants_help(argv, name, doc, usage):
        return 0
    skip_message_generator()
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
    except failures as err:
        print(f"{name}: {err}", file=sys.stderr)
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        code = interrupted
    finally:
        if cleanup is not None:
            code = cleanup(nodes) or code
        for node in nodes:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return interrupted if shutdown.requested() and code != 2 else code


GENERATOR_MODULE = "rosidl_generator_py.generate_py_impl"


def skip_message_generator() -> None:
    """Keep a node process from loading ROS's Python message generator. Loading any message's
    type support imports ``rosidl_generator_py``, whose ``__init__`` also imports the code
    generator (empy, lark, the IDL parser: ~0.1 s CPU per process; ~0.25 s where bytecode is
    not written, PYTHONDONTWRITEBYTECODE: the venv's ``bin/em.py``, which shadows empy's module
    in a script's path, is then compiled each time) and skips it, as the package itself
    provides, when that import fails. A node only loads type support, so the
    generator's import is made to fail (``None`` in ``sys.modules``); a process that already
    imported it is left as it is."""
    import sys
    if "rosidl_generator_py" not in sys.modules:
        sys.modules.setdefault(GENERATOR_MODULE, None)


def settle_garbage_collector() -> None:
    """Collect once and freeze what start-up made (imports, nodes, the scenario's tables) into
    the collector's permanent generation: a full collection during the run then walks only what
    the run itself keeps. Unfrozen, the world's first full collections came in the run's first
    second (3 of 134-150 ms on a loaded host), each a burst of missed commands."""
    import gc
    gc.collect()
    gc.freeze()

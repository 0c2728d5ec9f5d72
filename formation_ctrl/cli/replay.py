"""``formation-replay BAG``: republish a bag's topics with the recorded timing (vehicle side: no
simulator needed).

Every topic (or ``--topics``) is published as raw CDR through rclpy, with the message
class named by the recorded type (``msg_defs`` types from the generated ``msg_defs.msg``), at
the recorded log-time spacing divided by ``--rate``. ``/clock`` is republished as recorded; a bag
without ``/clock`` gets one synthesised from the log times (so ``use_sim_time`` consumers work).
One-off topics (``/formation/run_info``, ``/formation/summary``) are latched. Ctrl-C stops
cleanly. DDS stays on loopback (:func:`formation_ctrl.rosenv.apply_defaults`).

The installed ``formation-replay`` command is :mod:`sim_world.cli.replay`: this replay, plus
``--rerun`` (the followers' controllers re-run offline against the bag, which needs the
simulator); ``python -m formation_ctrl.cli.replay`` is the replay alone.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any, Callable, Sequence

from formation_ctrl import bag as bagmod
from formation_ctrl.topics import CLOCK_TOPIC, RUN_INFO_TOPIC, SUMMARY_TOPIC

LATCHED_TOPICS = (RUN_INFO_TOPIC, SUMMARY_TOPIC)


def replay_plan(bag: bagmod.BagData, topics: Sequence[str] | None = None, clock: bool = True
                ) -> tuple[list[tuple[int, str, bytes]], dict[str, str], list[str]]:
    """Messages to publish ``(log_ns, topic, raw)`` by log time, their types, and warnings.

    ``/clock`` of the bag is always included when ``clock`` (also with a ``topics`` filter).
    Topics with a non-CDR encoding or no schema are left out (warning).
    """
    warnings = []
    wanted = list(bag.topics) if not topics else list(topics)
    if clock and CLOCK_TOPIC in bag.topics and CLOCK_TOPIC not in wanted:
        wanted.append(CLOCK_TOPIC)
    if not clock and CLOCK_TOPIC in wanted:
        wanted.remove(CLOCK_TOPIC)
    for t in wanted:
        if t not in bag.topics:
            warnings.append(f"topic {t} is not in the bag")
    types = {}
    for t in wanted:
        info = bag.topics.get(t)
        if info is None:
            continue
        if info.encoding != "cdr":
            warnings.append(f"{t}: message encoding {info.encoding!r} is not cdr; not replayed")
        elif not info.msgtype:
            warnings.append(f"{t}: no message type recorded; not replayed")
        else:
            types[t] = info.msgtype
    return bag.messages(types), types, warnings


class Replayer:
    """Publishes a replay plan with recorded timing on an rclpy node (created by the caller)."""

    def __init__(self, node: Any, plan: list[tuple[int, str, bytes]], types: dict[str, str],
                 rate: float = 1.0, loop: bool = False,
                 log: Callable[[str], None] = print, clock: bool = True) -> None:
        if rate <= 0:
            raise ValueError("rate must be > 0")
        self.node, self.plan, self.rate, self.loop = node, plan, rate, loop
        self.stop_event = threading.Event()
        self.published = 0
        # the project's own QoS (docs/qos.md): data reliable and volatile (matches every
        # volatile reader, reliable or best effort; the replay waits for its subscribers before
        # it starts), the one-off topics latched
        from formation_ctrl.ros.node import message_class
        from formation_ctrl.ros.qos import DATA_QOS as data_qos
        from formation_ctrl.ros.qos import LATCHED_QOS as latched
        self.pubs = {}
        for topic, msgtype in types.items():
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError) as err:
                log(f"warning: {topic}: message type {msgtype} not available in this "
                    f"environment ({err}); not replayed")
                continue
            self.pubs[topic] = node.create_publisher(
                cls, topic, latched if topic in LATCHED_TOPICS else data_qos)
        self.synth_clock = clock and CLOCK_TOPIC not in types
        if self.synth_clock:
            from rosgraph_msgs.msg import Clock
            self.clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, data_qos)

    def wait_for_delivery(self, timeout_s: float) -> bool:
        """Wait (bounded) until every subscriber acknowledged every sample, so the last ones
        are not lost when the process exits right after publishing them."""
        from rclpy.duration import Duration
        pubs = list(self.pubs.values()) + ([self.clock_pub] if self.synth_clock else [])
        return all(p.wait_for_all_acked(Duration(seconds=timeout_s)) for p in pubs)

    def wait_for_subscribers(self, timeout_s: float, spin: Callable[[float], None]) -> bool:
        """Wait until every publisher has matched a subscription (or ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        pubs = list(self.pubs.values()) + ([self.clock_pub] if self.synth_clock else [])
        while time.monotonic() < deadline and not self.stop_event.is_set():
            if all(p.get_subscription_count() > 0 for p in pubs):
                # the subscriber side may finish its half of discovery a moment later: a
                # volatile reader would miss the first samples, so give it a short grace
                spin(0.3)
                return True
            spin(0.05)
        return False

    def run_once(self) -> bool:
        """Publish the plan once; False if stopped early."""
        if not self.plan:
            return True
        first = self.plan[0][0]
        start = time.monotonic()
        last_clock = None
        for log_ns, topic, raw in self.plan:
            due = start + (log_ns - first) * 1e-9 / self.rate
            delay = due - time.monotonic()
            if delay > 0 and self.stop_event.wait(delay):
                return False
            if self.stop_event.is_set():
                return False
            pub = self.pubs.get(topic)
            if pub is None:
                continue
            if self.synth_clock and log_ns != last_clock:
                self.clock_pub.publish(bagmod.encode_clock(log_ns))
                last_clock = log_ns
            pub.publish(raw)
            self.published += 1
        return True

    def run(self) -> None:
        """Publish the plan (repeatedly with ``loop``) until done or :meth:`stop`."""
        while self.run_once() and self.loop and not self.stop_event.is_set():
            pass

    def stop(self) -> None:
        """Ask :meth:`run` to return at the next message."""
        self.stop_event.set()


def build_parser(description: str = "Republish a bag's topics with the recorded timing and "
                                    "/clock (rclpy, loopback-only DDS).",
                 epilog: str = "") -> argparse.ArgumentParser:
    """The argument parser of the replay (``description``, ``epilog``: of the command that
    adds its own options)."""
    p = argparse.ArgumentParser(
        prog="formation-replay", description=description,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  formation-replay bags/v_shape --rate 2 --loop\n"
               "  formation-replay run.mcap --topics /leader/pose /clock\n" + epilog)
    p.add_argument("bag", help="rosbag2 directory or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--no-clock", action="store_true",
                   help="do not publish /clock (by default the bag's /clock is replayed, also "
                        "with --topics, or one is synthesised from the log times)")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                   help="before publishing, wait up to S seconds until every topic has a "
                        "subscriber (default 0: start at once)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 2 error)."""
    return replay(build_parser().parse_args(argv))


def replay(args: argparse.Namespace) -> int:
    """Republish the bag of ``args`` (the options of :func:`build_parser`); the exit code."""
    if args.rate <= 0:
        print("formation-replay: error: --rate must be > 0", file=sys.stderr)
        return 2
    try:
        bag = bagmod.read_bag(args.bag, topics=[*args.topics, CLOCK_TOPIC] if args.topics else None)
    except bagmod.BagError as err:
        print(f"formation-replay: error: {err}", file=sys.stderr)
        return 2
    for p in bag.problems:
        print(f"warning: {p}", file=sys.stderr)
    plan, types, warnings = replay_plan(bag, args.topics, clock=not args.no_clock)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    if not plan:
        print("formation-replay: error: nothing to replay", file=sys.stderr)
        return 2

    from formation_ctrl import rosenv
    rosenv.apply_defaults()
    import rclpy

    from formation_ctrl import shutdown
    from formation_ctrl.ros import node as rc

    def build(nodes: list) -> None:
        nodes.append(rclpy.create_node("formation_replay"))

    def body(nodes: list) -> int:
        replayer = Replayer(nodes[0], plan, types, rate=args.rate, loop=args.loop,
                            log=lambda s: print(s, file=sys.stderr), clock=not args.no_clock)

        def idle(dt: float) -> None:
            if shutdown.requested():
                replayer.stop()
            else:
                time.sleep(dt)   # discovery runs in DDS's threads: nothing to spin

        try:
            if args.wait_for_subscribers > 0:
                print(f"waiting up to {args.wait_for_subscribers:g} s for a subscriber on every "
                      "topic", flush=True)
                with shutdown.polled():     # not inside rclpy: a stop ends the wait
                    replayer.wait_for_subscribers(args.wait_for_subscribers, idle)
            span = (plan[-1][0] - plan[0][0]) * 1e-9
            print(f"replaying {len(plan)} messages on {len(replayer.pubs)} topics, {span:.2f} s "
                  f"of log time at rate {args.rate:g}{' (looping)' if args.loop else ''}",
                  flush=True)
            replayer.run()
            replayer.wait_for_delivery(5.0)
        except KeyboardInterrupt:
            print(f"interrupted after {replayer.published} messages", file=sys.stderr)
            raise
        print(f"published {replayer.published} messages")
        return 0

    # Ctrl-C / SIGTERM through the project's one stop path (run_nodes: rclpy's own handlers,
    # which invalidate the context under a publish in flight, are not installed): the replay
    # stops between two messages, the node is destroyed, exit 0 as `ros2 bag play` does.
    return rc.run_nodes([sys.argv[0]], "formation-replay", build, body, interrupted=0)


if __name__ == "__main__":
    sys.exit(main())

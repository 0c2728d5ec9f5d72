"""Recorder node: writes every listed topic, as raw CDR, into a rosbag2 bag (MCAP storage).

Generic: it subscribes to each ``topic|package/msg/Type`` of its ``topics`` parameter without
deserializing (``raw=True``) and hands the bytes to :class:`formation_ctrl.bag.BagRecorder`
(rosbags writer), so any topic can be added. Subscriptions are reliable and volatile (data
topics; they match every reliable publisher) or transient local (the latched one-off topics run
info and summary): see docs/qos.md.

Readiness and flow control: once every topic has a publisher, it publishes on
``/formation/recorder_progress`` (latched) the newest ``/clock`` step it has written; the world
waits for the first value (and for its writers to match the recorder's readers) before step 0,
so every sample of the run is recorded, and a lockstep world never runs more than a window
ahead of it (within the writers' send buffer, ``formation_ctrl.ros.qos.DATA_DEPTH``).

It stops by itself after ``/formation/summary`` arrived and every topic of ``step_topics`` (those
that carry one message per step: every topic but the latched ones and the markers by default)
holds ``n_steps`` messages, then ``settle_time`` s without a message (for the topics not counted,
e.g. real-time commands); or after ``idle_timeout`` s without a message once the summary arrived.
SIGINT / SIGTERM only request the stop (:func:`formation_ctrl.ros.node.run_nodes`): the
loop ends, the bag is finished (metadata.yaml, MCAP footer) and exit 0; further signals are
ignored, so nothing interrupts closing. The writer flushes at least every ``flush_period`` s, so
a SIGKILL loses at most that.

A bag that cannot be written (disk full, file-size limit) stops the recording: one error line
(``bag write failed: ...``, naming the bag), the bag closed as far as it was flushed, exit 1
(formation-run then stops the run and says how far the bag holds it).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from formation_ctrl import rosenv

rosenv.apply_defaults()

from rclpy.node import Node
from std_msgs.msg import UInt64

from formation_ctrl import ros as rc
from formation_ctrl.bag import WRITE_FAILED, BagRecorder, BagWriteError
from formation_ctrl.topics import MARKERS_TOPIC

ONE_OFF_TOPICS = (rc.RUN_INFO_TOPIC, rc.SUMMARY_TOPIC)   # latched (rc.LATCHED_QOS)
EXIT_WRITE_FAILED = 1


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__(rc.RECORDER_NODE)
        p = lambda *a: rc.declare(self, *a)  # noqa: E731
        bag = p("bag_path", "", "bag directory to create (must not exist)")
        entries = p("topics", [""], "topics to record, each 'topic|package/msg/Type'")
        self.n_steps = p("n_steps", 0, "messages expected per per-step topic (0 = unknown)")
        step_topics = p("step_topics", [""], "topics with one message per step (default: all "
                                             "but the latched ones and the markers)")
        self.settle_time = p("settle_time", 0.0, "once every step topic is complete, stop after "
                                                 "this long without a message (s)")
        self.idle_timeout = p("idle_timeout", 3.0, "stop this long after the last message (s) "
                                                   "once the summary arrived")
        flush = p("flush_period", 0.5, "flush the bag at least this often (s)")
        self.topics = dict(e.split("|", 1) for e in entries if e)
        if not bag or not self.topics:
            raise ValueError("parameters 'bag_path' and 'topics' are required")
        self.writer = BagRecorder(Path(bag), self.topics, flush_period_s=flush)
        self.counts = {t: 0 for t in self.topics}
        self.step_topics = [t for t in step_topics if t] or [
            t for t in self.topics if t not in ONE_OFF_TOPICS and t != MARKERS_TOPIC]
        unknown = set(self.step_topics) - set(self.topics)
        if unknown:
            raise ValueError(f"step_topics not recorded: {sorted(unknown)}")
        self.clock_steps = 0
        self.last_message = time.monotonic()
        self.summary_seen = False
        self.write_failed = False
        self.ready = False
        self.progress_pub = self.create_publisher(UInt64, rc.RECORDER_PROGRESS_TOPIC,
                                                  rc.LATCHED_QOS)
        self.subs = [self.create_subscription(rc.message_class(kind), topic,
                                              lambda raw, t=topic: self._on_message(t, raw),
                                              rc.LATCHED_QOS if topic in ONE_OFF_TOPICS
                                              else rc.DATA_QOS, raw=True)
                     for topic, kind in self.topics.items()]

    def _on_message(self, topic: str, raw: bytes) -> None:
        now = time.time_ns()
        try:
            self.writer.write_raw(topic, now, raw)
        except BagWriteError:
            self._report_write_failure()
            return
        self.counts[topic] += 1
        self.last_message = time.monotonic()
        if topic == rc.CLOCK_TOPIC:
            self.clock_steps += 1
            if self.clock_steps % 50 == 0:
                self.progress_pub.publish(UInt64(data=self.clock_steps - 1))
        elif topic == rc.SUMMARY_TOPIC:
            self.summary_seen = True

    def check_ready(self) -> None:
        if not self.ready and all(s.get_publisher_count() >= 1 for s in self.subs):
            self.ready = True
            self.progress_pub.publish(UInt64(data=0))
            self.get_logger().info(f"recording {len(self.topics)} topics")

    def _report_write_failure(self) -> None:
        if not self.write_failed:
            self.write_failed = True
            self.get_logger().error(f"{WRITE_FAILED}{self.writer.failure}; recording stopped at "
                                    f"/clock step {self.clock_steps}")

    def finished(self) -> bool:
        if self.writer.failure is not None:          # found by a write or the flush thread
            self._report_write_failure()
            return True
        if not self.summary_seen:
            return False
        quiet = time.monotonic() - self.last_message
        complete = self.n_steps > 0 and all(self.counts[t] >= self.n_steps
                                            for t in self.step_topics)
        return (complete and quiet >= self.settle_time) or quiet > self.idle_timeout


def main(argv: list[str] | None = None) -> int:
    def body(nodes: list) -> int:
        node = nodes[0]
        rc.NodeLoop(nodes, node.subs).spin(until=node.finished, after=node.check_ready)
        return EXIT_WRITE_FAILED if node.write_failed else 0

    def close_bag(nodes: list) -> int | None:
        if nodes:
            try:
                nodes[0].writer.close()
            except BagWriteError:            # the last chunk, the summary or metadata.yaml
                nodes[0]._report_write_failure()
                return EXIT_WRITE_FAILED
        return None

    return rc.run_nodes(argv, "recorder", lambda nodes: nodes.append(RecorderNode()), body,
                        (ValueError, OSError), cleanup=close_bag, doc=__doc__)


if __name__ == "__main__":
    sys.exit(main())

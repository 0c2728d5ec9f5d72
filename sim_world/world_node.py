"""The simulated-world node: integrates every vehicle of a scenario and publishes their poses.

Publishes, per world vehicle, ``/<v>/pose`` (PoseStamped, map) and ``/<v>/odom`` (Odometry, ground
truth for evaluation only), ``/clock`` and, once, ``/formation/run_info`` (the scenario and every
follower's parameters, latched). Subscribes each follower's command (``/<f>/cmd_vel``
TwistStamped in the body frame, or ``cmd_drive`` / ``cmd_wrench`` for cars and fully actuated
bodies, see :mod:`formation_ctrl.commands`; stamp = the pose stamp the command answers).
The per-step messages (poses, odometry, /clock, commands) cross as serialized CDR
(:mod:`formation_ctrl.bag.codec`): published raw, taken raw and decoded with numpy.
Each step is sampled and advanced by :class:`sim_world.stepping.WorldStepper`, the same step
the offline simulator uses.

Time modes:
  * ``lockstep`` (default): publish step k, wait until every follower's command for step k has
    arrived (at most ``command_timeout`` s; a missing command is counted and the last one held),
    then integrate. The result does not depend on machine load.
  * ``realtime``: a wall-clock timer steps the world at the scenario rate with the newest commands.
    The system time of step 0 goes out on ``/formation/time_origin`` (latched, repeated every
    second): followers use it to compensate link delays
    (:class:`formation_ctrl.runtime.prediction.LinkClock`).

Run isolation: a run's nodes share nothing but their ROS domain, and the stamps of two runs of
one scenario are the same, so nothing in a message tells two runs apart. The world therefore
steps only while it is alone: no node but itself publishes ``/clock``, ``/formation/run_info``
or a world vehicle's pose, and one node each virtual leader's pose (another world or a bag
replay would). Before step 0 it waits for that (a killed node's endpoints linger until their
lease ends) and gives up at ``start_timeout``; during the run it checks once a second and stops
at once, with the reason as ``aborted`` in the summary (exit 1). formation-run also gives each
run a domain of its own (:func:`formation_ctrl.rosenv.claim_domain`), and formation-eval lists a
bag with two run ids or a /clock that goes back.

In both modes the world measures the pose->command latency of every command (wall clock, from
publishing the pose to receiving the answer) and reports it in ``/formation/summary``.
"""

from __future__ import annotations

import math
import sys
import time

from formation_ctrl import rosenv

rosenv.apply_defaults()

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String, UInt64

from formation_ctrl import ros as rc
from formation_ctrl.bag import dump_yaml, encode_clock, encode_odometry, encode_pose_stamped, run_info_dict
from formation_ctrl.bag.codec import decode_command
from formation_ctrl.commands import command_kind
from sim_world.scenario import ScenarioError, WorldBuilderError, build_setup
from sim_world.stepping import CommandTimeout, WorldStepper

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2


START_LEAD = 0.5   # s, real time: the time origin is announced this long before step 0
MISS_WINDOW = 10.0  # s per entry of the summary's misses_per_window (from 1 s on: start-up)


class WorldNode(Node):
    """Owns the ROS-free world of one scenario and drives it over DDS."""

    def __init__(self) -> None:
        super().__init__("world")
        p = lambda *a: rc.declare(self, *a)  # noqa: E731
        scenario = p("scenario", "v_shape", "scenario name or path to a scenario YAML file")
        preset = p("preset", "", "controller preset ('' = the scenario's default)")
        self.mode = p("mode", "lockstep", "time mode: lockstep or realtime")
        self.command_timeout = p("command_timeout", 2.0, "lockstep: max wait for a step's commands (s, wall)")
        self.start_timeout = p("start_timeout", 60.0,
                               "max wait for followers and recorder to appear (s, wall)")
        self.wait_for_recorder = p("wait_for_recorder", False,
                                   "wait for the recorder before step 0 and throttle to it")
        self.recorder_window = p("recorder_window", 400, "lockstep: max steps the recorder may lag behind")
        self.run_id = p("run_id", "", "run identifier recorded in run_info")
        groups = p("follower_groups", [""], "followers stepping one batched controller, one "
                                            "'f1,f2' entry per process (recorded in run_info, so "
                                            "a re-run batches them the same way)")
        self.follower_groups = [g.split(",") for g in groups if g]
        t_end = p("t_end", math.nan, "override the scenario's end time (s); NaN = keep")
        self.qos_reliability = p("qos_reliability", rc.DEFAULT_RELIABILITY,
                                 "command subscriptions (volatile): best_effort (matches every "
                                 "publisher) or reliable (lockstep)")
        self.progress = p("progress", False, "print 'progress k n' lines on stdout (for formation-run)")
        if self.qos_reliability not in rc.QOS_RELIABILITY:
            raise ScenarioError(f"parameter 'qos_reliability': {self.qos_reliability!r} is not "
                                f"one of {', '.join(rc.QOS_RELIABILITY)}")
        if self.mode not in ("lockstep", "realtime"):
            raise ScenarioError(f"parameter 'mode': {self.mode!r} is not one of lockstep, realtime")
        overrides = {} if math.isnan(t_end) else {"t_end": float(t_end)}
        self.setup = build_setup(scenario, preset or None, overrides)
        self.stepper = WorldStepper(self.setup, sensing=None)
        self.dt_ns = self.stepper.dt_ns
        self._make_interfaces()
        self.misses = {f: 0 for f in self.setup.follower_names}
        lost_steps = int(rc.declare(self, "lost_after_steps", 3, "consecutive missed steps after "
                                       "which a follower is reported lost (lockstep: and no "
                                       "longer waited for, until it answers again)"))
        lost_time = float(rc.declare(self, "lost_after_time", 0.75, "real time: a follower is "
                                        "reported lost after this long without commands (s); "
                                        "a pause of up to 0.5 s is held"))
        self.lost_after = (lost_steps if self.mode == "lockstep"
                           else max(lost_steps, round(lost_time / self.setup.dt)))
        self.lost: dict[str, list[list[int]]] = {}   # follower -> [[lost at step, back at step]]
        self._consecutive = {f: 0 for f in self.setup.follower_names}
        self._heard: dict[str, int] = {}             # follower -> newest answered stamp seen
        # A vehicle without new commands does what a real one's failsafe does
        # (sim_world.stepping.CommandTimeout): it holds the last one briefly, then stops
        # turning, and once its follower is lost it brakes to a stop.
        hold = float(rc.declare(self, "command_hold", 0.1, "a vehicle holds its last command "
                                "this long (s), then stops turning until it is lost"))
        decel = float(rc.declare(self, "failsafe_deceleration", 3.0,
                                 "braking of a lost follower's vehicle (m/s^2)"))
        self.failsafe = {f: CommandTimeout(self.command.name, self.setup.dt, hold,
                                           self.lost_after * self.setup.dt, decel)
                         for f in self.setup.follower_names}
        self.latency = LatencyHistogram()
        self.window_steps = max(1, round(MISS_WINDOW / self.setup.dt))
        self.window_skip = round(1.0 / self.setup.dt)     # the first second: start-up
        self.window_misses = {f: [] for f in self.setup.follower_names}   # misses per window
        self.recorder_progress = -1
        self.aborted = ""              # why the run stopped early (another run in the domain)
        self.steps_made = 0            # steps published so far (all n_steps unless stopped)
        self._next_check = 0.0
        self._warned: dict[str, float] = {}          # warning key -> steady time it is due again

    def _make_interfaces(self) -> None:
        s = self.setup
        self.clock_pub = self.create_publisher(Clock, rc.CLOCK_TOPIC, rc.DATA_QOS)
        self.pose_pubs = [self.create_publisher(PoseStamped, rc.pose_topic(v), rc.DATA_QOS)
                          for v in s.world_vehicles]
        self.odom_pubs = [self.create_publisher(Odometry, rc.odom_topic(v), rc.DATA_QOS)
                          for v in s.world_vehicles]
        self.odom_children = [f"{v}/base_link" for v in s.world_vehicles]
        self.info_pub = self.create_publisher(String, rc.RUN_INFO_TOPIC, rc.LATCHED_QOS)
        self.summary_pub = self.create_publisher(String, rc.SUMMARY_TOPIC, rc.LATCHED_QOS)
        self.origin_pub = self.create_publisher(Time, rc.TIME_ORIGIN_TOPIC, rc.LATCHED_QOS)
        self.commands = np.zeros((len(s.follower_names), 6))
        self.answered: dict[int, int] = {}        # follower index -> newest answered stamp (ns)
        self.sent_wall: dict[int, float] = {}     # stamp (ns) -> wall time the poses were sent
        self.command = command_kind(s.command_kind)
        cmd_type = rc.message_class(self.command.type_name)
        self.cmd_type = cmd_type
        self.cmd_subs = [self.create_subscription(
            cmd_type, self.command.topic(f), lambda m, i=i: self._on_command(i, m),
            rc.control_qos(self.qos_reliability), raw=True)
            for i, f in enumerate(s.follower_names)]
        self.neighbor_pubs = []
        if self.stepper.sensing:
            from msg_defs.msg import Neighbors
            self.neighbor_pubs = [self.create_publisher(Neighbors, rc.neighbors_topic(f), rc.DATA_QOS)
                                  for f in s.follower_names]
        self.data_pubs = ([self.clock_pub, *self.pose_pubs, *self.odom_pubs]
                          + self.neighbor_pubs)
        self.progress_sub = self.create_subscription(
            UInt64, rc.RECORDER_PROGRESS_TOPIC, self._on_recorder_progress, rc.LATCHED_QOS)
        self.ready: set[str] = set()
        self.ready_sub = self.create_subscription(
            String, rc.READY_TOPIC, lambda m: self.ready.add(m.data), rc.READY_QOS)

    # --- callbacks -------------------------------------------------------------------------
    def _read_command(self, raw: bytes) -> tuple[int, np.ndarray]:
        """Stamp (ns) and ``(6,)`` command of a serialized command message (taken raw)."""
        return rc.from_raw(raw, lambda r: decode_command(self.command.name, r), self.cmd_type,
                           lambda m: (rc.stamp_ns(m.header.stamp), self.command.read(m)))

    def _on_command(self, i: int, raw: bytes) -> None:
        ns, cmd = self._read_command(raw)
        if not np.all(np.isfinite(cmd)):
            if self._warning_due("non-finite"):
                self.get_logger().warn(f"non-finite command from {self.setup.follower_names[i]} "
                                       "ignored")
            return
        if ns < self.answered.get(i, -1):
            return  # an older answer arriving late: the newer one is already in force
        sent = self.sent_wall.get(ns)
        if sent is not None and ns != self.answered.get(i):
            self.latency.add(time.monotonic() - sent)
        self.answered[i] = ns
        self.commands[i] = cmd

    def _warning_due(self, key: str) -> bool:
        """At most one warning per ``key`` a second (steady clock). Throttled here: rclpy's
        own throttle looks up the caller's frame and file on every call, a tenth of the world's
        step while commands are late."""
        now = time.monotonic()
        if now < self._warned.get(key, -math.inf):
            return False
        self._warned[key] = now + 1.0
        return True

    def _on_recorder_progress(self, msg: UInt64) -> None:
        self.recorder_progress = int(msg.data)

    # --- run -------------------------------------------------------------------------------
    def run_info(self) -> dict:
        """The ``/formation/run_info`` record (the same layout offline bags carry)."""
        return run_info_dict(self.setup, mode=self.mode, run_id=self.run_id,
                             preset=self.setup.preset or "",
                             follower_groups=self.follower_groups)

    def intruder(self) -> str:
        """'' if no other node publishes the world's own topics, else which topic and nodes."""
        own = [rc.CLOCK_TOPIC, rc.RUN_INFO_TOPIC, *(p.topic_name for p in self.pose_pubs),
               *(rc.pose_topic(r) for r in self.setup.reference_names
                 if r not in self.setup.world_vehicles)]   # virtual leaders: one node
        for topic in own:
            infos = self.get_publishers_info_by_topic(topic)
            if len(infos) > 1:
                nodes = ", ".join(f"{e.node_namespace.rstrip('/')}/{e.node_name}" for e in infos)
                return (f"another run is in this ROS domain: {topic} has {len(infos)} "
                        f"publishers ({nodes})")
        return ""

    def _intruded(self) -> bool:
        """Once a second (wall): stop the run if another run has joined the domain."""
        now = time.monotonic()
        if now < self._next_check:
            return False
        self._next_check = now + 1.0
        self.aborted = self.intruder()
        if self.aborted:
            self.get_logger().error(f"{self.aborted}; run stopped (its data would mix into ours)")
        return bool(self.aborted)

    def wait_for_peers(self, loop: rc.NodeLoop) -> bool:
        """Wait until every follower listens to its pose and publishes commands (and the recorder)."""
        s = self.setup
        deadline = time.monotonic() + self.start_timeout
        own = {v: i for i, v in enumerate(s.world_vehicles)}
        while time.monotonic() < deadline:
            followers_ok = all(self.cmd_subs[i].get_publisher_count() >= 1
                               and self.pose_pubs[own[f]].get_subscription_count() >= 1
                               for i, f in enumerate(s.follower_names))
            # a reference is heard by every follower process (a batched process subscribes
            # once for its members: each follower's readiness and writers_matched below say
            # every reader of the graph has matched)
            followers_ok &= all(self.pose_pubs[own[r]].get_subscription_count() >= 1
                                for r in s.reference_names if r in own)
            recorder_ok = not self.wait_for_recorder or self.recorder_progress >= 0
            # data is volatile: every reader must have matched before step 0 (the recorder
            # records every data topic of the world); every follower says its own endpoints
            # matched (its link works both ways)
            recorder_ok = recorder_ok and rc.writers_matched(
                self, self.data_pubs, expected=int(self.wait_for_recorder))
            followers_ok &= self.ready >= set(s.follower_names)
            references_ok = all(self.count_publishers(rc.pose_topic(r)) >= 1
                                for r in s.reference_names if r not in own)
            if followers_ok and recorder_ok and references_ok and not self.intruder():
                return True
            loop.spin(timeout=0.05)      # the graph queries above are polled at <= 20 Hz
        missing = [f for i, f in enumerate(s.follower_names)
                   if self.cmd_subs[i].get_publisher_count() < 1
                   or f not in self.ready]
        self.get_logger().error(f"start timeout after {self.start_timeout} s: followers not "
                                f"connected: {missing or 'none'}; recorder ready: "
                                f"{self.recorder_progress >= 0}; {self.intruder() or 'alone'}")
        return False

    def publish_step(self, k: int) -> None:
        """Poses of step k first (followers wait for them), then odometry and /clock; serialized
        here (fixed-layout CDR, :mod:`formation_ctrl.bag.codec`), published raw."""
        sample = self.stepper.sample(k)
        ns = sample.stamp_ns                     # k * dt_ns: the header stamp of step k
        self.sent_wall[ns] = time.monotonic()
        self.steps_made = k + 1
        for pose_pub, pose in zip(self.pose_pubs, sample.published):
            pose_pub.publish(encode_pose_stamped(pose, ns, rc.MAP_FRAME))
        if sample.neighbors is not None:
            self.publish_neighbors(rc.step_stamp(k, self.dt_ns), sample.neighbors)
        for child, odom_pub, pose, twist in zip(self.odom_children, self.odom_pubs,
                                                sample.poses, sample.twists):
            odom_pub.publish(encode_odometry(pose, twist, ns, rc.MAP_FRAME, child))
        self.clock_pub.publish(encode_clock(ns))

    def publish_neighbors(self, stamp, detections: list) -> None:
        """Each follower's range-sensor view (body frame, ``(m, 3)`` m) of this step."""
        from geometry_msgs.msg import Point

        from msg_defs.msg import Neighbors
        for f, pub, seen in zip(self.setup.follower_names, self.neighbor_pubs, detections):
            msg = Neighbors()
            msg.header.stamp, msg.header.frame_id = stamp, f"{f}/base_link"
            msg.positions = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in seen]
            pub.publish(msg)

    def run_lockstep(self, loop: rc.NodeLoop) -> None:
        n = len(self.setup.follower_names)
        for k in range(self.setup.n_steps):
            if self._intruded():
                break
            self._throttle_to_recorder(loop, k)
            self.publish_step(k)
            target = k * self.dt_ns
            names = self.setup.follower_names
            waited = [i for i in range(n) if not self._is_lost(names[i])]
            answered = lambda: all(self.answered.get(i, -1) >= target for i in waited)  # noqa: E731
            loop.spin(until=answered, timeout=self.command_timeout)
            loop.spin_once(0.0)       # a lost follower that answered again is back
            self._account(k, self._late(target))
            self.stepper.advance(self._applied_commands())
            self.sent_wall.pop(target, None)
            self._report_progress(k)

    def _applied_commands(self) -> np.ndarray:
        """The commands the vehicles execute this step: the latest ones, or what a vehicle
        does without them (:class:`sim_world.stepping.CommandTimeout`)."""
        applied = self.commands.copy()
        for i, f in enumerate(self.setup.follower_names):
            silent = self.lost_after if self._is_lost(f) else self._consecutive[f]
            applied[i] = self.failsafe[f].applied(applied[i], silent)
        return applied

    def _late(self, target: int) -> list[str]:
        """Followers whose newest command answers a stamp before ``target`` (ns)."""
        return [f for i, f in enumerate(self.setup.follower_names)
                if self.answered.get(i, -1) < target]

    def _is_lost(self, follower: str) -> bool:
        return bool(self.lost.get(follower)) and self.lost[follower][-1][1] < 0

    def _account(self, k: int, late: list[str]) -> None:
        """Count the step's missing commands; report followers lost (silent for
        ``lost_after`` steps: no new command at all, late ones count as alive) and back."""
        for i, f in enumerate(self.setup.follower_names):
            newest = self.answered.get(i, -1)
            heard = newest != self._heard.get(f, -1)
            self._heard[f] = newest
            if f in late:
                self.misses[f] += 1
                if k >= self.window_skip:
                    windows = self.window_misses[f]
                    window = (k - self.window_skip) // self.window_steps
                    windows.extend([0] * (window + 1 - len(windows)))
                    windows[window] += 1
            if heard:
                if self._is_lost(f):
                    self.lost[f][-1][1] = k
                    self.get_logger().warn(f"step {k}: follower {f} is back")
                self._consecutive[f] = 0
                continue
            self._consecutive[f] += 1
            if self._consecutive[f] == self.lost_after and not self._is_lost(f):
                self.lost.setdefault(f, []).append([k, -1])
                self.get_logger().error(f"step {k}: follower {f} lost ({self.lost_after} steps "
                                        "without a command); its vehicle brakes to a stop")
        if late and not all(self._is_lost(f) for f in late) and self._warning_due("late"):
            self.get_logger().warn(f"step {k}: no command from {', '.join(late)}; holding the "
                                   "last one")

    def run_realtime(self, loop: rc.NodeLoop) -> None:
        # scheduled start: the time origin goes out START_LEAD before step 0, so followers
        # behind a slow link have it (and compensate) from the first pose on
        start = time.monotonic() + START_LEAD
        origin = time.time_ns() + round((start - time.monotonic()) * 1e9)
        origin_msg = Time(sec=origin // 10**9, nanosec=origin % 10**9)
        self.origin_pub.publish(origin_msg)
        loop.spin(timeout=start - time.monotonic())
        every = max(1, round(1.0 / self.setup.dt))
        n = len(self.setup.follower_names)
        for k in range(self.setup.n_steps):
            if k and k % every == 0:   # latched; again every second (a lossy link may drop it)
                self.origin_pub.publish(origin_msg)
            self.publish_step(k)
            target = k * self.dt_ns
            wake = start + (k + 1) * self.setup.dt
            remaining = wake - time.monotonic()
            if remaining > 0:          # the step's commands, then the once-a-second check
                loop.spin(until=lambda: all(self.answered.get(i, -1) >= target
                                            for i in range(n)), timeout=remaining)
                if self._intruded():   # its graph queries take a millisecond or more: here,
                    break              # after the commands, they delay no pose
                loop.spin(timeout=wake - time.monotonic())
            else:
                loop.spin_once(0.0)   # behind (a stall): take what came, catch up step by step
                if self._intruded():
                    break
            self._account(k, self._late(target))
            self.stepper.advance(self._applied_commands())
            self.sent_wall.pop(target - 50 * self.dt_ns, None)
            self._report_progress(k)

    def _throttle_to_recorder(self, loop: rc.NodeLoop, k: int) -> None:
        if self.wait_for_recorder and k - self.recorder_progress > self.recorder_window:
            loop.spin(until=lambda: k - self.recorder_progress <= self.recorder_window,
                      timeout=self.start_timeout)

    def _report_progress(self, k: int) -> None:
        n = self.setup.n_steps
        if self.progress and ((k + 1) % max(1, n // 100) == 0 or k + 1 == n):
            print(f"progress {k + 1} {n}", flush=True)

    def summary(self, wall: float) -> dict:
        steps = self.steps_made          # of n_steps: fewer when the run stopped early
        return {"run_id": self.run_id, "mode": self.mode, "steps": steps,
                "n_steps": self.setup.n_steps, "wall_time_s": wall,
                "real_time_factor": steps * self.setup.dt / max(wall, 1e-9),
                "misses": self.misses, "lost": self.lost, "latency": self.latency.summary(),
                "miss_window_steps": self.window_steps,
                "misses_per_window": {f: w + [0] * (self._windows(steps) - len(w))
                                      for f, w in self.window_misses.items()},
                **({"aborted": self.aborted} if self.aborted else {})}


    def _windows(self, steps: int) -> int:
        """Windows of ``miss_window_steps`` (the last may be shorter) after the first second."""
        return max(0, -(-(steps - self.window_skip) // self.window_steps))


class LatencyHistogram:
    """Pose->command latencies in fixed bins (0.05 ms up to 2 s, then one overflow bin):
    percentiles to the bin, in memory that does not grow with the run's length."""

    BIN_S, TOP_S = 5e-5, 2.0

    def __init__(self) -> None:
        self.counts = np.zeros(round(self.TOP_S / self.BIN_S) + 1, dtype=np.int64)
        self.max_s = 0.0

    def add(self, latency_s: float) -> None:
        self.counts[min(int(latency_s / self.BIN_S), len(self.counts) - 1)] += 1
        self.max_s = max(self.max_s, latency_s)

    def percentile_ms(self, q: float) -> float:
        """The ``q`` % latency (ms), the upper edge of its bin."""
        cum = np.cumsum(self.counts)
        return float((np.searchsorted(cum, q / 100.0 * cum[-1]) + 1) * self.BIN_S * 1e3)

    def summary(self) -> dict:
        count = int(self.counts.sum())
        if not count:
            return {}
        return {"median_ms": self.percentile_ms(50), "p99_ms": self.percentile_ms(99),
                "max_ms": self.max_s * 1e3, "count": count}


def run(node: WorldNode) -> int:
    """Publish the run info, wait for the peers, run the scenario, publish the summary."""
    loop = rc.NodeLoop([node])   # commands, recorder progress, readiness; parameter services
    node.info_pub.publish(String(data=dump_yaml(node.run_info())))
    if not node.wait_for_peers(loop):
        return EXIT_FAILED
    node.get_logger().info(f"running {node.setup.scenario['name']}: {node.setup.n_steps} "
                           f"steps of {node.setup.dt} s, mode {node.mode}")
    start = time.monotonic()
    (node.run_lockstep if node.mode == "lockstep" else node.run_realtime)(loop)
    summary = node.summary(time.monotonic() - start)
    node.summary_pub.publish(String(data=dump_yaml(summary)))
    node.get_logger().info(f"done: {summary['steps']} steps in {summary['wall_time_s']:.2f} s "
                           f"(x{summary['real_time_factor']:.1f} real time), misses "
                           f"{summary['misses']}")
    deadline = time.monotonic() + 5.0     # let the recorder take the summary before we go
    while (node.summary_pub.get_subscription_count() > 0 and time.monotonic() < deadline
           and not node.summary_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=0.5))):
        loop.spin(timeout=0.05)
    if node.aborted or any(node.lost.values()):   # stopped early, or a follower went silent
        return EXIT_FAILED
    return EXIT_FAILED if any(node.misses.values()) and node.mode == "lockstep" else EXIT_OK


def main(argv: list[str] | None = None) -> int:
    return rc.run_nodes(argv, "world", lambda nodes: nodes.append(WorldNode()),
                        lambda nodes: run(nodes[0]), (ScenarioError,), doc=__doc__,
                        failures=(WorldBuilderError,))


if __name__ == "__main__":
    sys.exit(main())

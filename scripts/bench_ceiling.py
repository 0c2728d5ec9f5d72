#!/usr/bin/env python3
"""The bare rclpy "ceiling" of the lockstep V-shape: the same processes and messages
as ``formation-run v_shape``, computing nothing.

* world: per step publishes 4 ``PoseStamped`` (leader, f1-f3), 4 ``Odometry`` and ``/clock``,
  then waits (lockstep) until each follower answered that step;
* 3 followers: each answers every step (once its own and the leader's pose of the step are in)
  with a ``TwistStamped`` and a 200-byte ``std_msgs/String`` status (one reused message each);
* recorder: subscribed raw to every topic (15), takes and drops the bytes.

QoS as the project (``formation_ctrl.ros.qos.DATA_QOS`` writers, ``control_qos('reliable')`` readers of the
world and followers, the recorder's reliable depth-1000 readers). ``--loop`` picks how every
process waits: ``waitset`` (one persistent rclpy ``WaitSet`` + take), ``events``
(``rclpy.experimental.EventsExecutor``) or ``nodeloop`` (the project's
``formation_ctrl.ros.loop.NodeLoop``). Prints steps/s (world's stepping loop, wall clock) and
CPU per step (ms) of each process kind, measured inside the stepping window. On the 2-core
machine (loaded by other jobs) waitset and events gave the same steps/s within the noise
(median 415 / 420 of 3 interleaved runs each) and waitset the lower CPU per step (world
0.74-0.81 ms against 0.85-0.88): NodeLoop is a persistent wait set; ``--ratio`` of
``bench_dds.py`` compares against ``waitset``.

    .venv/bin/python scripts/bench_ceiling.py [--loop waitset|events|nodeloop|all] [--steps 1000]

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST in a domain held for the
bench (:func:`formation_ctrl.rosenv.claim_domain`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from formation_ctrl import rosenv

LOOPS = ("waitset", "events", "nodeloop")
FOLLOWERS = ("f1", "f2", "f3")
VEHICLES = ("leader", *FOLLOWERS)
READY_TOPIC = "/bench/ready"
STATUS_BYTES = 200
DT_NS = 10_000_000      # 100 Hz, as v_shape


# --- the three loops ------------------------------------------------------------------------
class WaitSetLoop:
    """One persistent rclpy WaitSet over the given subscriptions; takes only what is ready."""

    def __init__(self, node: Any, subs: list[Any]) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        self.entries = {s.handle.pointer: (s.handle, s.msg_type, s.raw, s.callback) for s in subs}
        self.handles = [s.handle for s in subs]
        self.ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)

    def spin_once(self, timeout: float) -> None:
        ws = self.ws
        ws.clear_entities()
        for handle in self.handles:
            ws.add_subscription(handle)
        ws.wait(int(timeout * 1e9))
        for pointer in ws.get_ready_entities("subscription"):
            handle, msg_type, raw, callback = self.entries[pointer]
            while (info := handle.take_message(msg_type, raw)) is not None:
                callback(info[0])


class EventsLoop:
    def __init__(self, node: Any, subs: list[Any]) -> None:
        from rclpy.experimental import EventsExecutor
        self.executor = EventsExecutor(context=node.context)
        self.executor.add_node(node)

    def spin_once(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)


class ProjectLoop:
    def __init__(self, node: Any, subs: list[Any]) -> None:
        from formation_ctrl.ros.loop import NodeLoop
        self.loop = NodeLoop([node], subs)

    def spin_once(self, timeout: float) -> None:
        self.loop.spin_once(timeout)


def make_loop(kind: str, node: Any, subs: list[Any]) -> Any:
    return {"waitset": WaitSetLoop, "events": EventsLoop, "nodeloop": ProjectLoop}[kind](node, subs)


def spin_until(loop: Any, done: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        loop.spin_once(0.1)
    return True


# --- roles ----------------------------------------------------------------------------------
def qos() -> tuple[Any, Any, Any]:
    from formation_ctrl import ros as rc
    from formation_ctrl.ros.qos import DATA_QOS as RECORD_QOS
    return rc.DATA_QOS, rc.control_qos("reliable"), RECORD_QOS


def world(loop_kind: str, steps: int) -> dict:
    import rclpy
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from formation_ctrl import ros as rc
    data, control, _ = qos()
    node = rclpy.create_node("bench_world")
    poses = [node.create_publisher(PoseStamped, f"/{v}/pose", data) for v in VEHICLES]
    odoms = [node.create_publisher(Odometry, f"/{v}/odom", data) for v in VEHICLES]
    clock = node.create_publisher(Clock, "/clock", data)
    answered = [-1] * len(FOLLOWERS)

    def on_cmd(i: int, msg: TwistStamped) -> None:
        answered[i] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    subs = [node.create_subscription(TwistStamped, f"/{f}/cmd_vel",
                                     lambda m, i=i: on_cmd(i, m), control)
            for i, f in enumerate(FOLLOWERS)]
    ready: set[str] = set()
    subs.append(node.create_subscription(String, READY_TOPIC, lambda m: ready.add(m.data),
                                         rc.READY_QOS))
    loop = make_loop(loop_kind, node, subs)
    pubs = [*poses, *odoms, clock]
    if not spin_until(loop, lambda: len(ready) == len(FOLLOWERS) and all(
            p.get_subscription_count() >= 1 + (3 if p is poses[0] else p in poses)
            for p in pubs), 60.0):
        raise SystemExit("world: peers did not connect")
    cpu0, t0 = time.process_time(), time.monotonic()
    for k in range(steps):
        ns = k * DT_NS
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        for v, pub in zip(VEHICLES, poses):
            msg = PoseStamped()
            msg.header.stamp, msg.header.frame_id = stamp, "map"
            msg.pose.position.x = float(k)
            msg.pose.orientation.w = 1.0
            pub.publish(msg)
        for v, pub in zip(VEHICLES, odoms):
            msg = Odometry()
            msg.header.stamp, msg.header.frame_id = stamp, "map"
            msg.child_frame_id = f"{v}/base_link"
            msg.pose.pose.orientation.w = 1.0
            pub.publish(msg)
        clock.publish(Clock(clock=stamp))
        if not spin_until(loop, lambda: min(answered) >= ns, 5.0):
            raise SystemExit(f"world: step {k} not answered")
    wall, cpu = time.monotonic() - t0, time.process_time() - cpu0
    node.destroy_node()
    return {"steps": steps, "wall": wall, "cpu": cpu}


def follower(loop_kind: str, steps: int, name: str) -> dict:
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from std_msgs.msg import String

    from formation_ctrl import ros as rc
    data, control, _ = qos()
    node = rclpy.create_node("bench_follower", namespace=f"/{name}")
    cmd_pub = node.create_publisher(TwistStamped, "cmd_vel", data)
    status_pub = node.create_publisher(String, "status", data)
    cmd, status = TwistStamped(), String(data="s" * STATUS_BYTES)
    cmd.header.frame_id = f"{name}/base_link"
    seen = {"own": None, "leader": None}
    state = {"answered": 0, "cpu0": None}

    def on_pose(who: str, msg: PoseStamped) -> None:
        if state["cpu0"] is None:
            state["cpu0"] = time.process_time()
        seen[who] = msg.header.stamp
        own, lead = seen["own"], seen["leader"]
        if own is not None and lead is not None and own == lead:
            cmd.header.stamp = own
            cmd_pub.publish(cmd)
            status_pub.publish(status)
            seen["own"] = None
            state["answered"] += 1

    subs = [node.create_subscription(PoseStamped, "/leader/pose",
                                     lambda m: on_pose("leader", m), control),
            node.create_subscription(PoseStamped, f"/{name}/pose",
                                     lambda m: on_pose("own", m), control)]
    loop = make_loop(loop_kind, node, subs)
    ready_pub = node.create_publisher(String, READY_TOPIC, rc.LATCHED_QOS)
    if not spin_until(loop, lambda: cmd_pub.get_subscription_count() >= 2
                      and status_pub.get_subscription_count() >= 1, 60.0):
        raise SystemExit(f"{name}: world/recorder not matched")
    ready_pub.publish(String(data=name))
    spin_until(loop, lambda: state["answered"] >= steps, 120.0)
    cpu = time.process_time() - (state["cpu0"] or time.process_time())
    node.destroy_node()
    return {"answered": state["answered"], "cpu": cpu}


def recorder(loop_kind: str, steps: int) -> dict:
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String
    _, _, record = qos()
    node = rclpy.create_node("bench_recorder")
    topics = {"/clock": Clock, **{f"/{v}/pose": PoseStamped for v in VEHICLES},
              **{f"/{v}/odom": Odometry for v in VEHICLES},
              **{f"/{f}/cmd_vel": TwistStamped for f in FOLLOWERS},
              **{f"/{f}/status": String for f in FOLLOWERS}}
    counts = dict.fromkeys(topics, 0)
    state = {"cpu0": None, "last": time.monotonic()}

    def on_raw(topic: str, raw: bytes) -> None:
        if state["cpu0"] is None:
            state["cpu0"] = time.process_time()
        counts[topic] += 1
        state["last"] = time.monotonic()

    subs = [node.create_subscription(kind, topic, lambda raw, t=topic: on_raw(t, raw), record,
                                     raw=True) for topic, kind in topics.items()]
    loop = make_loop(loop_kind, node, subs)
    spin_until(loop, lambda: min(counts.values()) >= steps or (
        state["cpu0"] is not None and time.monotonic() - state["last"] > 3.0), 180.0)
    cpu = time.process_time() - (state["cpu0"] or time.process_time())
    node.destroy_node()
    return {"messages": sum(counts.values()), "cpu": cpu}


def role_main(role: str, loop_kind: str, steps: int, name: str) -> None:
    rosenv.apply_defaults()
    import rclpy
    rclpy.init()
    try:
        out = (world(loop_kind, steps) if role == "world" else recorder(loop_kind, steps)
               if role == "recorder" else follower(loop_kind, steps, name))
    finally:
        rclpy.try_shutdown()
    print(json.dumps({"role": role, **out}), flush=True)


# --- driver ---------------------------------------------------------------------------------
def bench_env(domain_id: int) -> dict[str, str]:
    """Environment of every bench process: loopback only, the held domain."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(domain_id))
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", rosenv.FASTDDS_PROFILES)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    return env


def run_ceiling(loop_kind: str, steps: int, env: dict[str, str]) -> dict:
    """One ceiling run; returns steps/s and CPU ms per step per process kind."""
    script = str(Path(__file__).resolve())
    cmds = ([("recorder", "")] + [("follower", f) for f in FOLLOWERS] + [("world", "")])
    procs = [(role, subprocess.Popen(
        [sys.executable, script, "--role", role, "--name", name, "--loop", loop_kind,
         "--steps", str(steps)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)) for role, name in cmds]
    results: dict[str, list[dict]] = {}
    failed = []
    for role, proc in procs:
        try:
            out, err = proc.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        if proc.returncode != 0 or not lines:
            failed.append(f"{role}: exit {proc.returncode}: {err.strip()[-500:]}")
            continue
        results.setdefault(role, []).append(json.loads(lines[-1]))
    if failed:
        raise RuntimeError("ceiling run failed:\n" + "\n".join(failed))
    w = results["world"][0]
    return {"steps_per_s": w["steps"] / w["wall"],
            "cpu_ms_per_step": {role: 1e3 * statistics.mean(r["cpu"] for r in rs) / steps
                                for role, rs in results.items()}}


def cpu_text(cpu: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in sorted(cpu.items()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loop", default="all", choices=(*LOOPS, "all"))
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=1, help="runs per loop kind (interleaved)")
    parser.add_argument("--role", default="", help=argparse.SUPPRESS)
    parser.add_argument("--name", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role:
        role_main(args.role, args.loop, args.steps, args.name)
        return
    kinds = LOOPS if args.loop == "all" else (args.loop,)
    with rosenv.claim_domain(owner="bench_ceiling") as lock:
        env = bench_env(lock.domain_id)
        for _ in range(args.repeat):
            for kind in kinds:
                r = run_ceiling(kind, args.steps, env)
                print(f"{kind:<9} {r['steps_per_s']:7.1f} steps/s   CPU ms/step: "
                      f"{cpu_text(r['cpu_ms_per_step'])}", flush=True)


if __name__ == "__main__":
    main()

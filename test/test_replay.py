"""formation-replay publishes a bag over DDS (loopback only) with the recorded timing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

# Network rule: loopback-only discovery and a private domain, BEFORE rclpy is imported.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# Domains 200..229 (test/dds_util.py uses 100..199, the project default is 42).
_BASE_DOMAIN = 200
os.environ["ROS_DOMAIN_ID"] = str(_BASE_DOMAIN + os.getpid() % 30)
from formation_ctrl import rosenv

rosenv.apply_defaults()

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from formation_ctrl import bag as bagmod

from support.synthetic import synthetic_run

REPO = Path(__file__).resolve().parents[1]
TALKER = Path("/work/shared/realbags/rosbag2_py_test_resources_mcap_talker_talker.mcap")
_counter = iter(range(1, 1000))


def _domain() -> int:
    """A fresh domain id for one test (per process and test)."""
    return _BASE_DOMAIN + (os.getpid() + 7 * next(_counter)) % 30


class Listener:
    """Subscriptions in their own context/domain, spun in a thread; counts per topic."""

    def __init__(self, domain: int, topics: dict[str, type], want: dict[str, int]) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("replay_listener", context=self.context)
        self.want = want
        self.msgs: dict[str, list] = {t: [] for t in topics}
        self.times: dict[str, list[float]] = {t: [] for t in topics}
        self.done = threading.Event()
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)   # as RViz or ros2 topic echo
        for topic, cls in topics.items():
            self.node.create_subscription(cls, topic, lambda m, t=topic: self._on(t, m), qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on(self, topic: str, msg) -> None:
        self.msgs[topic].append(msg)
        self.times[topic].append(time.monotonic())
        if all(len(self.msgs[t]) >= n for t, n in self.want.items()):
            self.done.set()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:
                break

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        self.thread.join(timeout=5)


def _replay(domain: int, *args: str) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.Popen([sys.executable, "-m", "formation_ctrl.cli.replay", *args],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)

def _replay_into(listener, domain: int, *args: str) -> None:
    """Run formation-replay until it exits and the listener has every expected message."""
    proc = _replay(domain, *args)
    try:
        assert listener.done.wait(timeout=30), {t: len(m) for t, m in listener.msgs.items()}
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()



@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    setup, result = synthetic_run(duration=1.0, dt=0.01, n_followers=1)
    return bagmod.write_offline_bag(setup, result, tmp_path_factory.mktemp("rp") / "small")


def test_replay_publishes_every_message_with_recorded_timing(small_bag):
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock

    from msg_defs.msg import FollowerStatus

    domain = _domain()
    n = 101
    listener = Listener(domain, {"/leader/pose": PoseStamped, "/f1/status": FollowerStatus,
                                 "/clock": Clock}, {"/leader/pose": n, "/f1/status": n,
                                                    "/clock": n})
    _replay_into(listener, domain, str(small_bag), "--rate", "2", "--wait-for-subscribers",
                 "15", "--topics", "/leader/pose", "/f1/status")   # the bag's /clock comes too
    poses = listener.msgs["/leader/pose"]
    stamps = [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in poses]
    assert stamps == [k * 10_000_000 for k in range(n)]
    assert [c.clock.nanosec for c in listener.msgs["/clock"]][:3] == [0, 10_000_000, 20_000_000]
    assert listener.msgs["/f1/status"][-1].vehicle == "f1"
    span = listener.times["/leader/pose"][-1] - listener.times["/leader/pose"][0]
    assert 0.35 < span < 1.0, span            # 1.0 s of log time at rate 2 -> 0.5 s


def test_replay_synthesises_clock_for_bags_without_it():
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    domain = _domain()
    listener = Listener(domain, {"/topic": String, "/clock": Clock}, {"/topic": 10, "/clock": 10})
    _replay_into(listener, domain, str(TALKER), "--rate", "20", "--topics", "/topic",
                 "--wait-for-subscribers", "15")
    assert all(m.data for m in listener.msgs["/topic"])
    clocks = [c.clock.sec * 10**9 + c.clock.nanosec for c in listener.msgs["/clock"]]
    assert clocks == sorted(clocks) and clocks[0] > 10**18   # the recorded (wall) log times


def test_replay_stops_cleanly_on_ctrl_c(small_bag):
    from geometry_msgs.msg import PoseStamped

    domain = _domain()
    listener = Listener(domain, {"/leader/pose": PoseStamped}, {"/leader/pose": 5})
    proc = _replay(domain, str(small_bag), "--loop", "--topics", "/leader/pose", "--no-clock",
                   "--wait-for-subscribers", "15")
    try:
        assert listener.done.wait(timeout=30)
        proc.send_signal(signal.SIGINT)
        proc.send_signal(signal.SIGINT)        # an impatient second Ctrl-C is ignored
        code = proc.wait(timeout=10)
        err = proc.stderr.read()
        assert code == 0, err
        assert "Traceback" not in err
        assert "interrupted after" in err
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()


def test_replay_stops_on_sigterm_while_waiting_for_subscribers(small_bag):
    """Nobody listens: the replay waits for subscribers; SIGTERM ends the wait at once, cleanly."""
    proc = _replay(_domain(), str(small_bag), "--topics", "/leader/pose",
                   "--wait-for-subscribers", "60")
    try:
        assert proc.stdout.readline().startswith("waiting up to 60 s")
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=20)
        err = proc.stderr.read()
        assert code == 0, err
        assert "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()


def test_rerun_cli_reports_identical(tmp_path):
    pytest.importorskip("sim_world.offline")
    from sim_world.cli.replay import main
    from sim_world.offline import run_offline
    from sim_world.scenario import build_setup

    setup = build_setup("v_shape", overrides={"t_end": 1.0})
    bag = bagmod.write_offline_bag(setup, run_offline(setup), tmp_path / "vs")
    assert main([str(bag), "--rerun", "--expect-identical", "--json",
                 str(tmp_path / "cmp.json")]) == 0
    assert main([str(bag), "--rerun", "--preset", "no_nn", "--expect-identical"]) == 1
    assert '"identical": true' in (tmp_path / "cmp.json").read_text()


def test_lockstep_dds_bag_evaluates_and_reruns_bitwise(tmp_path):
    """A bag recorded over DDS by the real nodes (formation-run, lockstep): the evaluation
    recomputes the followers' own slot errors and an unchanged controller re-runs bitwise."""
    pytest.importorskip("sim_world.offline")
    run_cli = Path(sys.executable).parent / "formation-run"
    if not run_cli.exists():
        pytest.skip("formation-run not installed")
    from formation_ctrl.evaluation import evaluate
    from sim_world.rerun import rerun

    domain = _domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(tmp_path / "log"))
    proc = subprocess.run([str(run_cli), "--quiet", "v_shape", "--t-end", "0.5", "--bag-dir",
                           str(tmp_path), "--name", "ls"], env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    bag = tmp_path / "ls"
    ev = evaluate(bag)
    assert ev.report["run"]["mode"] == "lockstep"
    for f, fe in ev.followers.items():
        st = ev.run.status[f]
        idx = np.searchsorted(st.stamp_ns, fe.stamps)
        pe = st.fields["position_error"][idx]
        ok = np.isfinite(pe)
        assert ok.sum() > 50 and np.allclose(fe.geometry["e_norm"][ok], pe[ok], atol=1e-12)
        assert ev.report["followers"][f]["commands"]["missed"] == 0
    res = rerun(bag)
    assert res["input_guard"] and res["identical"], res["followers"]

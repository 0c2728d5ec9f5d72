"""One stop path: SIGINT / SIGTERM, once or twice, end every process cleanly.

- formation-run: a terminal's Ctrl-C is a SIGINT to the whole foreground process group; here the
  run gets its own session and the group is signalled as a terminal does (once, and twice while
  it is stopping), or formation-run alone gets SIGTERM. Exit 130 / 143, a bag that rosbags and
  the mcap library open (metadata.yaml and footer), no traceback in any node log.
- every node executable (world, follower single and batched, virtual_leaders, recorder, markers),
  stopped while it works (the world stepping, the followers commanding): exit 0, no traceback
  (e.g. no ``RCLError: Failed to publish: publisher's context is invalid``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_world.cli.launch_specs import follower_params, params_file_text, record_topics
from sim_world.scenario import build_setup

from dds_util import BIN, RosProbe, private_env


def assert_bag_complete(bag: Path, messages: bool = True) -> None:
    """The bag opens with rosbags (metadata.yaml) and its MCAP file has a summary (footer);
    ``messages``: it holds some."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    from formation_ctrl.bag import typestore
    assert (bag / "metadata.yaml").is_file(), sorted(p.name for p in bag.iterdir())
    with AnyReader([bag], default_typestore=typestore()) as reader:
        assert reader.message_count > 0 or not messages
    mcaps = list(bag.glob("*.mcap"))
    assert mcaps
    for path in mcaps:
        with open(path, "rb") as f:
            assert make_reader(f).get_summary() is not None, path


def wait_for_growth(bag: Path, proc: subprocess.Popen, timeout: float = 40.0) -> None:
    """Until the recorder has flushed data into the bag's MCAP file (the world is stepping)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "formation-run ended before it was signalled"
        sizes = [p.stat().st_size for p in bag.glob("*.mcap")] if bag.is_dir() else []
        if sizes and max(sizes) > 20_000:
            return
        time.sleep(0.05)   # polling the file: the event is the recorder's flush
    pytest.fail("the bag did not grow")


def test_ctrl_c_while_the_nodes_are_still_starting(tmp_path):
    """A signal that reaches a node before it has set up its handlers is held until then."""
    import psutil
    proc = subprocess.Popen([str(BIN / "formation-run"), "v_shape", "--t-end", "20", "--quiet",
                             "--bag-dir", str(tmp_path), "--name", "early"],
                            env=private_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        parent = psutil.Process(proc.pid)
        deadline = time.monotonic() + 30.0
        while not any(c.name() == "world" for c in parent.children()):   # the last one started
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, out + err
    assert len(err.strip().splitlines()) == 1 and "complete" in err, err
    assert_bag_complete(tmp_path / "early", messages=False)
    no_traceback_in_logs(tmp_path / "early")


def no_traceback_in_logs(bag: Path) -> None:
    """No node log has a traceback, and the world was stopped before the end of the run."""
    logs = list((bag / "logs").glob("*.log"))
    assert "done:" not in (bag / "logs" / "world.log").read_text()
    for log in logs:
        assert "Traceback" not in log.read_text(), f"{log.name}:\n{log.read_text()[-3000:]}"


# A single Ctrl-C is the first of ctrl_c_twice: the first signal sets every handler to SIG_IGN
# (formation_ctrl.shutdown), so the second changes nothing but proves it; one case does both.
@pytest.mark.parametrize("signals, whole_group, code", [
    ((signal.SIGINT, signal.SIGINT), True, 130),
    ((signal.SIGTERM,), False, 143),
], ids=["ctrl_c_twice", "sigterm"])
def test_formation_run_stops_with_a_complete_bag(tmp_path, signals, whole_group, code):
    proc = subprocess.Popen([str(BIN / "formation-run"), "v_shape", "--t-end", "20", "--quiet",
                             "--bag-dir", str(tmp_path), "--name", "stopped"],
                            env=private_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    bag = tmp_path / "stopped"
    try:
        wait_for_growth(bag, proc)
        for i, sig in enumerate(signals):
            if i:
                time.sleep(0.2)     # the second Ctrl-C lands while the run is stopping
            if whole_group:
                os.killpg(proc.pid, sig)       # as a terminal does: every process at once
            else:
                proc.send_signal(sig)
        out, err = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == code, out + err
    assert "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and "complete" in err, err
    assert_bag_complete(bag)
    no_traceback_in_logs(bag)


def _start(argv: list[str], env: dict, log: Path) -> subprocess.Popen:
    with open(log, "w") as f:
        return subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=f)


def _params(tmp: Path, name: str, text: str) -> str:
    path = tmp / f"{name}.yaml"
    path.write_text(text)
    return str(path)


def _run_nodes(tmp: Path, env: dict) -> dict[str, subprocess.Popen]:
    """World (v_shape, lockstep), the followers f1, f2 in one batched process, recorder and
    markers: one run without formation-run."""
    setup = build_setup("v_shape")
    ros = ["--ros-args", "--params-file"]
    followers = _params(tmp, "followers", "".join(
        params_file_text(f"/{f}/follower", follower_params(setup, f, "lockstep"))
        for f in setup.follower_names))
    argvs = {
        "world": ["world", *ros, _params(tmp, "world", params_file_text(
            "/world", {"scenario": "v_shape", "t_end": 60.0}))],
        "followers": ["follower", "--vehicles", ",".join(setup.follower_names), "--batched",
                      *ros, followers],
        "recorder": ["recorder", *ros, _params(tmp, "recorder", params_file_text(
            "/recorder", {"bag_path": str(tmp / "bag"), "topics": record_topics(setup)}))],
        "markers": ["markers", *ros, _params(tmp, "markers", params_file_text(
            "/markers", {"references": ["leader"], "followers": list(setup.follower_names)}))],
    }
    return {name: _start([str(BIN / argv[0]), *argv[1:]], env, tmp / f"{name}.err")
            for name, argv in argvs.items()}


def _driven_nodes(tmp: Path, env: dict) -> dict[str, subprocess.Popen]:
    """One follower (s1) and the virtual-leader node, both driven by the test."""
    params = follower_params(build_setup("v_shape"), "f1", "realtime")
    params["delay_compensation"] = False
    ros = ["--ros-args", "--params-file"]
    argvs = {
        "follower": ["follower", "--ros-args", "-r", "__ns:=/s1", "-r", "__node:=follower",
                     "--params-file", _params(tmp, "s1", params_file_text("/s1/follower", params))],
        "virtual_leaders": ["virtual_leaders", *ros, _params(tmp, "vl", params_file_text(
            "/virtual_leaders", {"scenario": "hexagon"}))],
    }
    return {name: _start([str(BIN / argv[0]), *argv[1:]], env, tmp / f"{name}.err")
            for name, argv in argvs.items()}


# SIGTERM and SIGINT reach the same handler (formation_ctrl.shutdown); a single SIGINT is the
# first of sigint_twice (the second lands on SIG_IGN).
@pytest.mark.parametrize("signals", [(signal.SIGTERM,), (signal.SIGINT, signal.SIGINT)],
                         ids=["sigterm", "sigint_twice"])
def test_every_node_stops_cleanly_while_it_works(tmp_path, signals):
    import numpy as np
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import UInt64

    from formation_ctrl import ros as rc
    from formation_ctrl.pose import from_planar
    env_run, env_driven = private_env(), private_env()
    procs = {**_run_nodes(tmp_path, env_run), **_driven_nodes(tmp_path, env_driven)}
    seen: dict[str, int] = {}

    def count(topic: str):
        return lambda _msg: seen.__setitem__(topic, seen.get(topic, 0) + 1)

    try:
        with RosProbe(env_run, "watch_run") as run, RosProbe(env_driven, "drive") as drive:
            for topic in ("/clock", "/f1/cmd_vel"):
                kind = Clock if topic == "/clock" else TwistStamped
                run.node.create_subscription(kind, topic, count(topic), rc.CONTROL_QOS)
            recorded = [0]       # newest /clock step the recorder has written
            run.node.create_subscription(UInt64, rc.RECORDER_PROGRESS_TOPIC,
                                         lambda m: recorded.__setitem__(0, m.data), rc.LATCHED_QOS)
            drive.node.create_subscription(TwistStamped, "/s1/cmd_vel", count("s1"),
                                           rc.CONTROL_QOS)
            drive.node.create_subscription(PoseStamped, "/vl1/pose", count("vl1"),
                                           rc.CONTROL_QOS)
            pubs = {t: drive.node.create_publisher(k, t, rc.DATA_QOS) for t, k in
                    (("/clock", Clock), ("/leader/pose", PoseStamped), ("/s1/pose", PoseStamped))}
            k = 0

            def drive_step() -> None:
                nonlocal k
                k += 1
                stamp = rc.step_stamp(k * 10_000_000, 1)
                pubs["/clock"].publish(Clock(clock=stamp))
                for topic, x in (("/leader/pose", 0.1 * k), ("/s1/pose", 0.1 * k - 10.0)):
                    msg = PoseStamped()
                    msg.header.stamp, msg.header.frame_id = stamp, "map"
                    rc.fill_pose(msg.pose, from_planar(np.array([x, 0.0, 0.0])))
                    pubs[topic].publish(msg)
                run.executor.spin_once(timeout_sec=0.0)
                drive.executor.spin_once(timeout_sec=0.005)

            def working() -> bool:
                drive_step()
                names = {n for n, _ in run.node.get_node_names_and_namespaces()}
                return ("markers" in names and recorded[0] > 0
                        and all(seen.get(t, 0) >= 3 for t in ("/clock", "/f1/cmd_vel", "s1",
                                                               "vl1")))

            assert run.spin_until(working, 40.0), (seen, recorded, _logs(tmp_path, procs))
            for i, sig in enumerate(signals):
                if i:
                    drive_step()
                    time.sleep(0.1)
                for proc in procs.values():
                    proc.send_signal(sig)
            deadline = time.monotonic() + 20.0
            while any(p.poll() is None for p in procs.values()) and time.monotonic() < deadline:
                drive_step()      # the driven nodes keep receiving while they stop
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    codes = {name: proc.returncode for name, proc in procs.items()}
    assert codes == dict.fromkeys(procs, 0), (codes, _logs(tmp_path, procs))
    for name in procs:
        assert "Traceback" not in (tmp_path / f"{name}.err").read_text(), _logs(tmp_path, procs)
    assert_bag_complete(tmp_path / "bag")


def _logs(tmp: Path, procs: dict) -> str:
    return "\n".join(f"--- {name}:\n{(tmp / f'{name}.err').read_text()[-2000:]}" for name in procs)


STOP_SCRIPT = """
import os, signal, sys
from formation_ctrl import shutdown
shutdown.install()
with shutdown.polled():
    os.kill(os.getpid(), signal.SIGTERM)          # recorded, not raised
    assert shutdown.requested() == signal.SIGTERM
    os.kill(os.getpid(), signal.SIGINT)           # ignored: already stopping
try:
    with shutdown.raising():
        shutdown.check()
except shutdown.StopRequested as stop:
    assert stop.signum == signal.SIGTERM
os.kill(os.getpid(), signal.SIGINT)               # SIG_IGN now, also at interpreter exit
sys.exit(shutdown.exit_code(shutdown.requested()))
"""


def test_a_signal_only_requests_the_stop_and_a_second_is_ignored():
    result = subprocess.run([sys.executable, "-c", STOP_SCRIPT], capture_output=True, text=True,
                            timeout=30)
    assert result.returncode == 143, result.stderr


HELD_SCRIPT = """
import os, signal
from formation_ctrl import shutdown
shutdown.defer_in_child()                         # as a child of formation-run starts
os.kill(os.getpid(), signal.SIGINT)               # the Ctrl-C, then the SIGTERM of a stop
os.kill(os.getpid(), signal.SIGTERM)              # that waited: both held until install()
shutdown.install()
raise SystemExit(shutdown.requested())
"""


def test_two_signals_held_until_install_are_one_request():
    """Both held while a node still imports (formation-run escalated to SIGTERM): the first
    is the request, the second is ignored (no 'Signal 15 ignored due to race condition')."""
    result = subprocess.run([sys.executable, "-c", HELD_SCRIPT], capture_output=True, text=True,
                            timeout=30)
    assert result.returncode in (signal.SIGINT, signal.SIGTERM), result.stderr
    assert "Traceback" not in result.stderr, result.stderr


RAISE_SCRIPT = """
import os, signal, time
from formation_ctrl import shutdown
shutdown.install()
try:
    with shutdown.raising():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)
        raise SystemExit(1)
except shutdown.StopRequested as stop:
    raise SystemExit(stop.signum)
"""


def test_the_first_signal_raises_where_the_stop_is_not_polled():
    result = subprocess.run([sys.executable, "-c", RAISE_SCRIPT], capture_output=True, text=True,
                            timeout=30)
    assert result.returncode == signal.SIGINT, result.stderr


NESTED_SCRIPT = """
import os, signal
from formation_ctrl import shutdown
shutdown.install()
try:
    with shutdown.raising():
        with shutdown.polled():
            os.kill(os.getpid(), signal.SIGTERM)   # recorded while polled
        raise SystemExit(1)                        # not reached: raised on leaving polled()
except shutdown.StopRequested as stop:
    raise SystemExit(stop.signum)
"""


def test_a_stop_recorded_while_polled_is_raised_when_back_in_raising_code():
    result = subprocess.run([sys.executable, "-c", NESTED_SCRIPT], capture_output=True,
                            text=True, timeout=30)
    assert result.returncode == signal.SIGTERM, result.stderr

"""Integration tests over DDS: real node processes on loopback, recorded to MCAP bags."""

from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl.bag import pose_from_msg
from sim_world.offline import run_offline
from sim_world.scenario import build_setup, load_scenario

from dds_util import (
    BIN,
    formation_run,
    mapped_segments,
    orphaned_segments,
    private_env,
    read_bag,
    wait_for_progress,
)
from support.realtime import (
    HOST_DT,
    MISSES_NOT_JUDGED,
    at_host_step,
    held_or_caught,
    real_time_priority,
    write_scenario,
)

T_END = 4.0  # s: long enough for the transient, the pre-init and the first turn


def _our_processes(marker: str) -> list:
    import psutil
    found = []
    for proc in psutil.process_iter(["cmdline"]):
        if any(marker in part for part in proc.info["cmdline"] or ()):
            found.append(proc)
    return found


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """The module's lockstep v_shape run (markers: test_markers.py): its bag, its completed
    process, and the shared-memory segments its processes mapped while it stepped."""
    import psutil
    bags = tmp_path_factory.mktemp("bags")
    steps = build_setup("v_shape", None, {"t_end": T_END}).n_steps
    proc = subprocess.Popen([str(BIN / "formation-run"), "v_shape", "--t-end", str(T_END),
                             "--bag-dir", str(bags), "--name", "lockstep", "--no-markers"],
                            env=private_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wait_for_progress(proc, steps, 10)         # every node is up: the world steps
        segments: set[str] = set()
        for child in psutil.Process(proc.pid).children(recursive=True):
            try:
                segments |= mapped_segments(child.pid)
            except psutil.Error:
                pass
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    result = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    assert result.returncode == 0, result.stdout + result.stderr
    return bags / "lockstep", result, segments


@pytest.fixture(scope="module")
def lockstep_bag(lockstep_run) -> Path:
    return lockstep_run[0]


@pytest.fixture(scope="module")
def lockstep_topics(lockstep_bag) -> dict[str, list]:
    """The module run's bag, read once for the tests that compare its messages."""
    return read_bag(lockstep_bag)


def test_run_leaves_no_processes_and_no_shared_memory(lockstep_run):
    """No process of the run is left, nor any shared-memory segment its processes mapped (the
    run's own: other tests' processes may come and go meanwhile)."""
    bag, result, segments = lockstep_run
    assert not _our_processes("formation_run_lockstep_")
    assert any(not s.startswith("fastrtps_port") for s in segments), segments   # it used some
    assert not orphaned_segments(segments)
    assert "f1" in result.stdout and str(bag) in result.stdout  # the summary names them


def test_lockstep_dds_run_equals_offline(lockstep_topics):
    setup = build_setup("v_shape", None, {"t_end": T_END})
    offline = run_offline(setup)
    topics = lockstep_topics
    for i, vehicle in enumerate(setup.world_vehicles):
        recorded = topics[f"/{vehicle}/pose"]
        steps = [stamp // round(setup.dt * 1e9) for stamp, _ in recorded]
        assert steps == list(range(setup.n_steps))
        dds = np.array([pose_from_msg(m) for _, m in recorded])
        assert np.max(np.abs(dds - offline["poses"][:setup.n_steps, i])) <= 1e-9, vehicle


def test_bag_is_complete_and_opens_with_mcap(lockstep_bag, lockstep_topics):
    setup = build_setup("v_shape", None, {"t_end": T_END})
    topics = lockstep_topics
    expected = {"/clock"} | {f"/{v}/{kind}" for v in setup.world_vehicles for kind in ("pose", "odom")}
    expected |= {f"/{f}/{kind}" for f in setup.follower_names for kind in ("cmd_vel", "status")}
    assert expected <= set(topics)
    for topic in expected:
        assert len(topics[topic]) == setup.n_steps, topic
    assert len(topics["/formation/run_info"]) == 1 and len(topics["/formation/summary"]) == 1
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (mcap_file,) = lockstep_bag.glob("*.mcap")
    with open(mcap_file, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        n_status = sum(1 for _ in reader.iter_decoded_messages(topics=["/f1/status"]))
    assert n_status == setup.n_steps


def test_commands_answer_the_pose_stamp(lockstep_topics):
    topics = lockstep_topics
    pose_stamps = [s for s, _ in topics["/f2/pose"]]
    assert [s for s, _ in topics["/f2/cmd_vel"]] == pose_stamps
    assert [s for s, _ in topics["/f2/status"]] == pose_stamps


@pytest.mark.realtime
def test_realtime_run_converges_like_offline(tmp_path):
    """Real time converges like offline: after 3 s each follower's error is within twice the
    offline one (both at ``HOST_DT``, a step the host keeps; misses are the benchmark's); on a
    host too slow for real time the health monitor must have stopped the diverging followers
    safely (then skipped, saying so), never a silent divergence."""
    t_end = 6.0
    with real_time_priority():
        result = formation_run(at_host_step("v_shape"), "--mode", "realtime", "--t-end",
                               str(t_end), "--bag-dir", str(tmp_path), "--name", "rt",
                               "--no-markers", *MISSES_NOT_JUDGED, workdir=tmp_path)
    topics = read_bag(tmp_path / "rt")
    setup = build_setup("v_shape", None, {"t_end": t_end, "dt": HOST_DT})
    offline = run_offline(setup)
    t_off = offline["t"][:setup.n_steps]
    off_err = offline["status.position_error"][:setup.n_steps]
    bound = off_err[t_off > 3.0].max()
    failures = {}
    for j, f in enumerate(setup.follower_names):
        stamps = np.array([s for s, _ in topics[f"/{f}/status"]]) * 1e-9 + setup.t_start
        errors = np.array([m.position_error for _, m in topics[f"/{f}/status"]])
        assert len(errors) > 0.9 * setup.n_steps
        limit = 2.0 * max(bound, off_err[t_off > 3.0, j].max())
        if errors[stamps > 3.0].max() > limit:
            failures[f] = f"{f}: error {errors[stamps > 3.0].max():.3g} m > {limit:.3g} m after 3 s"
    held_or_caught(topics, setup.follower_names, failures, setup.dt, "v_shape real time")
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.realtime
def test_24_followers_in_one_batched_process_run_in_real_time(tmp_path):
    """24 followers of hexagon_scaled_24 in one batched process, real time, recorded: every
    member answers nearly every step (a batch must not drop a member) and none is lost. At
    10 Hz (a scenario override of ``dt``: a step the host keeps beside a CPU hog with 51
    messages a step from the world); the deadline figures at the shipped 20 Hz are the
    benchmark's (scripts/bench_dds.py --scaling)."""
    dt = 0.1
    scenario = load_scenario("hexagon_scaled_24")
    scenario["dt"] = dt
    with real_time_priority():
        result = formation_run(scenario, "--mode", "realtime", "--t-end", "4.0",
                               "--followers-per-process", "24", "--bag-dir", str(tmp_path),
                               "--name", "s24", "--no-markers", *MISSES_NOT_JUDGED,
                               workdir=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "was lost" not in result.stdout
    topics = read_bag(tmp_path / "s24")
    steps = round(4.0 / dt)
    answered = {f"f{i}": sorted(1e-9 * s for s, _ in topics.get(f"/f{i}/cmd_vel", []))
                for i in range(1, 25)}
    assert all(answered.values()), {f: len(a) for f, a in answered.items()}
    first = min(a[0] for a in answered.values())
    assert first < 1.5, f"the batch answered first at t = {first:.2f} s"   # start-up, not a stall
    due = steps - round(first / dt)      # steps from the batch's first command to the end
    counts = {f: len(a) for f, a in answered.items()}
    assert min(counts.values()) >= 0.9 * due, (counts, due)
    assert max(counts.values()) - min(counts.values()) <= 2, counts   # no member dropped


def test_follower_subscribes_only_to_leader_and_own_pose():
    import rclpy
    from rclpy.node import Node
    env = private_env()
    setup = build_setup("v_shape")
    import tempfile

    from sim_world.cli.launch_specs import follower_params, params_file_text
    params = Path(tempfile.mkdtemp()) / "f2.yaml"
    params.write_text(params_file_text("/f2/follower", follower_params(setup, "f2", "lockstep")))
    proc = subprocess.Popen([str(BIN / "follower"), "--ros-args", "-r", "__ns:=/f2", "-r",
                             "__node:=follower", "--params-file", str(params)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    import os
    old = os.environ["ROS_DOMAIN_ID"]
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        probe = Node("graph_probe", context=context)
        deadline = time.monotonic() + 20.0
        subs: list = []
        while time.monotonic() < deadline:
            try:
                subs = probe.get_subscriber_names_and_types_by_node("follower", "/f2")
                pubs = probe.get_publisher_names_and_types_by_node("follower", "/f2")
            except Exception:  # node not discovered yet
                subs = []
            if any(name == "/f2/pose" for name, _ in subs):
                break
            time.sleep(0.05)  # polling the graph: there is no graph-change event in rclpy here
        names = {name for name, _ in subs}
        assert {"/leader/pose", "/f2/pose"} <= names
        assert names <= {"/leader/pose", "/f2/pose", "/clock", "/parameter_events"}
        assert not any("odom" in n or "cmd_vel" in n or "twist" in str(t).lower()
                       for n, t in subs)
        assert {"/f2/cmd_vel", "/f2/status"} <= {name for name, _ in pubs}
        probe.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        os.environ["ROS_DOMAIN_ID"] = old
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0, proc.stderr.read()


def test_ctrl_c_finishes_the_bag_cleanly(tmp_path):
    env = private_env()
    proc = subprocess.Popen([str(BIN / "formation-run"), "v_shape", "--bag-dir", str(tmp_path),
                             "--name", "interrupted", "--no-markers"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    bag = tmp_path / "interrupted"
    wait_for_progress(proc, 2550, 200)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=30)
    assert (bag / "metadata.yaml").exists()
    topics = read_bag(bag)
    assert len(topics["/leader/pose"]) > 10


def _kill_follower(proc, name: str) -> None:
    import psutil
    (victim,) = [c for c in psutil.Process(proc.pid).children(recursive=True)
                 if f"__ns:=/{name}" in c.cmdline()]
    victim.kill()


def test_lockstep_world_reports_a_killed_follower_instead_of_hanging(tmp_path):
    """f2 killed once the run is past step 50 of 350: the world waits 3 x 0.5 s for it, reports
    it lost and runs the remaining steps to the end without it."""
    env = private_env()
    t_end = 3.0
    steps = build_setup("v_shape", None, {"t_end": t_end}).n_steps
    proc = subprocess.Popen([str(BIN / "formation-run"), "v_shape", "--t-end", str(t_end),
                             "--followers-per-process", "1", "--no-markers",
                             "--bag-dir", str(tmp_path), "--name", "killed",
                             "--command-timeout", "0.5"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    wait_for_progress(proc, steps, 50)
    _kill_follower(proc, "f2")
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert "f2 was lost" in out and "f2 (exit code -9)" in out
    topics = read_bag(tmp_path / "killed")
    assert len(topics["/leader/pose"]) == steps       # the world ran to the end
    assert len(topics["/f1/status"]) == len(topics["/f3/status"]) == steps
    assert len(topics["/f2/status"]) < steps - 10


def test_sigkill_of_the_recorder_leaves_a_readable_bag_reported_truncated(tmp_path):
    import psutil

    from formation_ctrl.bag import read_bag as read_raw
    env = private_env()
    proc = subprocess.Popen([str(BIN / "formation-run"), "v_shape", "--bag-dir", str(tmp_path),
                             "--name", "crash", "--no-markers"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    wait_for_progress(proc, 2550, 300)
    (recorder,) = [c for c in psutil.Process(proc.pid).children(recursive=True)
                   if any(a.endswith("/recorder") for a in c.cmdline())]
    recorder.kill()
    killed_at = time.time_ns()
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "recorder" in err      # the run reports the dead recorder
    bag = read_raw(tmp_path / "crash")
    last = max(ns for ns, _, _ in bag.messages())
    assert killed_at - last <= 1_000_000_000             # at most 1 s lost
    assert any("metadata" in p or "truncat" in p for p in bag.problems)
    evaluation = subprocess.run([str(BIN / "formation-eval"), str(tmp_path / "crash"),
                                 "--no-plots", "--no-json"], capture_output=True, text=True,
                                env=env, timeout=60)
    assert "Traceback" not in evaluation.stderr
    assert "f1" in evaluation.stdout                     # what could be read is evaluated
    assert "truncat" in (evaluation.stdout + evaluation.stderr).lower()


@pytest.mark.realtime
def test_realtime_follower_killed_and_restarted_rejoins(tmp_path):
    """f2 is SIGKILLed at t = 2 s (mid-maneuver, 25 m/s) and respawned at once, as a supervisor
    would: the world reports it lost and brakes its vehicle, the others keep going, the new
    process (warm-started from the checkpoint) catches up and re-converges. How close it is at
    the end depends on the outage (0.5-3.5 s on an idle host, up to 4+ s beside a CPU hog: Python
    start-up plus the wait for a fresh own pose), because the vehicle was braking while the
    leader accelerated: offline, an outage of 2.5 s ends at 3 mm, 3 s at 0.32 m, 4 s at 0.40 m by
    t = 12 s (scripts' restart study in the README). Wall-clock margin: an outage up to 5 s is
    accepted and the run lasts 13 s, so the latest resume (t = 7 s) still has the 6 s the 4 s
    outage had by t = 12 s. At ``HOST_DT`` (a step the host keeps; misses are the
    benchmark's)."""
    import psutil
    env = private_env()
    scenario = write_scenario(at_host_step("v_shape"), tmp_path / "v_shape.yaml")
    steps = build_setup(scenario, None, {"t_end": 13.0}).n_steps
    with real_time_priority():
        proc = subprocess.Popen([str(BIN / "formation-run"), scenario, "--mode", "realtime",
                                 "--followers-per-process", "1", *MISSES_NOT_JUDGED,
                                 "--t-end", "13.0", "--bag-dir", str(tmp_path), "--name", "rejoin",
                                 "--no-markers"],
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_for_progress(proc, steps, round(2.5 / HOST_DT))
        (victim,) = [c for c in psutil.Process(proc.pid).children(recursive=True)
                     if "__ns:=/f2" in c.cmdline()]
        argv = victim.cmdline()
        victim.kill()
        victim.wait(timeout=10)
        restarted_log = (tmp_path / "restarted_f2.log").open("w")
        restarted = subprocess.Popen(argv, env=env, stdout=restarted_log, stderr=restarted_log)
    try:
        out, _ = proc.communicate(timeout=120)
    finally:
        restarted.send_signal(signal.SIGINT)
        restarted.wait(timeout=10)
        restarted_log.close()
    assert "f2 (exit code -9)" in out                  # the crash is reported ...
    assert "follower f2 was lost" in out
    topics = read_bag(tmp_path / "rejoin")
    # The outage as the world counted it (no command applied). The gap in the bag's statuses of
    # f2 can be longer: 5.0 s for a 2.25 s outage on CI, the new process's first statuses
    # reaching the bag later than its first commands reach the world.
    said = re.search(r"follower f2 out of command ([\d.]+) s.*; back in command", out)
    restarted_said = (tmp_path / "restarted_f2.log").read_text()[-3000:]
    context = f"formation-run said:\n{out[-1500:]}\nthe restarted f2 said:\n{restarted_said}"
    assert said, context
    outage = float(said.group(1))
    assert 0.0 < outage < 5.0, f"outage {outage} s; {context}"   # 0.5 s seen: a fast restart
    final = {f: topics[f"/{f}/status"][-1][1].position_error for f in ("f1", "f2", "f3")}
    bounds = {"f1": 0.2, "f2": 0.5, "f3": 0.2}   # f2 rejoined the formation, the others kept going
    failures = {f: f"{f}: final error {final[f]:.3g} m >= {b} m (outage {outage:.2f} s)"
                for f, b in bounds.items() if not final[f] < b}
    held_or_caught(topics, list(bounds), failures, HOST_DT, "v_shape real time, f2 restarted")

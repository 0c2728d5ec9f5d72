"""Run isolation and honest exit codes of formation-run (issue 15, items 5 and 6).

Two runs in one ROS domain used to mix into each other's bags; a run with a lost follower or a
scenario gate exceeded used to exit 0. Domains here come from the pool 60-79
(``FORMATION_CTRL_DOMAINS``), so these tests meet no other test session.
"""

from __future__ import annotations

import functools
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from formation_ctrl import rosenv
from formation_ctrl.bag import pose_from_msg

from dds_util import BIN, ProgressReader, read_bag

POOL = "60-79"
POOL_IDS = range(60, 80)
T_END = "1"
HOLD = ("import sys, time\nfrom formation_ctrl import rosenv\n"
        "lock = rosenv.claim_domain(sys.argv[1], owner='holder')\nprint('held', flush=True)\n"
        "time.sleep(60)\n")


def _env(domain: int | None = None) -> dict[str, str]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               FORMATION_CTRL_DOMAINS=POOL)
    env.pop("ROS_DOMAIN_ID", None)
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    return env


def _free_domain() -> int:
    """A domain of the pool no formation run holds right now."""
    with rosenv.claim_domain(None, owner="test", pool=POOL_IDS) as lock:
        return lock.domain_id


def _start_run(tmp_path: Path, name: str, *args: str, domain: int | None = None
               ) -> subprocess.Popen:
    """formation-run without the markers node (nothing here is about markers)."""
    return subprocess.Popen([str(BIN / "formation-run"), "--quiet", "--no-markers", "--bag-dir",
                             str(tmp_path), "--name", name, *args], env=_env(domain),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _holder(domain: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(domain)], env=_env(),
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


# --- domain locks --------------------------------------------------------------------------
def test_fixed_domain_held_by_a_run_is_refused(tmp_path):
    domain = _free_domain()
    holder = _holder(domain)
    try:
        with pytest.raises(rosenv.DomainBusy, match=f"ROS_DOMAIN_ID={domain} is in use"):
            rosenv.claim_domain(str(domain))
        result = subprocess.run([str(BIN / "formation-run"), "v_shape", "--t-end", T_END,
                                 "--bag-dir", str(tmp_path)], env=_env(domain),
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2, result.stdout + result.stderr
        assert f"ROS_DOMAIN_ID={domain} is in use" in result.stderr
        assert "holder" in result.stderr and "Traceback" not in result.stderr
        assert not list(tmp_path.iterdir())      # refused before anything started
    finally:
        holder.kill()
        holder.wait()


def test_lock_of_a_dead_process_does_not_block():
    domain = _free_domain()
    holder = _holder(domain)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (rosenv.DOMAIN_LOCK_DIR / f"{domain}.lock").exists()   # the file stays, the lock not
    with rosenv.claim_domain(str(domain)) as lock:
        assert lock.domain_id == domain


def test_free_ids_come_from_the_pool_and_differ(monkeypatch):
    monkeypatch.setenv("FORMATION_CTRL_DOMAINS", POOL)
    assert rosenv.domain_pool() == POOL_IDS
    with rosenv.claim_domain(None) as a, rosenv.claim_domain(None) as b:
        assert a.domain_id != b.domain_id and {a.domain_id, b.domain_id} <= set(POOL_IDS)
    monkeypatch.delenv("FORMATION_CTRL_DOMAINS")
    assert rosenv.domain_pool() == range(1, 102)     # ROS 2 on Linux: 0-101 is safe


# --- two runs started together ----------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _offline_v_shape():
    """The setup and deterministic offline run of v_shape to ``T_END`` (computed once)."""
    from sim_world.offline import run_offline
    from sim_world.scenario import build_setup
    setup = build_setup("v_shape", None, {"t_end": float(T_END)})
    return setup, run_offline(setup)


def _assert_own_run(bag: Path, name: str) -> None:
    """The bag is exactly its own run: one run id, /clock strictly increasing, the poses the
    deterministic offline run gives (the test of lockstep == offline, at 1e-9)."""
    setup, offline = _offline_v_shape()
    poses = [f"/{vehicle}/pose" for vehicle in setup.world_vehicles]
    topics = read_bag(bag, ["/formation/run_info", "/clock", *poses])
    ids = {yaml.safe_load(m.data)["run_id"] for _, m in topics["/formation/run_info"]}
    clock = [s for s, _ in topics["/clock"]]
    assert ids == {name}
    assert clock == sorted(set(clock)) and len(clock) == setup.n_steps
    for i, (vehicle, topic) in enumerate(zip(setup.world_vehicles, poses)):
        dds = np.array([pose_from_msg(m) for _, m in topics[topic]])
        assert np.max(np.abs(dds - offline["poses"][:setup.n_steps, i])) <= 1e-9, vehicle


def _claimed_domain(proc: subprocess.Popen) -> tuple[int, str]:
    """The domain formation-run claimed from the pool (its first stderr line, printed once the
    lock is held, before any node starts) and the stderr read so far."""
    line = proc.stderr.readline()
    found = re.search(r"ROS_DOMAIN_ID=(\d+) \(free on this host\)", line)
    assert found, line + proc.stderr.read()
    return int(found.group(1)), line


@pytest.fixture(scope="module")
def runs_together(tmp_path_factory) -> tuple[Path, dict[str, tuple[int, str, str]]]:
    """Three runs started together, none given a domain but ``c``: ``a`` (v_shape) and ``b``
    (v_shape with a scenario gate it exceeds) claim theirs from the pool; ``c`` is given the
    domain ``a`` holds while ``a``'s nodes start. The bag folder and name -> (exit code,
    stdout, stderr)."""
    from sim_world.scenario import resolve_path
    bags = tmp_path_factory.mktemp("together")
    scenario = yaml.safe_load(resolve_path("v_shape").read_text())
    scenario["thresholds"] = {"window": "all", "max_error": 0.01, "min_separation": 1.0}
    gated = bags / "gated.yaml"
    gated.write_text(yaml.safe_dump(scenario))
    procs = {"a": _start_run(bags, "a", "v_shape", "--t-end", T_END),
             "b": _start_run(bags, "b", str(gated), "--t-end", T_END)}
    domain_a, head = _claimed_domain(procs["a"])
    procs["c"] = _start_run(bags, "c", "v_shape", "--t-end", T_END, domain=domain_a)
    results = {}
    for name in ("c", "a", "b"):
        out, err = procs[name].communicate(timeout=180)
        results[name] = (procs[name].returncode, out, (head if name == "a" else "") + err)
    return bags, results


def test_two_runs_without_domain_get_their_own_and_each_bag_is_its_own_run(runs_together):
    bags, results = runs_together
    code, out, err = results["a"]
    assert code == 0, out + err                          # a clean run exits 0
    domains = {int(re.search(r"ROS_DOMAIN_ID=(\d+)", results[n][2]).group(1)) for n in "ab"}
    assert len(domains) == 2 and domains <= set(range(60, 80))
    for name in "ab":
        _assert_own_run(bags / name, name)


def test_a_run_given_the_domain_a_run_holds_is_refused(runs_together):
    bags, results = runs_together
    code, out, err = results["c"]
    domain_a = int(re.search(r"ROS_DOMAIN_ID=(\d+)", results["a"][2]).group(1))
    assert code == 2 and f"ROS_DOMAIN_ID={domain_a} is in use by a running formation run" in err, \
        out + err
    assert not (bags / "c").exists()
    assert results["a"][0] == 0                          # the holder ran on undisturbed


def test_scenario_gate_exceeded_exits_1_naming_the_gate(runs_together):
    code, out, err = runs_together[1]["b"]
    assert code == 1, out + err
    assert "FAILED: scenario gate max_error" in out
    assert "min_separation" not in out.split("FAILED")[1]   # that gate passed


def _wait_until_stepping(name: str, timeout: float = 90.0) -> None:
    """Until the world of run ``name`` logs that it runs (its log is in the run's temp folder)."""
    import tempfile
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        logs = Path(tempfile.gettempdir()).glob(f"formation_run_{name}_*/world.log")
        if any("running v_shape" in log.read_text() for log in logs):
            return
        time.sleep(0.2)
    raise AssertionError(f"the world of {name} did not start within {timeout} s")


# --- the world refuses to step beside another run ------------------------------------------------
def test_world_stops_when_another_world_joins_its_domain(tmp_path):
    domain = _free_domain()
    name = f"intruded_{os.getpid()}"      # real time: still running when the intruder is up
    run = _start_run(tmp_path, name, "v_shape", "--mode", "realtime", "--t-end", "30",
                     domain=domain)
    intruder = None
    try:
        _wait_until_stepping(name)
        intruder = subprocess.Popen([str(BIN / "world"), "--ros-args", "-p",
                                     "start_timeout:=20.0"], env=_env(domain),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        out, err = run.communicate(timeout=90)
    finally:
        if intruder is not None:
            intruder.send_signal(signal.SIGINT)
            intruder.wait(timeout=20)
    assert run.returncode == 1, out + err
    assert "another run is in this ROS domain: /clock has 2 publishers" in out
    assert "FAILED: the world stopped the run" in out
    # stopped, not run to its end (30 s): the world's own count of the steps it made (the bag's
    # /clock also holds the intruding world's messages, which a loaded host lets run longer)
    # the summary counts the steps made and their real-time factor (not 3000 steps, x10)
    made = re.search(r"\), (\d+) of 3050 steps of 0.01 s, mode realtime, x([\d.]+) real time",
                     out)
    assert made and 0 < int(made.group(1)) < 3000, out
    assert 0.3 < float(made.group(2)) < 1.2, out       # stepped at the wall clock's pace


# --- formation-eval refuses a mixed bag --------------------------------------------------------
def test_eval_lists_a_bag_of_two_runs_and_strict_fails(tmp_path):
    from formation_ctrl.bag import read_bag as read_raw
    from formation_ctrl.bag import write_offline_bag
    from formation_ctrl.evaluation import evaluate, verdict
    from formation_ctrl.evaluation.load import mixed_runs
    from sim_world.offline import run_offline
    from sim_world.scenario import build_setup
    setup = build_setup("v_shape", None, {"t_end": 0.5})
    write_offline_bag(setup, run_offline(setup), tmp_path / "one", run_id="one")
    assert mixed_runs(read_raw(tmp_path / "one")) == []
    bag = read_raw(tmp_path / "one")                    # the second run's records mixed in
    info, clock = bag.topics["/formation/run_info"], bag.topics["/clock"]
    info.data.append(info.data[0].replace(b"run_id: one", b"run_id: two"))
    info.log_ns.append(info.log_ns[0] + 1)
    clock.data[:] = [c for pair in zip(clock.data, clock.data) for c in pair]
    clock.log_ns[:] = sorted(clock.log_ns + clock.log_ns)
    problems = mixed_runs(bag)
    assert any("run_info of runs 'one', 'two'" in p for p in problems)
    assert any("/clock repeats or goes back" in p for p in problems)
    mixed = tmp_path / "mixed"
    _write_bag(mixed, bag)
    report = evaluate(mixed).report
    assert any("two runs mixed" in p for p in report["problems"])
    assert verdict(report, strict=True)[0] == 1


def _write_bag(path: Path, bag) -> None:
    from formation_ctrl.bag import BagRecorder
    messages = sorted((ns, topic, raw) for topic, t in bag.topics.items()
                      for ns, raw in zip(t.log_ns, t.data))
    with BagRecorder(str(path), {t: info.msgtype for t, info in bag.topics.items()}) as out:
        for ns, topic, raw in messages:
            out.write_raw(topic, ns, raw)


# --- honest exit codes ---------------------------------------------------------------------------
def _report(lost=None, misses=None, faults=0, recovered=False) -> dict:
    follower = {"windows": {}, "commands": {"missed": 0, "late": 0}}
    if faults:
        follower["faults"] = faults
        follower["outage"] = {"fault_s": 0.03, "stale_s": 0.0, "longest_gap_s": 0.01,
                              "ended_in_command": recovered}
    return {"problems": [], "followers": {"f1": follower},
            "summary": {"steps": 100, "lost": lost or {}, "misses": misses or {"f1": 0}}}


def test_run_failures_name_lost_missed_and_tripped_followers():
    from sim_world.cli.run_report import run_failures
    from sim_world.scenario import build_setup
    setup = build_setup("v_shape", None, {"t_end": 1.0})
    assert run_failures(_report(), setup) == []
    assert run_failures(_report(misses={"f1": 20}), setup) == []          # 20 % is allowed
    (missed,) = run_failures(_report(misses={"f1": 21}), setup)
    assert "f1 missed 21 of 100 commands" in missed and "--max-missed" in missed
    assert run_failures(_report(misses={"f1": 6}), setup, max_missed=0.05) != []
    assert run_failures(_report(misses={"f1": 6}), setup, max_missed=0.1) == []
    assert run_failures(_report(lost={"f1": [[40, -1]]}), setup) == [
        "follower f1 was lost and did not come back"]
    assert run_failures(_report(lost={"f1": [[40, 70]]}), setup) == []     # back: rejoined
    assert "f1 tripped its health monitor" in run_failures(_report(faults=3), setup)[0]
    assert run_failures(_report(faults=3, recovered=True), setup) == []   # recovered, rejoined


def test_realtime_run_with_a_follower_stopped_mid_run_exits_1(tmp_path):
    """f2 is stopped 1 s into a 4 s real-time run: reported lost 0.75 s later (the world's
    ``lost_after_time``), still lost at the end."""
    import psutil

    from sim_world.scenario import build_setup
    t_end = 4.0
    total = build_setup("v_shape", None, {"t_end": t_end}).n_steps
    run = subprocess.Popen([str(BIN / "formation-run"), "--bag-dir", str(tmp_path), "--name",
                            "rt_lost", "v_shape", "--mode", "realtime", "--t-end", str(t_end),
                            "--followers-per-process", "1", "--no-markers"], env=_env(),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        progress = ProgressReader(run, total)
        progress.wait_for(150)                            # t = 1 s, 3 s before the end
        (victim,) = [p for p in psutil.Process(run.pid).children() if "__ns:=/f2" in p.cmdline()]
        victim.send_signal(signal.SIGTERM)                # stops cleanly: exit code 0
        out = run.stdout.read()
        run.wait(timeout=120)
        err = progress.join()
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 1, out + err
    assert "FAILED: follower f2 was lost" in out
    assert "node(s) failed" not in out        # f2 exited 0: the failure is that it was lost

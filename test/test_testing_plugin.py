"""sim_world.testing and its pytest plugin (entry point ``pytest11``), over DDS on loopback.

The README's user test is run as a user would: a test file outside the repository (no
conftest), collected by a ``pytest`` subprocess, which finds the fixtures through the entry
point only. The follower fixture is tested here in-process (the plugin is loaded for the
project's own suite too) and, for its teardown, in the subprocess.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sim_world.testing import allocate_domain, option_args, private_env
from sim_world.testing import env as testing_env

from dds_util import mapped_segments, orphaned_segments, shm_segments

USER_TEST = '''\
def test_my_formation(formation_run):
    r = formation_run("v_shape", t_end=3.0)
    assert r.returncode == 0
    assert max(f["max_position_error"] for f in r.followers.values()) < 1.0
    assert r.min_distance > 2.0 and not any(r.commands_missed.values())
'''

DOC_FOLLOWER_TEST = '''\
import numpy as np
from sim_world.cli.launch_specs import follower_params
from formation_ctrl.geometry import unicycle_arc
from sim_world.scenario import build_setup


def test_my_follower_catches_up(formation_follower):
    f = formation_follower(follower_params(build_setup("v_shape"), "f1", "lockstep"))
    own = np.array([-14.0, 0.0, 0.0])                     # x, y, yaw (m, rad)
    for k in range(150):                                  # leader along +x at 25 m/s
        cmd, status = f.step(k, own, [25.0 * k * 0.01, 0.0, 0.0])
        own = unicycle_arc(own, cmd[0], cmd[5], 0.01)      # cmd: vx, vy, vz, wx, wy, wz
    assert cmd[0] > 5.0 and not status.leader_stale
    assert f.close() == 0                                 # SIGINT: a clean exit
'''

FOLLOWER_TEST = '''
from sim_world.cli.launch_specs import follower_params
from sim_world.scenario import build_setup


def test_follower_left_running(formation_follower, tmp_path):
    f = formation_follower(follower_params(build_setup("v_shape"), "f1", "lockstep"))
    cmd, status = f.step(0, [-10.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    open(PID_FILE, "w").write(str(f.proc.pid))      # not closed: the fixture must stop it
'''


def _pytest(tmp_path: Path, *extra: str, timeout: float = 240) -> subprocess.CompletedProcess:
    """``pytest`` on the test files in tmp_path, as a user runs it: cwd outside the repository,
    no conftest; the child's own ROS domain."""
    env = private_env()
    env.pop("PYTEST_ADDOPTS", None)
    env.pop("PYTEST_PLUGINS", None)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           *extra, str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def v_shape_params() -> dict:
    from sim_world.cli.launch_specs import follower_params
    from sim_world.scenario import build_setup
    return follower_params(build_setup("v_shape"), "f1", "lockstep")


# --- the user's view: the entry point ---------------------------------------------------------

def test_plugin_is_registered_by_entry_point():
    from importlib.metadata import entry_points
    eps = {e.name: e.value for e in entry_points(group="pytest11")}
    assert eps.get("formation_ctrl") == "sim_world.testing.plugin"


def test_the_documented_tests_are_the_ones_run_here():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "testing_fixture.md").read_text()
    assert USER_TEST in doc and DOC_FOLLOWER_TEST in doc


def test_readme_user_test_passes_in_a_users_pytest(tmp_path):
    (tmp_path / "test_user.py").write_text(USER_TEST)
    (tmp_path / "test_user_doc_follower.py").write_text(DOC_FOLLOWER_TEST)
    pid_file = tmp_path / "follower.pid"
    (tmp_path / "test_user_follower.py").write_text(f"PID_FILE = {str(pid_file)!r}\n"
                                                    + FOLLOWER_TEST)
    result = _pytest(tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "3 passed" in result.stdout
    pid = int(pid_file.read_text())                  # the fixture stopped the follower it started
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()


def test_without_the_plugin_the_fixture_is_unknown(tmp_path):
    (tmp_path / "test_user.py").write_text(USER_TEST)
    result = _pytest(tmp_path, "-p", "no:formation_ctrl", timeout=60)
    assert result.returncode != 0
    assert "fixture 'formation_run' not found" in result.stdout


def test_plugin_import_sets_loopback_and_does_not_load_rclpy():
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_")}
    code = textwrap.dedent("""
        import os, sys
        import sim_world.testing.plugin
        print(os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"), "rclpy" in sys.modules)
    """)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    assert out == ["LOCALHOST", "False"]


# --- formation_run --------------------------------------------------------------------------

def test_option_args_map_keywords_to_formation_run_options():
    assert option_args({"t_end": 2.0, "mode": "realtime", "preset": "no_nn",
                        "followers_per_process": 3, "markers": False, "record": False,
                        "quiet": True, "leader_bag": None}) == [
        "--t-end", "2.0", "--mode", "realtime", "--preset", "no_nn",
        "--followers-per-process", "3", "--no-markers", "--no-record", "--quiet"]


def test_formation_run_of_a_scenario_mapping(formation_run, tmp_path):
    from sim_world.scenario import load_scenario
    scenario = dict(load_scenario("v_shape"), name="my_v")
    r = formation_run(scenario, t_end=1.0, markers=False)
    assert r.returncode == 0, r
    assert r.bag == tmp_path / "bags" / "my_v" and r.bag.is_dir()
    assert (tmp_path / "my_v.yaml").is_file()
    assert any((tmp_path / "ros_log").iterdir())            # the run's ROS logs are private
    assert sorted(r.followers) == ["f1", "f2", "f3"]
    assert r.commands_missed == {"f1": 0, "f2": 0, "f3": 0}
    assert r.report["run"]["scenario"] == "my_v" and r.report["run"]["mode"] == "lockstep"
    assert r.min_distance == r.report["formation"]["min_separation"]["distance"] > 0
    assert r.metrics("all")["f1"]["max_position_error"] >= r.followers["f1"]["max_position_error"]
    again = formation_run(scenario, t_end=0.05, markers=False, record=False)
    assert again.returncode == 0, again
    assert again.bag is None


def test_a_run_that_did_not_start_says_why(formation_run, tmp_path):
    from sim_world.testing import RunNotStarted
    r = formation_run("v_shape", t_end=0)
    assert r.returncode == 2 and r.bag is None
    assert not (tmp_path / "bags" / "v_shape").exists()
    reason = "v_shape.yaml: field 't_end' (overridden): must be > max(t_start, 0)"
    assert r.not_started.endswith(reason), r.stderr
    with pytest.raises(RunNotStarted, match=r"^the run did not start: .*" + re.escape(reason)):
        r.followers
    assert f"the run did not start: {r.not_started}" in repr(r)


def test_unknown_keyword_is_a_type_error(formation_run):
    with pytest.raises(TypeError, match="--no-such-option"):
        formation_run("v_shape", no_such_option=1)


def test_private_domains_are_not_shared_between_processes():
    mine = {allocate_domain() for _ in range(3)} | {d for d, _ in testing_env._held}
    code = ("from sim_world.testing import env\n"
            "print([env.allocate_domain() for _ in range(env.MAX_HELD)])")
    theirs = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True,
                                       text=True, timeout=60, check=True).stdout)
    assert len(set(theirs)) == len(theirs) and not mine & set(theirs)
    assert all(d in testing_env.DOMAINS for d in mine | set(theirs))


# --- the follower fixture -------------------------------------------------------------------

def test_follower_fixture_answers_scripted_poses_and_stops_cleanly(formation_follower,
                                                                   v_shape_params):
    """... and leaves none of the shared-memory segments it mapped orphaned (those of this
    follower only: other tests' processes may come and go meanwhile)."""
    import psutil

    from formation_ctrl.geometry import unicycle_arc
    session_domain = os.environ.get("ROS_DOMAIN_ID")
    f = formation_follower(v_shape_params)
    own, speeds = np.array([-14.0, 0.0, 0.0]), []
    for k in range(150):  # the leader drives +x at 25 m/s; f1 moves with its commands
        cmd, status = f.step(k, own, [25.0 * k * 0.01, 0.0, 0.0])
        assert np.all(np.isfinite(cmd)) and status.vehicle == "f1"
        assert not status.leader_stale and not status.input_rejected and not status.fault
        own = np.asarray(unicycle_arc(own, cmd[0], cmd[5], 0.01), dtype=float)
        speeds.append(cmd[0])
    assert sorted(f.commands) == [k * 10_000_000 for k in range(150)] == sorted(f.statuses)
    assert speeds[-1] > 5.0 and status.commanded_speed == speeds[-1]
    pid = f.proc.pid
    segments = mapped_segments(pid)
    assert f.close() == 0, f.log
    assert f.env["ROS_DOMAIN_ID"] != session_domain == os.environ.get("ROS_DOMAIN_ID")
    assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    assert "Traceback" not in f.log
    assert not orphaned_segments(segments)


def test_follower_that_does_not_stop_is_killed_and_its_shared_memory_removed(
        formation_follower, v_shape_params):
    shm_before = shm_segments()
    f = formation_follower(v_shape_params)
    f.step(0, [-10.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    os.kill(f.proc.pid, signal.SIGSTOP)      # it cannot react to SIGINT
    assert f.close(timeout=0.5) == -signal.SIGKILL
    assert not orphaned_segments(shm_segments() - shm_before)

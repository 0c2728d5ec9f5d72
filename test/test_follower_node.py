"""The follower node's parameters: declared from the controller's specs, validated, updatable."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from sim_world.cli.launch_specs import follower_params, params_file_text
from sim_world.scenario import build_setup

from dds_util import BIN, private_env


def _params_file(overrides: dict | None = None) -> Path:
    params = follower_params(build_setup("v_shape"), "f1", "lockstep")
    params.update(overrides or {})
    path = Path(tempfile.mkdtemp()) / "f1.yaml"
    path.write_text(params_file_text("/f1/follower", params))
    return path


@pytest.fixture()
def follower_and_client():
    """A running follower process (f1) and a parameter client on its domain."""
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter_client import AsyncParameterClient
    env = private_env()
    proc = subprocess.Popen([str(BIN / "follower"), "--ros-args", "-r", "__ns:=/f1", "-r",
                             "__node:=follower", "--params-file", str(_params_file())], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    old = os.environ["ROS_DOMAIN_ID"]
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("param_probe", context=context)
    client = AsyncParameterClient(node, "/f1/follower")
    assert client.wait_for_services(timeout_sec=20.0)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def call(future):
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done()
        return future.result()

    yield client, call
    node.destroy_node()
    rclpy.shutdown(context=context)
    os.environ["ROS_DOMAIN_ID"] = old
    proc.terminate()
    proc.wait(timeout=10)


def test_runtime_spec_update_accepted_and_invalid_update_rejected(follower_and_client):
    from rclpy.parameter import Parameter
    client, call = follower_and_client
    ok = call(client.set_parameters([Parameter("spec.distance", value=12.5)]))
    assert ok.results[0].successful
    bad = call(client.set_parameters([Parameter("spec.distance", value=-3.0)]))
    assert not bad.results[0].successful
    assert "spec.distance" in bad.results[0].reason and "0.5" in bad.results[0].reason
    values = call(client.get_parameters(["spec.distance"]))
    assert values.values[0].double_value == 12.5   # the rejected update changed nothing
    fixed = call(client.set_parameters([Parameter("scheme", value="multibody")]))
    assert not fixed.results[0].successful


def test_invalid_start_parameters_exit_with_a_message():
    cases = (({"gain.k1": -1.0}, "gain.k1"), ({"preset": "best"}, "preset"),
             ({"spec.distance": "far"}, "spec.distance"))
    started = [(overrides, expected, subprocess.Popen(        # the three at once, each alone
        [str(BIN / "follower"), "--ros-args", "-r", "__ns:=/f1", "--params-file",
         str(_params_file(overrides))], env=private_env(), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)) for overrides, expected in cases]
    for overrides, expected, proc in started:
        stderr = proc.communicate(timeout=30)[1]
        assert proc.returncode == 2, (overrides, stderr)
        assert expected in stderr and "Traceback" not in stderr, stderr



def test_ros2_param_set_changes_one_member_of_a_batched_process(tmp_path):
    """The README's runtime update with the real ``ros2 param`` (../shared/ros2-tools) under
    formation-run, f1 and f2 in one batched process (``auto`` on 2 cores; given here so the
    test does not depend on the core count): ``ros2 param set /f1/follower spec.distance 12.0``
    succeeds while the run goes on, ``ros2 param get`` reads 12.0 back, f1's status commands the
    new slot and closes in on it within 6 s, f2 keeps its own. The lockstep run is long (120 s
    of world time) so it is still going however slowly the command line starts; it is stopped
    with Ctrl-C (exit 130, the bag finished) once 6 s of world time have passed after the set
    returned (the get runs meanwhile)."""
    import psutil

    from dds_util import ProgressReader, read_bag
    from support.ros2_tools import ros2_command
    ros2_cmd, why = ros2_command()
    if ros2_cmd is None:
        pytest.skip(why)
    ros2 = ros2_cmd[0]
    env = private_env()
    t_end = 120.0
    run = subprocess.Popen([str(BIN / "formation-run"), "v_shape", "--t-end", str(t_end),
                            "--followers-per-process", "2", "--bag-dir", str(tmp_path),
                            "--name", "param", "--no-markers"], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    setup = build_setup("v_shape", None, {"t_end": t_end})
    try:
        progress = ProgressReader(run, setup.n_steps)
        progress.wait_for(1)            # running: every follower answers (f1's status says 10 m)
        batched = [p.cmdline() for p in psutil.Process(run.pid).children(recursive=True)
                   if "--vehicles" in p.cmdline()]
        assert any("f1,f2" in argv for argv in batched), batched
        cli = lambda *a: subprocess.run([ros2, "param", *a, "--no-daemon"], env=env,  # noqa: E731
                                        capture_output=True, text=True, timeout=60)
        set_ = cli("set", "/f1/follower", "spec.distance", "12.0", "--timeout", "30")
        assert "Set parameter successful" in set_.stdout, set_.stdout + set_.stderr
        changed_at = progress.step
        with ThreadPoolExecutor(max_workers=1) as pool:      # read back while the run goes on
            get = pool.submit(cli, "get", "/f1/follower", "spec.distance", "--timeout", "30")
            progress.wait_for(changed_at + round(6.0 / setup.dt))
            got = get.result()
        assert re.search(r"\b12\.0\b", got.stdout), got.stdout + got.stderr
        run.send_signal(signal.SIGINT)
        assert run.wait(timeout=60) == 130, progress.join()
        out = run.stdout.read()
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    topics = read_bag(tmp_path / "param", ["/f1/status", "/f2/status"])
    f1 = [m for _, m in topics["/f1/status"]]
    f2 = [m for _, m in topics["/f2/status"]]
    assert f1[0].commanded.distance == 10.0 and f1[-1].commanded.distance == 12.0, out
    assert abs(f1[-1].measured.distance - 12.0) < 0.5, f1[-1].measured
    assert {m.commanded.distance for m in f2} == {f2[0].commanded.distance}

"""The follower node's parameters: declared from the controller's specs, validated, updatable."""

from __future__ import annotations

import os
import subprocess
import tempfile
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
    for overrides, expected in (({"gain.k1": -1.0}, "gain.k1"),
                                ({"preset": "best"}, "preset"),
                                ({"spec.distance": "far"}, "spec.distance")):
        proc = subprocess.run([str(BIN / "follower"), "--ros-args", "-r", "__ns:=/f1",
                               "--params-file", str(_params_file(overrides))], env=private_env(),
                              capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2, (overrides, proc.stderr)
        assert expected in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


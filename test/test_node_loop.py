"""formation_ctrl.ros.loop.NodeLoop, the one loop of every node: it wakes on a message, returns on timeout,
honours a stop request within STOP_POLL, and still serves timers and parameter services."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from formation_ctrl import shutdown

from dds_util import RosProbe, private_env


@pytest.fixture
def probe():
    with RosProbe(private_env(), name="loop_node") as p:
        yield p


def _string_link(probe):
    from std_msgs.msg import String

    from formation_ctrl import ros as rc
    got: list[str] = []
    sub = probe.node.create_subscription(String, "/loop_test", lambda m: got.append(m.data),
                                         rc.control_qos("reliable"))
    pub = probe.node.create_publisher(String, "/loop_test", rc.DATA_QOS)
    return got, sub, pub, String


def test_wakes_on_a_message_and_takes_only_what_is_ready(probe):
    from formation_ctrl.ros.loop import NodeLoop
    got, sub, pub, String = _string_link(probe)
    loop = NodeLoop([probe.node], [sub])
    assert loop.spin(until=lambda: pub.get_subscription_count() >= 1, timeout=5.0)
    threading.Timer(0.3, lambda: pub.publish(String(data="a"))).start()
    start = time.monotonic()
    assert loop.spin_once(5.0) == 1          # blocked until the message came, not 5 s
    assert 0.2 < time.monotonic() - start < 3.0
    assert got == ["a"]
    for text in "bcd":
        pub.publish(String(data=text))
    assert loop.spin(until=lambda: len(got) == 4, timeout=5.0)
    assert got == ["a", "b", "c", "d"]
    assert loop.spin_once(0.0) == 0


def test_returns_on_timeout(probe):
    from formation_ctrl.ros.loop import NodeLoop
    _, sub, _, _ = _string_link(probe)
    loop = NodeLoop([probe.node], [sub])
    start = time.monotonic()
    assert not loop.spin(until=lambda: False, timeout=0.3)
    assert 0.3 <= time.monotonic() - start < 1.5
    start = time.monotonic()
    assert loop.spin_once(0.2) == 0
    assert 0.15 <= time.monotonic() - start < 1.5


def test_honours_a_stop_request_within_stop_poll(probe):
    from formation_ctrl.ros.loop import STOP_POLL, NodeLoop
    _, sub, _, _ = _string_link(probe)
    loop = NodeLoop([probe.node], [sub])
    old = {sig: signal.getsignal(sig) for sig in shutdown.SIGNALS}
    shutdown.install()
    try:
        threading.Timer(0.2, lambda: os.kill(os.getpid(), signal.SIGTERM)).start()
        start = time.monotonic()
        assert not loop.spin(timeout=30.0)
        elapsed = time.monotonic() - start
        assert shutdown.requested() == signal.SIGTERM
        assert not loop.running()
        assert elapsed < 0.2 + STOP_POLL + 0.5, elapsed   # 0.5 s: slack of a loaded machine
    finally:
        shutdown._State.signum = 0
        for sig, handler in old.items():
            signal.signal(sig, handler)


def test_serves_timers_and_parameter_services(probe):
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from formation_ctrl.ros.loop import NodeLoop
    node = probe.node
    node.declare_parameter("gain", 1.0)
    fired: list[float] = []
    node.create_timer(0.05, lambda: fired.append(time.monotonic()))
    _, sub, _, _ = _string_link(probe)
    loop = NodeLoop([node], [sub])
    assert loop.spin(until=lambda: len(fired) >= 3, timeout=5.0)

    client_node = Node("loop_client", context=probe.context)
    client = client_node.create_client(SetParameters, "/loop_node/set_parameters")
    executor = SingleThreadedExecutor(context=probe.context)
    executor.add_node(client_node)
    done = threading.Event()

    def call() -> None:
        if client.wait_for_service(timeout_sec=10.0):
            request = SetParameters.Request(
                parameters=[Parameter("gain", value=2.5).to_parameter_msg()])
            executor.spin_until_future_complete(client.call_async(request), timeout_sec=10.0)
        done.set()

    thread = threading.Thread(target=call)
    thread.start()
    try:
        assert loop.spin(until=lambda: node.get_parameter("gain").value == 2.5, timeout=15.0)
    finally:
        thread.join(timeout=15.0)
        executor.remove_node(client_node)
        client_node.destroy_node()
    assert done.is_set()

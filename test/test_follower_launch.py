"""launch/follower.launch.py: one follower on a real robot.

The arguments -> node mapping (:mod:`formation_ctrl.cli.robot_launch`) without ROS; then the
launch file with the real Jazzy ``ros2 launch``, checked with ``ros2 param`` and ``ros2 topic``,
behind a scripted leader (nav2-like odometry in ``odom``, a drive with a turn in place) while
this test integrates the robot's own odometry from the commands it publishes: every command is
finite and within the class's follower limits. Skipped, with the reason, where no ``ros2``
exists (support.ros2_tools).
"""

from __future__ import annotations

import importlib.util
import math
import os
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np
import pytest
from test_launch_specs import stub_launch

from formation_ctrl.cli.robot_launch import LAUNCH_ARGUMENTS, follower_launch
from formation_ctrl.params import ParameterError
from formation_ctrl.runtime.limits import CommandLimits, class_runtime_params
from formation_ctrl.schemes import get_scheme
from formation_ctrl.vehicle_class import VehicleClassError, load_vehicle_class
from sim_world.scenario import build_setup

from support.ros2_tools import ros2_command, ros2_env

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "launch" / "follower.launch.py"
ROBOT_ARGS = {"vehicle": "tb2", "vehicle_class": "diff_drive", "slot_kind": "path",
              "leader_topic": "/tb1/odom", "leader_type": "Odometry", "pose_topic": "/tb2/odom",
              "pose_type": "Odometry", "frame": "odom", "cmd_topic": "/tb2/cmd_vel",
              "cmd_type": "Twist"}


def test_defaults_follow_the_class():
    """diff_drive: 1 m straight behind, the class's follower limits and braking, real time."""
    spec = follower_launch({})
    p = spec.parameters
    cls = load_vehicle_class("diff_drive")
    assert spec.fqn == "/f1/follower" and spec.remappings == []
    assert (p["scheme"], p["references"], p["spec.offset"]) == ("consensus", ["leader", "f1"],
                                                                [-1.0, 0.0, 0.0])
    assert (p["limits.speed"], p["limits.yaw_rate"]) == pytest.approx((0.925, 1.85))
    limits = CommandLimits.from_params(p)          # the runtime's limiter and safe stop
    assert (p["vehicle_class"], limits) == ("diff_drive", CommandLimits.from_class(cls))
    assert (limits.max_deceleration, limits.max_acceleration) == (2.5, 2.5)
    assert p["max_prediction"] == pytest.approx(cls.max_extrapolation)
    assert p["health.max_position_error"] == pytest.approx(3.0)      # 3 slot distances
    assert "brake_deceleration" not in p          # one route: the class, not a copy of it
    assert (p["sync"], p["delay_compensation"], p["use_sim_time"], p["announce_ready"]) == (
        "latest", False, False, False)
    assert p["frame_id"] == "map" and p["qos_reliability"] == "best_effort"
    get_scheme("consensus").controller_from_params(
        {k: v for k, v in p.items() if k in {s.name for s in get_scheme("consensus").parameters}})


def test_robot_wiring_and_the_other_classes():
    spec = follower_launch({**ROBOT_ARGS, "slot": "[-1.2, 0.4]"})
    assert spec.namespace == "/tb2"
    assert spec.remappings == [("/leader/odom", "/tb1/odom"), ("odom", "/tb2/odom"),
                               ("cmd_vel", "/tb2/cmd_vel")]
    p = spec.parameters
    assert (p["pose_type"], p["reference_pose_type"], p["cmd_type"], p["frame_id"]) == (
        "Odometry", "Odometry", "Twist", "odom")
    assert (p["slot.kind"], p["spec.offset"]) == ("path", [-1.2, 0.4, 0.0])
    car = follower_launch({"vehicle_class": "car", "scheme": "nn_leader_follower"}).parameters
    assert (car["spec.distance"], car["spec.bearing"], car["references"]) == (10.0, 0.0,
                                                                             ["leader"])
    assert car["limits.speed_max"] == pytest.approx(load_vehicle_class("car").follower_max_speed())
    assert CommandLimits.from_params(car).max_deceleration == 4.0
    boat = follower_launch({"vehicle_class": "boat"}).parameters
    assert boat["stale_timeout"] == pytest.approx(2.5)          # 1 Hz GNSS: 2.5 periods
    nn_path = follower_launch({"scheme": "nn_leader_follower", "slot_kind": "path",
                               "slot": "[-1.2, 0.4]"}).parameters
    assert (nn_path["slot.kind"], nn_path["slot.path_step"]) == ("path", pytest.approx(0.15))
    assert nn_path["slot.path_lead"] == pytest.approx(0.5 * math.hypot(1.2, 0.4))


def test_a_robot_follower_gets_the_runtime_parameters_of_a_simulated_one():
    """One route from a class to the runtime: the launch's class parameters and those the
    simulated formation of the class gives its followers come from one function of the class
    and the slots."""
    cls = load_vehicle_class("diff_drive")
    setup = build_setup("consensus_line_diff_drive")
    slots = [setup.controller_params(f)["spec.offset"][:2] for f in setup.follower_names]
    assert setup.runtime_params == class_runtime_params(cls, slots)
    robot = follower_launch({"slot": str(slots[0])}).parameters
    assert {k: robot[k] for k in class_runtime_params(cls, slots[:1])} == \
        class_runtime_params(cls, slots[:1])


@pytest.mark.parametrize("scheme, scenario", [("consensus", "consensus_line_diff_drive"),
                                              ("nn_leader_follower", "v_shape_diff_drive")])
def test_a_robot_follower_gets_the_gains_of_a_simulated_one(scheme, scenario):
    """The scheme's gains and limits scaled to the class (its ``class_parameters``) reach a
    robot's follower as they reach a simulated formation of the class: the same function, of
    the robot's slot distance (the formation's: of its tightest spacing); the NN on a robot
    runs the class scenarios' preset, adaptation off."""
    import importlib
    controller = importlib.import_module(f"formation_ctrl.schemes.{scheme}.controller")
    cls = load_vehicle_class("diff_drive")
    robot = follower_launch({"scheme": scheme, "slot": "[-1.0, 0.0]"}).parameters
    own = controller.class_parameters(cls, 1.0)
    assert {k: robot[k] for k in own} == own
    assert own != controller.class_parameters(load_vehicle_class("car"), 1.0)   # class-made
    setup = build_setup(scenario)
    params = [setup.controller_params(f) for f in setup.follower_names]
    tightest = min(abs(p["spec.offset"][0]) if scheme == "consensus" else p["spec.distance"]
                   for p in params)
    formation = controller.class_parameters(cls, tightest)
    assert {k: params[0][k] for k in formation} == pytest.approx(formation)
    simulated = params[0]
    if scheme == "nn_leader_follower":
        assert (robot["preset"], robot["nn.F"], robot["nn.G"]) == ("precise", 0.0, 0.0)
        assert (simulated["nn.F"], simulated["nn.G"]) == (0.0, 0.0)


@pytest.mark.parametrize("arguments, message", [
    ({"vehicle": "f 1"}, "vehicle"), ({"vehicle": "leader"}, "vehicle"),
    ({"slot": "behind"}, "slot"), ({"slot": "[0, 0]"}, "slot"), ({"slot": "[1, 2, 3]"}, "slot"),
    ({"slot_kind": "loose"}, "slot_kind"), ({"leader_type": "Pose"}, "leader_type"),
    ({"cmd_type": "Wrench"}, "cmd_type"), ({"leader_type": "tf"}, "tf for both"),
    ({"scheme": "multibody"}, "params_file"), ({"scheme": "nope"}, "scheme"),
    ({"use_sim_time": "maybe"}, "use_sim_time"), ({"params_file": "/nonexistent.yaml"},
                                                 "params_file")])
def test_bad_arguments_are_named(arguments, message):
    with pytest.raises(ParameterError, match=message):
        follower_launch(arguments)


def test_an_unusable_class_file_is_named(tmp_path):
    bad = tmp_path / "my_robot.yaml"
    bad.write_text((REPO / "formation_ctrl/config/vehicle_classes/diff_drive.yaml").read_text()
                   .replace("max_speed: 0.5 ", "max_speed: 500.0 "))
    with pytest.raises(VehicleClassError, match="my_robot.yaml:.*max_speed"):
        follower_launch({"vehicle_class": str(bad)})


def test_launch_file_builds_the_node_and_ends_on_a_bad_argument(monkeypatch):
    spec = importlib.util.spec_from_file_location("follower_launch_file", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    stub_launch(monkeypatch)
    description = module.generate_launch_description()
    declared = [e for e in description.entities if hasattr(e, "default")]
    assert [d.name for d in declared] == list(LAUNCH_ARGUMENTS)
    (opaque,) = [e for e in description.entities if hasattr(e, "function")]
    run = lambda **kw: opaque.function(SimpleNamespace(   # noqa: E731
        launch_configurations={d.name: d.default for d in declared} | kw))
    (node,) = run(**ROBOT_ARGS)
    expected = follower_launch(ROBOT_ARGS)
    assert (node.package, node.executable, node.name, node.namespace) == (
        "formation_ctrl", "follower", "follower", "/tb2")
    assert node.parameters == [expected.parameters] and node.remappings == expected.remappings
    assert node.on_exit                                       # the follower's exit ends it
    log, stop = run(slot="behind")
    assert "slot" in log.msg and type(stop).__name__ == "Shutdown"


# --------------------------------------------------------------------------------------------
# the real ros2 launch

@pytest.fixture(scope="module")
def ros2():
    command, how = ros2_command()
    if command is None:
        pytest.skip(how)
    return command


def _ros2(ros2: list[str], *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([*ros2, *args], env=ros2_env(), capture_output=True, text=True,
                          timeout=timeout)


def _until(ros2: list[str], args: tuple[str, ...], expect: str, deadline: float) -> str:
    """Run ``ros2 args`` until its output contains ``expect`` (discovery takes a moment)."""
    out = ""
    while time.monotonic() < deadline:
        done = _ros2(ros2, *args)
        out = done.stdout + done.stderr
        if expect in out:
            return out
    raise AssertionError(f"ros2 {' '.join(args)}: no {expect!r} in time; last output:\n{out}")


def _in_background(checks: dict[str, Callable[[], str]]) -> Callable[[], dict[str, str]]:
    """Start each check in a thread of its own (a ``ros2`` command line takes seconds to start:
    they run while the robots drive); the returned function waits for them and gives each
    check's output, or raises the first check's error."""
    pool = ThreadPoolExecutor(max_workers=len(checks))
    futures = {name: pool.submit(check) for name, check in checks.items()}

    def results() -> dict[str, str]:
        try:
            return {name: future.result() for name, future in futures.items()}
        finally:
            pool.shutdown(wait=True)
    return results


class ScriptedRobots:
    """The leader's odometry (a nav2 drive: 0.3 m/s, a 90 deg turn in place at 1 rad/s, on) and
    the follower robot's own odometry, integrated from the Twist commands it publishes, both
    at 20 Hz in ``odom`` (stamps from the system clock)."""

    def __init__(self) -> None:
        import rclpy
        import rclpy.executors
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.qos import qos_profile_sensor_data
        self.rclpy, self.Odometry = rclpy, Odometry
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("scripted_robots", context=self.context)
        self.leader_pub = self.node.create_publisher(Odometry, "/tb1/odom", qos_profile_sensor_data)
        self.own_pub = self.node.create_publisher(Odometry, "/tb2/odom", 10)
        self.node.create_subscription(Twist, "/tb2/cmd_vel", self._command, 10)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.leader = np.array([0.0, 0.0, 0.0])
        self.own = np.array([-1.0, 0.0, 0.0])
        self.command = (0.0, 0.0)
        self.commands: list[tuple[float, float]] = []

    def _command(self, msg) -> None:
        self.command = (msg.linear.x, msg.angular.z)
        self.commands.append(self.command)

    def _publish(self, pub, state: np.ndarray, stamp) -> None:
        msg = self.Odometry()
        msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, "odom", "base_footprint"
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(state[0]), float(state[1])
        msg.pose.pose.orientation.z = math.sin(state[2] / 2)
        msg.pose.pose.orientation.w = math.cos(state[2] / 2)
        pub.publish(msg)

    def run(self, n_commands: int, timeout: float, dt: float = 0.05) -> None:
        """Drive both (wall clock: the follower runs on it) until ``n_commands`` commands came
        back, or ``timeout`` s passed."""
        start = time.monotonic()
        next_step = start
        while len(self.commands) < n_commands and (now := time.monotonic()) - start < timeout:
            t = now - start
            u, r = (0.0, 1.0) if 3.0 <= t < 3.0 + math.pi / 2 else (0.3, 0.0)
            self.leader += dt * np.array([u * math.cos(self.leader[2]),
                                          u * math.sin(self.leader[2]), r])
            v, w = self.command
            self.own += dt * np.array([v * math.cos(self.own[2]), v * math.sin(self.own[2]), w])
            stamp = self.node.get_clock().now().to_msg()
            self._publish(self.leader_pub, self.leader, stamp)
            self._publish(self.own_pub, self.own, stamp)
            next_step += dt
            while (left := next_step - time.monotonic()) > 0:       # commands meanwhile
                self.executor.spin_once(timeout_sec=left)

    def wait_for_follower(self, deadline: float) -> None:
        """Spin until the follower's command publisher and odometry subscription are in the
        graph (the node has declared its parameters: it builds them first)."""
        while (self.node.count_publishers("/tb2/cmd_vel") < 1
               or self.node.count_subscribers("/tb2/odom") < 1):
            assert time.monotonic() < deadline, "the launched follower did not come up"
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def test_ros2_launch_starts_a_follower_that_commands_within_its_class(ros2, tmp_path):
    cls = load_vehicle_class("diff_drive")
    args = [f"{k}:={v}" for k, v in ROBOT_ARGS.items()]
    launch = subprocess.Popen([*ros2, "launch", "formation_ctrl", "follower.launch.py", *args],
                              env=ros2_env({"ROS_LOG_DIR": str(tmp_path)}),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              start_new_session=True)
    robots = None
    try:
        deadline = time.monotonic() + 60.0
        robots = ScriptedRobots()
        robots.wait_for_follower(deadline)
        deadline = time.monotonic() + 60.0
        # the class's limit, the robot's frame and the command topic, as a user checks them
        # (the mapping of every argument is tested above without ROS), while the robots drive
        checks = {name: (lambda args=args, expect=expect: _until(ros2, args, expect, deadline))
                  for name, args, expect in (
                      ("speed", ("param", "get", "--no-daemon", "/tb2/follower", "limits.speed"),
                       f"Double value is: {cls.follower_max_speed()}"),
                      ("frame", ("param", "get", "--no-daemon", "/tb2/follower", "frame_id"),
                       "String value is: odom"),
                      ("info", ("topic", "info", "--no-daemon", "/tb2/cmd_vel"),
                       "Publisher count: 1"))}
        outputs = _in_background(checks)
        robots.run(120, timeout=60.0)      # 6 s of commands at 20 Hz: the turn and after
        assert "geometry_msgs/msg/Twist" in outputs()["info"]
    finally:
        if robots is not None:
            robots.close()
        os.killpg(launch.pid, signal.SIGINT)
        log = launch.communicate(timeout=30)[0]
    assert launch.returncode == 0, log
    commands = np.array(robots.commands)
    assert len(commands) >= 120, log
    assert np.all(np.isfinite(commands))
    assert np.abs(commands[:, 0]).max() <= cls.follower_max_speed() + 1e-9
    assert np.abs(commands[:, 1]).max() <= cls.follower_max_yaw_rate() + 1e-9
    assert commands[:, 0].max() > 0.2                # it drove after the leader
    assert np.hypot(*(robots.own[:2] - robots.leader[:2])) < 2.0, (robots.own, robots.leader)
    assert "Traceback" not in log

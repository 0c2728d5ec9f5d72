"""Pose and command adapters of the follower node (formation_ctrl.ros.adapters).

Unit tests of each conversion, then over DDS (loopback): one follower per input message type,
fed by an outside rclpy publisher of the test process using ROS's default QoS (reliable,
volatile, depth 10) and sensor-data QoS (best effort); its command must reach a subscriber with
ROS's default QoS. The followers run with their default QoS (best effort, volatile readers).
"""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

from formation_ctrl.pose import from_planar
from formation_ctrl.ros import adapters

from dds_util import BIN, RosProbe, private_env

DT_NS = 10_000_000
SPEED = 25.0                     # m/s, leader along +x; the follower 10 m behind
HAS_TF2 = True
try:
    import tf2_msgs.msg  # noqa: F401
except ImportError:             # not among the registry's ROS 2 wheels
    HAS_TF2 = False


# --- conversions (no DDS) --------------------------------------------------------------------
def _stamp(ns: int) -> NS:
    return NS(sec=ns // 10**9, nanosec=ns % 10**9)


def _pose(v) -> NS:
    return NS(position=NS(x=v[0], y=v[1], z=v[2]),
              orientation=NS(x=v[3], y=v[4], z=v[5], w=v[6]))


POSE = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.6, 0.8])


def test_pose_stamped_to_sample():
    msg = NS(header=NS(stamp=_stamp(1_500_000_000), frame_id="map"), pose=_pose(POSE))
    ((ns, frame, pose),) = adapters.from_pose_stamped(msg)
    assert (ns, frame) == (1_500_000_000, "map") and np.array_equal(pose, POSE)


def test_pose_with_covariance_to_sample():
    msg = NS(header=NS(stamp=_stamp(7), frame_id="map"),
             pose=NS(pose=_pose(POSE), covariance=[0.1] * 36))
    ((ns, frame, pose),) = adapters.from_pose_with_covariance(msg)
    assert (ns, frame) == (7, "map") and np.array_equal(pose, POSE)


def test_odometry_to_sample():
    msg = NS(header=NS(stamp=_stamp(2 * 10**9 + 5), frame_id="map"), child_frame_id="base_link",
             pose=NS(pose=_pose(POSE), covariance=[0.0] * 36), twist=NS())
    ((ns, frame, pose),) = adapters.from_odometry(msg)
    assert (ns, frame) == (2 * 10**9 + 5, "map") and np.array_equal(pose, POSE)


def _transform(parent: str, child: str, ns: int, v) -> NS:
    return NS(header=NS(stamp=_stamp(ns), frame_id=parent), child_frame_id=child,
              transform=NS(translation=NS(x=v[0], y=v[1], z=v[2]),
                           rotation=NS(x=v[3], y=v[4], z=v[5], w=v[6])))


def test_tf_takes_only_the_direct_transform_of_the_pair():
    other = np.array([9.0, 9.0, 9.0, 0.0, 0.0, 0.0, 1.0])
    msg = NS(transforms=[_transform("map", "odom", 1, other),          # wrong child
                         _transform("odom", "base_link", 2, other),    # wrong parent: no chain
                         _transform("/map", "base_link", 3, POSE)])    # leading '/' tolerated
    ((ns, frame, pose),) = adapters.from_tf(msg, "map", "base_link")
    assert (ns, frame) == (3, "map") and np.array_equal(pose, POSE)
    assert adapters.from_tf(NS(transforms=msg.transforms[:2]), "map", "base_link") == []


def test_pose_input_topics_and_types():
    own = {k: adapters.pose_input(k, None) for k in adapters.POSE_TYPES}
    ref = {k: adapters.pose_input(k, "leader") for k in adapters.POSE_TYPES}
    assert [own[k].topic for k in adapters.POSE_TYPES] == ["pose", "pose", "odom", "/tf"]
    assert [ref[k].topic for k in adapters.POSE_TYPES] == [
        "/leader/pose", "/leader/pose", "/leader/odom", "/tf"]
    assert own["Odometry"].type_name == "nav_msgs/msg/Odometry"
    assert own["tf"].type_name == "tf2_msgs/msg/TFMessage"
    assert adapters.command_type("Twist") == "geometry_msgs/msg/Twist"
    assert adapters.command_type("TwistStamped") == "geometry_msgs/msg/TwistStamped"


@pytest.mark.parametrize("call, words", [
    (lambda: adapters.pose_input("Pose", None), ("pose_type", "PoseStamped")),
    (lambda: adapters.pose_input("tf", None, ("map", "map")), ("frame pair",)),
    (lambda: adapters.frame_pair(["map"], "pose_frame_pair"), ("pose_frame_pair",)),
    (lambda: adapters.command_type("Wrench"), ("cmd_type", "Twist"))])
def test_bad_adapter_parameters_name_the_parameter(call, words):
    with pytest.raises(adapters.AdapterError) as err:
        call()
    assert all(w in str(err.value) for w in words)


# --- over DDS ------------------------------------------------------------------------------
# follower namespace -> (pose type for own and reference, cmd_type, extra parameters, remaps)
FOLLOWERS = {
    "fps": ("PoseStamped", "TwistStamped", {}, []),
    "fpwc": ("PoseWithCovarianceStamped", "Twist", {}, ["-r", "/leader/pose:=/leader/pose_cov"]),
    "fodom": ("Odometry", "TwistStamped", {}, []),
    "ftf": ("tf", "Twist", {"pose_frame_pair": ["map", "ftf/base_link"]}, []),
}
KINDS = [k for k in FOLLOWERS if HAS_TF2 or FOLLOWERS[k][0] != "tf"]


def _start(name: str, env: dict[str, str]) -> subprocess.Popen:
    """A follower of the v_shape scenario's f1 controller, real time (sync latest), default QoS."""
    from sim_world.cli.launch_specs import follower_params, params_file_text
    from sim_world.scenario import build_setup
    kind, cmd, extra, remaps = FOLLOWERS[name]
    params = follower_params(build_setup("v_shape"), "f1", "realtime")
    del params["qos_reliability"]                 # the node's default (best effort, volatile)
    params.update(pose_type=kind, reference_pose_type=kind, cmd_type=cmd,
                  delay_compensation=False, **extra)
    path = Path(tempfile.mkdtemp()) / f"{name}.yaml"
    path.write_text(params_file_text(f"/{name}/follower", params))
    return subprocess.Popen([str(BIN / "follower"), "--ros-args", "-r", f"__ns:=/{name}",
                             "-r", "__node:=follower", *remaps, "--params-file", str(path)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def dds():
    """(probe, {namespace: follower process}): every follower of KINDS, started at once."""
    env = private_env()
    procs = {name: _start(name, env) for name in KINDS}
    with RosProbe(env, name="outside") as probe:
        yield probe, procs
    for proc in procs.values():
        proc.terminate()
    for proc in procs.values():
        proc.wait(timeout=10)


def _message(kind: str, name: str, vehicle: str, ns: int, pose: np.ndarray):
    """A message of ``kind`` carrying ``pose`` of ``vehicle`` (map frame) at stamp ``ns``."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
    from nav_msgs.msg import Odometry

    from formation_ctrl.bag.messages import fill_pose
    stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
    if kind == "tf":
        from tf2_msgs.msg import TFMessage
        tf = TransformStamped()
        tf.header.stamp, tf.header.frame_id = stamp, "map"
        tf.child_frame_id = f"{vehicle}/base_link"
        t, r = tf.transform.translation, tf.transform.rotation
        t.x, t.y, t.z = (float(v) for v in pose[:3])
        r.x, r.y, r.z, r.w = (float(v) for v in pose[3:])
        return TFMessage(transforms=[tf])
    msg = {"PoseStamped": PoseStamped, "PoseWithCovarianceStamped": PoseWithCovarianceStamped,
           "Odometry": Odometry}[kind]()
    msg.header.stamp, msg.header.frame_id = stamp, "map"
    if kind == "Odometry":
        msg.child_frame_id = f"{vehicle}/base_link"
    fill_pose(msg, pose)
    return msg


def _topics(name: str) -> tuple[str, str]:
    """(reference topic, own topic) as the outside publisher sees them."""
    kind = FOLLOWERS[name][0]
    return {"PoseStamped": ("/leader/pose", f"/{name}/pose"),
            "PoseWithCovarianceStamped": ("/leader/pose_cov", f"/{name}/pose"),
            "Odometry": ("/leader/odom", f"/{name}/odom"), "tf": ("/tf", "/tf")}[kind]


@pytest.mark.parametrize("qos_name", ["default", "sensor_data"])
@pytest.mark.parametrize("name", KINDS)
def test_follower_commands_from_an_outside_publisher(dds, name, qos_name):
    """An ordinary publisher's poses of this type (either QoS) make the follower command."""
    from geometry_msgs.msg import Twist, TwistStamped
    from rclpy.qos import QoSProfile, qos_profile_sensor_data

    from formation_ctrl import ros as rc
    probe, procs = dds
    kind, cmd_type, _, _ = FOLLOWERS[name]
    qos = QoSProfile(depth=10) if qos_name == "default" else qos_profile_sensor_data
    msg_class = type(_message(kind, name, "leader", 0, from_planar([0.0, 0.0, 0.0])))
    ref_topic, own_topic = _topics(name)
    node = probe.node
    ref_pub = node.create_publisher(msg_class, ref_topic, qos)
    own_pub = ref_pub if own_topic == ref_topic else node.create_publisher(msg_class, own_topic, qos)
    got: list = []
    cmd_class = Twist if cmd_type == "Twist" else TwistStamped
    sub = node.create_subscription(cmd_class, f"/{name}/cmd_vel", got.append, QoSProfile(depth=10))
    try:
        assert probe.spin_until(lambda: ref_pub.get_subscription_count() >= 1
                                and own_pub.get_subscription_count() >= 1
                                and sub.get_publisher_count() >= 1, 30.0), \
            (name, procs[name].poll())
        steps = probe.__dict__.setdefault("steps", {})   # stamps keep increasing per follower
        step = steps.get(name, 0)
        for k in range(step, step + 300):          # best effort: resend until answered
            ns = k * DT_NS
            x = SPEED * k * DT_NS * 1e-9
            ref_pub.publish(_message(kind, name, "leader", ns, from_planar([x, 0.0, 0.0])))
            own_pub.publish(_message(kind, name, name, ns, from_planar([x - 10.0, 0.0, 0.0])))
            probe.spin_until(lambda: bool(got), 0.05)
            if got:
                break
        steps[name] = k + 1
        assert got, (name, qos_name, procs[name].poll())
        twist = rc.twist_from_msg(got[-1])
        assert twist.shape == (6,) and np.all(np.isfinite(twist)), twist
        if cmd_type == "TwistStamped":
            assert rc.stamp_ns(got[-1].header.stamp) % DT_NS == 0
    finally:
        node.destroy_subscription(sub)
        node.destroy_publisher(ref_pub)
        if own_pub is not ref_pub:
            node.destroy_publisher(own_pub)


@pytest.mark.skipif(not HAS_TF2, reason="tf2_msgs not installed")
def test_tf_subscription_has_upstream_jazzy_type_hash(dds):
    """The follower's /tf reader announces tf2_msgs/msg/TFMessage with Jazzy's RIHS01 hash (the
    vendored msg_defs/tf2_msgs of setup_env.sh included), so real /tf publishers match it."""
    from rosbags.typesys import Stores, get_typestore
    probe, procs = dds
    want = get_typestore(Stores.ROS2_JAZZY).hash_rihs01("tf2_msgs/msg/TFMessage")
    infos: list = []

    def found() -> bool:
        infos[:] = [i for i in probe.node.get_subscriptions_info_by_topic("/tf")
                    if i.node_namespace == "/ftf"]
        return bool(infos)
    assert probe.spin_until(found, 30.0), procs["ftf"].poll()
    assert {i.topic_type for i in infos} == {"tf2_msgs/msg/TFMessage"}
    assert {str(i.topic_type_hash) for i in infos} == {want}, infos


@pytest.mark.skipif(HAS_TF2, reason="tf2_msgs is installed")
def test_tf_without_tf2_msgs_is_one_clear_error():
    from sim_world.cli.launch_specs import follower_params, params_file_text
    from sim_world.scenario import build_setup
    params = follower_params(build_setup("v_shape"), "f1", "realtime")
    params.update(pose_type="tf")
    path = Path(tempfile.mkdtemp()) / "f1.yaml"
    path.write_text(params_file_text("/f1/follower", params))
    result = subprocess.run([str(BIN / "follower"), "--ros-args", "-r", "__ns:=/f1", "-r",
                             "__node:=follower", "--params-file", str(path)], env=private_env(),
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "tf2_msgs" in result.stderr and "Traceback" not in result.stderr

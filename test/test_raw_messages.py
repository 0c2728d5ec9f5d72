"""Raw publish and raw take of the DDS hot path (world, follower): the fixed-layout CDR of
:mod:`formation_ctrl.bag.codec` deserializes (rclpy) to exactly the message the nodes built
before (PoseStamped, Odometry, Clock, TwistStamped / DriveCommand / WrenchStamped,
FollowerStatus), and the follower's numpy decoding of a raw PoseStamped gives what the message
conversion gives. No DDS: serialization only.
"""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock

from formation_ctrl import bag as bagmod
from formation_ctrl import ros as rc
from formation_ctrl.bag import codec
from formation_ctrl.commands import command_kind
from formation_ctrl.nodes.follower_node import FollowerNode
from formation_ctrl.nodes.status_msg import status_cdr
from formation_ctrl.ros import adapters
from msg_defs.msg import DriveCommand, FollowerStatus
from sim_world.scenario import build_setup
from sim_world.world_node import WorldNode

RNG = np.random.default_rng(14)
STAMPS = [0, 10_000_000, 999_999_999, 1_000_000_000, 12_345_678_901]
FRAMES = ["map", "", "m", "abc", "abcd", "f12/base_link"]


def _same(got, want) -> None:
    """Equal messages (repr: NaN fields compare equal, floats print round-trip exact)."""
    assert type(got) is type(want) and repr(got) == repr(want)


def _stamp(ns: int) -> Time:
    return rc.step_stamp(ns, 1)


def _poses(n: int = 4) -> list[np.ndarray]:
    out = [RNG.normal(size=7) * 100 for _ in range(n)]
    return out + [np.array([-0.0, 1e-300, -1e300, 0.0, 0.0, np.sin(0.3), np.cos(0.3)])]


@pytest.mark.parametrize("frame", FRAMES)
def test_pose_stamped(frame):
    for ns in STAMPS:
        for pose in _poses():
            msg = PoseStamped()          # as the world built it
            msg.header.stamp, msg.header.frame_id = _stamp(ns), frame
            rc.fill_pose(msg.pose, pose)
            _same(deserialize_message(codec.encode_pose_stamped(pose, ns, frame), PoseStamped),
                  msg)


@pytest.mark.parametrize("child", ["", "f1/base_link", "leader/base_link", "abc"])
def test_odometry(child):
    for ns, frame in zip(STAMPS, FRAMES):
        for pose in _poses(2):
            twist = RNG.normal(size=6)
            odom = Odometry()
            odom.header.stamp, odom.header.frame_id = _stamp(ns), frame
            odom.child_frame_id = child
            rc.fill_pose(odom.pose.pose, pose)
            rc.fill_twist(odom.twist.twist, twist)
            raw = codec.encode_odometry(pose, twist, ns, frame, child)
            _same(deserialize_message(raw, Odometry), odom)


def test_clock():
    for ns in STAMPS:
        _same(deserialize_message(codec.encode_clock(ns), Clock), Clock(clock=_stamp(ns)))


@pytest.mark.parametrize("kind,cls", [("twist", TwistStamped), ("drive", DriveCommand),
                                      ("wrench", WrenchStamped)])
def test_commands(kind, cls):
    """encode_command as the follower publishes it == the message it filled before."""
    ck = command_kind(kind)
    for ns in STAMPS:
        cmd = RNG.normal(size=6)
        speed = float(RNG.normal())
        msg = cls()
        msg.header.stamp, msg.header.frame_id = _stamp(ns), "f1/base_link"
        ck.fill(msg, cmd)
        if hasattr(msg, "speed"):
            msg.speed = speed
        raw = codec.encode_command(kind, cmd, ns, "f1/base_link", speed=speed)
        _same(deserialize_message(raw, cls), msg)
        for data in (raw, bytes(serialize_message(msg))):    # the world's raw take
            got_ns, got = codec.decode_command(kind, data)
            assert got_ns == ns and np.array_equal(got, ck.read(msg))
    twist = RNG.normal(size=6)
    msg = TwistStamped()
    msg.header.stamp, msg.header.frame_id = _stamp(5), "base_link"
    rc.fill_twist(msg, twist)
    _same(deserialize_message(codec.encode_twist_stamped(twist, 5), TwistStamped), msg)


def _old_status(status: dict, vehicle: str, ns: int) -> FollowerStatus:
    """The FollowerStatus the follower built before (status_msg.status_message)."""
    msg = FollowerStatus()
    bagmod.fill_status(msg, {**status, "vehicle": vehicle})
    msg.header.stamp, msg.header.frame_id = _stamp(ns), rc.MAP_FRAME
    return msg


def _statuses() -> list[dict]:
    """Statuses of real controllers (several schemes), faulted ones and edge cases."""
    out = []
    for scenario in ("v_shape", "hexagon_3d", "hexagon_safe", "v_shape_multibody",
                     "v_shape_multibody_fully_actuated"):
        setup = build_setup(scenario)
        out += [setup.make_controller(f).status() for f in setup.follower_names[:2]]
    base = dict(out[0])
    out.append({**base, "fault": True, "fault_reason": "leader-term estimate 5.9e+04 beyond "
                "1000", "fault_trips": 3, "missed_inputs": 2**32 - 1, "leader_stale": True})
    out.append({})
    out.append({"formation_error": [1.0], "leader_term_estimate": np.array([np.nan, -0.0]),
                "leader_term_true": [], "commanded": {"kind": "virtual_leader",
                                                      "reference": ["vl1", "vl2"],
                                                      "offset": [1.0, 2.0, 3.0]},
                "controller": "é/ü", "safety_correction": 1e-310})
    return out


def test_follower_status():
    for status in _statuses():
        for vehicle in ("f1", "f12", "abc", "abcd"):
            for ns in STAMPS[::2]:
                raw = status_cdr(status, vehicle, ns)
                _same(deserialize_message(raw, FollowerStatus), _old_status(status, vehicle, ns))
                # and byte-identical to the rosbags serialization (zero padding)
                assert raw == bytes(bagmod.typestore().serialize_cdr(
                    bagmod.make_status({**status, "vehicle": vehicle}, ns), bagmod.STATUS_TYPE))
    with pytest.raises(bagmod.BagError, match="unknown FollowerStatus"):
        status_cdr({"no_such_field": 1}, "f1", 0)


def test_raw_pose_take_decodes_like_the_message():
    pose_input = adapters.pose_input("PoseStamped", "leader")
    assert pose_input.raw and not adapters.pose_input("Odometry", None).raw
    for ns, frame in zip(STAMPS, FRAMES):
        for pose in _poses(2):
            msg = PoseStamped()
            msg.header.stamp, msg.header.frame_id = _stamp(ns), frame
            rc.fill_pose(msg.pose, pose)
            ((want_ns, want_frame, want),) = adapters.from_pose_stamped(msg)
            for raw in (bytes(serialize_message(msg)), codec.encode_pose_stamped(pose, ns, frame)):
                ((got_ns, got_frame, got),) = pose_input.convert(raw)
                assert (got_ns, got_frame) == (want_ns, want_frame) == (ns, frame)
                assert got.dtype == want.dtype and np.array_equal(got.view(np.uint64),
                                                                  want.view(np.uint64))
                assert got.flags.writeable


def test_raw_pose_take_falls_back_for_another_encapsulation():
    """A big-endian writer (other DDS implementations may be): rclpy deserializes it (follower
    poses, world commands)."""
    pose = np.array([1.5, -2.0, 0.25, 0.0, 0.0, 0.6, 0.8])
    big = bytes(bagmod.typestore().serialize_cdr(bagmod.make_pose_stamped(pose, 7, "map"),
                                                 bagmod.POSE_TYPE, little_endian=False))
    with pytest.raises(bagmod.BagError):
        codec.decode_header_doubles(big, 7)
    with pytest.raises(bagmod.BagError):
        codec.decode_header_doubles(codec.encode_pose_stamped(pose, 7)[:40], 7)
    own = adapters.pose_input("PoseStamped", None)
    ((ns, frame, got),) = FollowerNode._samples(own, own.msg_class(), big)
    assert (ns, frame) == (7, "map") and np.array_equal(got, pose)
    twist = np.arange(6.0) - 2.5
    big = bytes(bagmod.typestore().serialize_cdr(bagmod.make_twist_stamped(twist, 9, "f1"),
                                                 bagmod.TWIST_TYPE, little_endian=False))
    world = NS(command=command_kind("twist"), cmd_type=TwistStamped)
    ns, got = WorldNode._read_command(world, big)
    assert ns == 9 and np.array_equal(got, twist)


def test_status_period():
    """Every step by default; with a period only when due, a fault at once, and its end."""
    def node(period_s: float) -> NS:
        return NS(status_period_ns=round(period_s * 1e9), _status_stamp=None,
                  _status_fault=False)

    every = node(0.0)
    assert all(FollowerNode._status_due(every, k * 10_000_000, False) for k in range(50))
    slow = node(0.05)
    sent = [k for k in range(30) if FollowerNode._status_due(slow, k * 10_000_000,
                                                             12 <= k <= 13)]
    assert sent == [0, 5, 10, 12, 13, 14, 19, 24, 29]


def test_standard_definitions_match_the_typestore():
    """The embedded standard messages the status encoder knows without loading the typestore."""
    store = bagmod.typestore()
    for msgtype in codec._STANDARD:
        assert codec._fielddefs(msgtype) == list(store.fielddefs[msgtype][1]), msgtype

"""A follower node wires its runtime's input checks and stale-leader watchdog (real process over
DDS, loopback): the policies themselves (every kind of bad input, brake, resume, start wait,
delay compensation) are unit-tested without DDS in test_follower_runtime.py.

The test plays the world: it publishes the leader's and the follower's poses with step stamps
and waits for the command answering each own pose (lockstep with the node, no sleeps).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.pose import from_planar
from sim_world.cli.launch_specs import follower_params
from sim_world.scenario import build_setup

from dds_util import RosProbe, private_env, start_follower
from support.scripted import DT, DT_NS, MiniWorld, bad_pose, straight


@pytest.fixture(params=["realtime"])
def follower(request):
    """(publish(k, leader_pose or None, own_pose, **tweaks) -> (cmd, status) or None) of f1."""
    from geometry_msgs.msg import PoseStamped, TwistStamped

    from formation_ctrl import ros as rc
    from msg_defs.msg import FollowerStatus
    env = private_env()
    params = follower_params(build_setup("v_shape"), "f1", request.param)
    params["delay_compensation"] = False   # this test is the world, stepping faster than real time
    proc = start_follower("f1", params, env)
    with RosProbe(env, name="world") as probe:      # it plays the world
        leader_pub = probe.node.create_publisher(PoseStamped, "/leader/pose", rc.DATA_QOS)
        own_pub = probe.node.create_publisher(PoseStamped, "/f1/pose", rc.DATA_QOS)
        got: dict[int, list] = {}
        probe.node.create_subscription(
            TwistStamped, "/f1/cmd_vel",
            lambda m: got.setdefault(rc.stamp_ns(m.header.stamp), [None, None]).__setitem__(0, m),
            rc.CONTROL_QOS)
        probe.node.create_subscription(
            FollowerStatus, "/f1/status",
            lambda m: got.setdefault(rc.stamp_ns(m.header.stamp), [None, None]).__setitem__(1, m),
            rc.CONTROL_QOS)
        assert probe.spin_until(lambda: own_pub.get_subscription_count() >= 1
                                and leader_pub.get_subscription_count() >= 1
                                and probe.node.count_publishers("/f1/status") >= 1, 20.0)

        def message(k: int, pose: np.ndarray, frame: str = "map", stamp_ns: int | None = None):
            msg = PoseStamped()
            msg.header.stamp = rc.step_stamp(stamp_ns if stamp_ns is not None else k * DT_NS, 1)
            msg.header.frame_id = frame
            rc.fill_pose(msg.pose, pose)
            return msg

        def publish(k, leader, own, own_frame="map", own_stamp=None, expect=True):
            for msg in (leader if isinstance(leader, list) else [leader]):
                if msg is not None:
                    leader_pub.publish(msg if not isinstance(msg, np.ndarray) else message(k, msg))
            own_pub.publish(message(k, own, own_frame, own_stamp))
            stamp = own_stamp if own_stamp is not None else k * DT_NS
            if not expect:
                return None
            assert probe.spin_until(lambda: stamp in got and None not in got[stamp], 10.0), k
            cmd, status = got[stamp]
            return np.array([cmd.twist.linear.x, cmd.twist.angular.z]), status

        publish.message = message
        yield publish
    proc.terminate()
    proc.wait(timeout=10)


def test_stale_leader_brakes_and_resumes_smoothly(follower):
    world = MiniWorld()
    for k in range(150):                           # pre-init and the first second of following
        cmd, status = follower(k, world.leader(k), from_planar(world.own))
        assert not status.leader_stale
        world.step(cmd[0], cmd[1])
    speed_before = cmd[0]
    assert speed_before > 5.0
    speeds, stale_at = [], None
    for k in range(150, 250):                      # the leader falls silent for 1 s
        cmd, status = follower(k, None, from_planar(world.own))
        world.step(cmd[0], cmd[1])
        speeds.append(cmd[0])
        if status.leader_stale and stale_at is None:
            stale_at = k
    assert stale_at is not None and (stale_at - 149) * DT <= 0.5   # braking starts within 0.5 s
    braking = np.array(speeds[stale_at - 150:])
    assert np.all(np.diff(braking) <= 1e-12)                        # monotonic deceleration
    assert braking[-1] <= max(0.0, speeds[stale_at - 150] - 3.0 * DT * (len(braking) - 1)) + 1e-9
    resumed = []
    for k in range(250, 400):                      # the leader is back
        cmd, status = follower(k, world.leader(k), from_planar(world.own))
        world.step(cmd[0], cmd[1])
        assert not status.leader_stale
        resumed.append(cmd[0])
    assert np.max(np.diff([braking[-1]] + resumed)) <= 3.0 * DT + 1e-9   # no jump on resume
    assert np.all(np.isfinite(resumed)) and max(resumed) <= 60.0


@pytest.mark.parametrize("follower", ["lockstep"], indirect=True)
@pytest.mark.parametrize("bad", ["nan", "frame", "backwards"])   # value, header, stamp wiring
def test_bad_leader_input_is_rejected_and_command_stays_bounded(follower, bad):
    for k in range(30):
        cmd, status = follower(k, *straight(k))
    leader, own = straight(30)
    bad_leader, stamp, frame = bad_pose(bad, leader, 30, DT_NS)
    msg = follower.message(30, bad_leader, frame, stamp)
    # lockstep: the step waits for a leader pose of its stamp, so the bad one (sent first, same
    # topic, reliable: in order) is certainly processed before the good one that releases it
    cmd, status = follower(30, [msg, leader], own)
    assert status.input_rejected and status.missed_inputs >= 1
    assert np.all(np.isfinite(cmd)) and 0.0 <= cmd[0] <= 60.0 and abs(cmd[1]) <= 1.0
    for k in range(31, 40):                       # and it carries on normally
        cmd, status = follower(k, *straight(k))
        assert not status.input_rejected and np.all(np.isfinite(cmd))


@pytest.mark.parametrize("follower", ["lockstep"], indirect=True)
def test_bad_own_pose_is_skipped(follower):
    for k in range(10):
        follower(k, *straight(k))
    leader, own = straight(10)
    own[0] = math.nan
    follower(10, leader, own, expect=False)
    cmd, status = follower(11, *straight(11))     # the next good pose is answered
    assert status.input_rejected and np.all(np.isfinite(cmd))

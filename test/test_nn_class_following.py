"""The NN follower behind a vehicle of a class (formation_ctrl.schemes.nn_leader_follower, preset
precise with the class's parameters, robot_params): slots on the leader's path, the leader's
motion bounded by its class, backing up in a slot hold. ROS-free, kinematic follower."""

from __future__ import annotations

import math

import numpy as np

from formation_ctrl.pose import from_planar
from formation_ctrl.schemes.nn_leader_follower.controller import (
    NNAdaptiveController,
    robot_params,
)
from formation_ctrl.slots import DISTANCE_BEARING, PATH_OFFSET, formation_geometry
from formation_ctrl.vehicle_class import load_vehicle_class

from support import scripted

DD = load_vehicle_class("diff_drive")
DT = 1.0 / DD.pose_rate[1]


def drive(segments: list[tuple[float, float, float]]) -> np.ndarray:
    """Leader poses from (0, 0, 0) every DT (:func:`support.scripted.drive`)."""
    return scripted.drive(segments, dt=DT)


def follow(slot_kind: str, leader: np.ndarray, offset=(-1.0, 0.0)) -> tuple[np.ndarray, list]:
    """One follower with the robot parameters of a diff_drive (:func:`robot_params`) behind
    scripted leader poses, its unicycle integrated with the commands; (own states, statuses)."""
    ctrl = NNAdaptiveController(robot_params("f1", DD, offset, slot_kind))

    def command(k: int, lead: np.ndarray, own: tuple) -> tuple[np.ndarray, dict]:
        return ctrl.step(k * DT, from_planar(lead)[None, :], from_planar(own)), ctrl.status()
    start = (leader[0, 0] + offset[0], leader[0, 1] + offset[1], leader[0, 2])
    return scripted.follow_kinematically(command, leader, start, DT)


def test_a_path_slot_stands_while_the_leader_turns_in_place_and_the_evaluation_agrees():
    """2 m east at 0.35 m/s, a 90 deg turn in place at 1 rad/s, 2 m north: the rigid slot 1 m
    behind sweeps at 1 m/s (the follower cannot: 0.6 m off), the path slot stands and the
    follower with it; the status says PATH_OFFSET and its position error is the evaluation's
    (formation_geometry of the same poses)."""
    leader = drive([(2.0 / 0.35, 0.35, 0.0), (math.pi / 2, 0.0, 1.0), (2.0 / 0.35, 0.35, 0.0)])
    start = round(2.0 / 0.35 / DT)
    turning = slice(start + 10, start + round(math.pi / 2 / DT))
    own, statuses = follow("path", leader)
    _, rigid_statuses = follow("rigid", leader)
    assert {s["commanded"]["kind"] for s in statuses} == {PATH_OFFSET}
    assert {s["commanded"]["kind"] for s in rigid_statuses} == {DISTANCE_BEARING}
    err = np.array([s["position_error"] for s in statuses])
    rigid_err = np.array([s["position_error"] for s in rigid_statuses])
    assert np.abs(np.diff(own[turning, :2], axis=0)).max() < 0.005      # stands (m/step)
    assert err[turning].max() < 0.08 and rigid_err[turning].max() > 0.4   # 0.073: the stop's lag
    assert err[-25:].max() < 0.05                                        # on the path again
    spec = np.zeros((len(leader), 7))
    spec[:, 0] = PATH_OFFSET
    spec[:, 4:6] = statuses[0]["commanded"]["offset"][:2]
    refs = np.stack([from_planar(p) for p in leader])[:, None, :]
    geo = formation_geometry(spec[:, 0], spec, refs, np.stack([from_planar(p) for p in own]))
    assert np.allclose(geo["e_norm"], err, atol=1e-9)


def test_a_stop_is_not_estimated_as_a_reversal():
    """A leader braking from 0.35 m/s to a stop at 2.5 m/s^2 with 2 cm / 0.01 rad pose noise:
    the estimated leader velocity stays along its heading and never backs up faster than the
    class backs up (0.05 m/s); the follower (which overshoots its slot a little and backs into
    it) never backs faster than that and has no heading flip."""
    rng = np.random.default_rng(4)
    leader = drive([(2.0, 0.35, 0.0)] + [(DT, 0.35 - 2.5 * DT * (k + 1), 0.0) for k in range(7)]
                   + [(4.0, 0.0, 0.0)])
    noisy = leader + rng.normal(0.0, [0.02, 0.02, 0.01], leader.shape)
    noisy[:5] = leader[:5]
    own, statuses = follow("rigid", noisy)
    motion = np.array([s["reference_motion_estimate"] for s in statuses])
    yaw = noisy[:, 2]
    surge = motion[:, 0] * np.cos(yaw) + motion[:, 1] * np.sin(yaw)
    lateral = -motion[:, 0] * np.sin(yaw) + motion[:, 1] * np.cos(yaw)
    assert surge.min() >= -DD.max_reverse_speed - 1e-9
    assert np.abs(lateral).max() < 0.02          # the estimate's heading vs the measured one
    assert min(s["commanded_speed"] for s in statuses) >= -DD.max_reverse_speed - 1e-9
    assert not any(s["heading_flip"] for s in statuses[100:])


def test_a_follower_holding_its_slot_backs_up_with_a_reversing_leader():
    """2 m east, stop, back up 0.5 m at the class's 0.05 m/s: the follower in its slot hold
    backs up too (negative surge, never beyond 0.05 m/s) and stays within 0.1 m of its slot."""
    leader = drive([(2.0 / 0.35, 0.35, 0.0), (1.0, 0.0, 0.0), (10.0, -0.05, 0.0)])
    own, statuses = follow("path", leader)
    u = np.array([s["commanded_speed"] for s in statuses])
    err = np.array([s["position_error"] for s in statuses])
    backing = slice(round((2.0 / 0.35 + 3.0) / DT), None)
    assert u.min() >= -DD.max_reverse_speed - 1e-9 and u[backing].min() < -0.02
    assert err[backing].max() < 0.1

"""The path-following slot (FormationSpec PATH_OFFSET, formation_ctrl.leader_path) against
analytic paths: a straight line, a circle arc, a 90 deg corner, a leader turning in place,
reversing, standing with pose noise; and the evaluation's geometry of the kind."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.leader_path import LeaderPath, path_slot_series
from formation_ctrl.slots import BODY_OFFSET, PATH_OFFSET, body_offset_slot, formation_geometry

from support.scripted import drive

DT = 0.02


def turn(angle: float, rate: float = 1.0) -> tuple[float, float, float]:
    """A segment turning in place by ``angle`` (rad) at about ``rate`` (rad/s), whole steps."""
    n = round(abs(angle) / rate / DT)
    return n * DT, 0.0, angle / (n * DT)


def slots_of(leader: np.ndarray, offset, **kw) -> np.ndarray:
    return path_slot_series(leader, np.tile(offset, (len(leader), 1)), **kw)[0]


def distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (m) of each point to a polyline."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    best = np.full(len(points), np.inf)
    for p0, d in zip(a, ab):
        t = np.clip(((points - p0) @ d) / max(d @ d, 1e-18), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (p0 + t[:, None] * d), axis=1))
    return best


def test_on_a_straight_line_the_path_slot_is_the_rigid_slot_from_the_first_pose():
    leader = drive([(10.0, 0.5, 0.0)], start=(1.0, 2.0, 0.3))
    for offset in ([-1.0, 0.0], [-1.0, 0.7], [-0.7, -0.5], [0.0, 0.4]):
        rigid = body_offset_slot(leader, np.array(offset))
        assert np.abs(slots_of(leader, offset) - rigid).max() < 1e-9, offset


@pytest.mark.parametrize("lateral", [0.0, 0.3, -0.3])
def test_on_a_circle_the_slot_is_on_the_arc_behind_the_leader(lateral):
    """Radius 2 m at 0.5 m/s: the slot s = 1 m behind by arc length, y to the left (towards the
    centre), i.e. on the circle of radius R - y at the angle s / R behind; within the chord error
    of the polyline (min_step^2 / 8R = 1.4 mm with the default 0.15 m)."""
    radius, u, s = 2.0, 0.5, 1.0
    leader = drive([(20.0, u, u / radius)])
    slots = slots_of(leader, [-s, lateral])
    theta = leader[:, 2] - s / radius
    expected = np.stack([(radius - lateral) * np.sin(theta),
                         radius - (radius - lateral) * np.cos(theta)], -1)
    moved = np.cumsum(np.r_[0.0, np.full(len(leader) - 1, u * DT)]) > s + 0.6   # window on the arc
    assert np.abs(slots[moved] - expected[moved]).max() < 2.5e-3
    fine = slots_of(leader, [-s, lateral], min_step=0.01)
    assert np.abs(fine[moved] - expected[moved]).max() < 1e-4


def test_at_a_corner_the_slot_stays_on_the_path_and_moves_no_faster_than_the_leader():
    """East 3 m, turn 90 deg in place, north 3 m (a robot at a corridor corner)."""
    leader = drive([(6.0, 0.5, 0.0), turn(math.pi / 2), (6.0, 0.5, 0.0)])
    step = np.r_[0.0, np.linalg.norm(np.diff(leader[:, :2], axis=0), axis=1)]
    poly = np.array([[-5.0, 0.0], [3.0, 0.0], [3.0, 3.0]])
    on_path = slots_of(leader, [-1.0, 0.0])
    assert distance_to_polyline(on_path, poly).max() < 1e-9     # the turn fixed the corner
    moved = np.r_[0.0, np.linalg.norm(np.diff(on_path, axis=0), axis=1)]
    assert np.all(moved <= step + 1e-9)
    assert on_path[-1] == pytest.approx([3.0, 2.0], abs=1e-9)
    # aside: |y| from the path (rounded over 2 w), no faster than |u| (1 + sqrt(2) |y| / w)
    y, w = 0.5, 0.5
    aside = slots_of(leader, [-1.0, y], smoothing=w)
    moved = np.r_[0.0, np.linalg.norm(np.diff(aside, axis=0), axis=1)]
    assert np.all(moved <= step * (1.0 + math.sqrt(2.0) * y / w) + 1e-9)
    assert moved.max() > step.max()                       # the outer slot does speed up
    assert distance_to_polyline(aside, poly).max() < y + 1e-9
    assert aside[-1] == pytest.approx([3.0 - y, 2.0], abs=1e-9)


def test_a_leader_turning_in_place_leaves_its_path_slots_standing():
    """Stop, turn a full circle at 1 rad/s: the rigid slot 1 m behind sweeps at 1 m/s (a
    TurtleBot follower does 0.26), the path slot does not move."""
    leader = drive([(4.0, 0.5, 0.0), turn(2 * math.pi), (2.0, 0.5, 0.0)])
    turning = slice(round(4.0 / DT) + 1, round(4.0 / DT) + round(2 * math.pi / DT))
    for offset in ([-1.0, 0.0], [-1.0, 0.5], [-0.2, -0.3]):
        path = slots_of(leader, offset)
        assert np.abs(np.diff(path[turning], axis=0)).max() < 1e-12, offset
    rigid = body_offset_slot(leader, np.array([-1.0, 0.0]))
    assert np.linalg.norm(np.diff(rigid[turning], axis=0), axis=1).max() / DT \
        == pytest.approx(1.0, rel=1e-3)


def test_after_a_u_turn_in_place_the_slot_follows_the_leader_back():
    leader = drive([(6.0, 0.5, 0.0), turn(math.pi), (8.0, 0.5, 0.0)])
    slots = slots_of(leader, [-1.0, 0.0])
    assert np.abs(slots[:, 1]).max() < 1e-9                 # on the line, both ways
    assert slots[-1] == pytest.approx([3.0 - 4.0 + 1.0, 0.0], abs=1e-9)   # 1 m behind, east
    assert slots[:, 0].max() == pytest.approx(3.0, abs=1e-9)   # went to the turn, no further


def test_reversing_takes_the_path_back():
    """East 4 m, back up 1.5 m at 0.05 m/s (nav2's BackUp), drive on: the slot backs up with
    the leader, 1 m behind it on the line (in the leader's axes, never in front of it)."""
    leader = drive([(8.0, 0.5, 0.0), (30.0, -0.05, 0.0), (4.0, 0.5, 0.0)])
    slots = slots_of(leader, [-1.0, 0.0])
    assert np.abs(slots[:, 1]).max() < 1e-9
    assert np.abs(leader[:, 0] - slots[:, 0] - 1.0).max() < 1e-9


def test_a_standing_noisy_leader_does_not_make_its_slot_creep():
    """30 s standing with 2 cm / 0.01 rad noise at 50 Hz (nav2 odometry of a stopped robot):
    the slot stays where it was (within the noise), no arc length accumulates."""
    rng = np.random.default_rng(3)
    leader = drive([(4.0, 0.5, 0.0), (30.0, 0.0, 0.0)])
    noisy = leader + rng.normal(0.0, [0.02, 0.02, 0.01], leader.shape)
    slots = slots_of(noisy, [-1.0, 0.4])
    standing = slice(round(4.0 / DT) + 1, None)
    true_slot = np.array([2.0 - 1.0, 0.4])
    assert np.abs(slots[standing] - true_slot).max() < 0.1
    first, late = slots[standing][:round(5.0 / DT)], slots[-round(5.0 / DT):]
    assert np.linalg.norm(late.mean(axis=0) - first.mean(axis=0)) < 0.01


def test_history_is_bounded():
    path = LeaderPath(min_step=0.1, keep=3.0)
    for pose in drive([(200.0, 0.5, 0.05)]):
        path.update(pose)
    assert len(path.s) <= 3.0 / 0.1 + 3
    assert path.s_tip == pytest.approx(100.0, rel=1e-3)


def test_the_evaluation_places_path_slots_from_the_rows_alone():
    """formation_geometry of PATH_OFFSET rows: the slot of the path, errors in the path's axes;
    a follower on its path slot has zero error although it is far from the rigid slot."""
    leader = drive([(4.0, 0.5, 0.0), (3.0, 0.5, 0.5)])
    offset = [-1.0, 0.3]
    slots = slots_of(leader, offset)
    n = len(leader)
    poses = np.zeros((n, 7))
    poses[:, 6] = 1.0
    refs = np.zeros((n, 1, 7))
    refs[:, 0, :2] = leader[:, :2]
    refs[:, 0, 5], refs[:, 0, 6] = np.sin(leader[:, 2] / 2), np.cos(leader[:, 2] / 2)
    poses[:, :2] = slots
    spec = np.zeros((n, 7))
    spec[:, 4:6] = offset
    for kind, expect_zero in ((PATH_OFFSET, True), (BODY_OFFSET, False)):
        spec[:, 0] = kind
        g = formation_geometry(np.full(n, kind), spec, refs, poses)
        assert (g["e_norm"][-1] < 1e-9) == expect_zero
    spec[:, 0] = PATH_OFFSET
    poses[:, :2] = slots + 0.1 * np.stack([-np.sin(leader[:, 2]), np.cos(leader[:, 2])], -1)
    g = formation_geometry(np.full(n, PATH_OFFSET), spec, refs, poses)
    assert np.abs(g["e_lat"][:150] + 0.1).max() < 1e-9      # straight part: -0.1 m across


def test_a_leader_standing_on_its_anchor_jitters_its_tip_by_the_noise_only():
    """1.95 m east (13 path steps of 0.15 m: it stops on its anchor), then 20 s standing with
    2 cm / 0.01 rad noise: the tip's arc
    length moves with the noise along the heading (sigma 2 cm), not with the distance from the
    anchor, whose sign would follow the noisy heading (2.8 cm, a spread of 14 cm)."""
    rng = np.random.default_rng(5)
    leader = drive([(3.9, 0.5, 0.0), (20.0, 0.0, 0.0)])
    noisy = leader + rng.normal(0.0, [0.02, 0.02, 0.01], leader.shape)
    path = LeaderPath()
    tips = []
    for pose in noisy:
        path.update(pose)
        tips.append(path.s_tip)
    standing = np.array(tips[round(4.0 / DT):])
    assert standing.std() < 0.023                  # the distance's sign: sigma sqrt(2)
    assert abs(standing[:250].mean() - standing[-250:].mean()) < 0.01      # no drift


def test_a_creeping_leader_keeps_its_slot_direction_before_the_path_is_long():
    """Creeping 0.4 m at 0.02 m/s with 2 cm noise: the slot 1.5 m behind lies before the path's
    start, along the blend of the first heading and the anchored chord (not the direction of
    one 0.15 m segment, which turns by 0.19 rad with the noise): within 0.06 rad of east."""
    rng = np.random.default_rng(2)
    leader = drive([(20.0, 0.02, 0.0)])
    noisy = leader + rng.normal(0.0, [0.02, 0.02, 0.01], leader.shape)
    noisy[0] = leader[0]
    path = LeaderPath()
    worst = 0.0
    for pose in noisy:
        path.update(pose)
        _, tangent = path.slots(np.array([[-1.5, 0.5]]))
        worst = max(worst, abs(math.atan2(tangent[0, 1], tangent[0, 0])))
    assert worst < 0.06

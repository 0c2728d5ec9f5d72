"""The consensus baseline scheme (formation_ctrl/schemes/consensus): its law, its offline run of
consensus_line, and one short lockstep DDS run that equals the offline run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.params import ParameterError
from formation_ctrl.pose import from_planar
from formation_ctrl.schemes import get_scheme
from formation_ctrl.schemes.consensus.controller import (
    LeaderVelocityEstimate,
    controller_from_params,
    limit,
    projected_points,
    si_to_unicycle,
)
from formation_ctrl.slots import BODY_OFFSET, PATH_OFFSET
from sim_world.offline import run_offline
from sim_world.scenario import build_setup, load_scenario
from sim_world.schemes import get_world
from sim_world.vehicles import Unicycle

from support.monitor import assert_never_trips
from support.scripted import follow_kinematically

NAMES = ["f1", "f2", "f3", "f4"]
OFFSETS = np.array([[-2.0, 2.25], [-2.0, 0.75], [-2.0, -0.75], [-2.0, -2.25]])
CHAIN = {"f1": ["f2"], "f2": ["f1", "f3"], "f3": ["f2", "f4"], "f4": ["f3"]}
K_C, K_L, L_PROJ = 1.0, 0.5, 0.2


def _controllers(**extra):
    base = {"graph.references": ",".join(["leader"] + NAMES), "dt": 0.01,
            "graph.offsets": OFFSETS.ravel().tolist(), "gain.consensus": K_C,
            "gain.leader": K_L, "projection_distance": L_PROJ, "limits.speed": 50.0,
            "limits.yaw_rate": 50.0, **extra}
    return [controller_from_params({**base, "vehicle": n, "graph.neighbors": ",".join(CHAIN[n]),
                                    "spec.offset": [*OFFSETS[i], 0.0]})
            for i, n in enumerate(NAMES)]


def _laplacian() -> np.ndarray:
    lap = np.zeros((4, 4))
    for i, n in enumerate(NAMES):
        for m in CHAIN[n]:
            lap[i, i] += 1.0
            lap[i, NAMES.index(m)] -= 1.0
    return lap


def _slots(leader: np.ndarray, shift: float = 0.0) -> np.ndarray:
    c, s = math.cos(leader[2]), math.sin(leader[2])
    d = OFFSETS + [shift, 0.0]
    return leader[:2] + d @ np.array([[c, -s], [s, c]]).T


def test_scheme_is_registered_with_its_scenario():
    scheme = get_scheme("consensus")
    assert scheme.spec_kind == "body_offset" and scheme.batch_from_params is None
    assert (get_world("consensus").scenario_dir / "consensus_line.yaml").is_file()
    setup = build_setup("consensus_line")
    assert setup.reference_names == ["leader", *NAMES] == setup.world_vehicles
    assert setup.controller_params("f2")["graph.neighbors"] == "f1,f3"


def test_single_integrator_law_is_minus_pinned_laplacian_times_error():
    """With a static leader the projected points get u = -(k_L I + k_c L) e (feed-forward 0)."""
    rng = np.random.default_rng(3)
    leader = np.array([1.0, -2.0, 0.4])
    states = np.vstack([leader, np.column_stack([_slots(leader) + rng.normal(0, 1, (4, 2)),
                                                 rng.uniform(-3, 3, 4)])])
    e = projected_points(states[1:], L_PROJ) - _slots(leader, L_PROJ)
    expected = -(K_L * np.eye(4) + K_C * _laplacian()) @ e
    for i, c in enumerate(_controllers()):
        u = c.velocity(states, np.zeros(3))
        assert np.allclose(u, expected[i], atol=1e-12)


def test_diffeomorphism_moves_the_projected_point_at_the_commanded_velocity():
    u, theta = np.array([0.3, -0.7]), 2.1
    v, omega = si_to_unicycle(u, theta, L_PROJ)
    h, h_perp = np.array([math.cos(theta), math.sin(theta)]), np.array([-math.sin(theta),
                                                                        math.cos(theta)])
    assert np.allclose(v * h + L_PROJ * omega * h_perp, u, atol=1e-15)
    # the limits scale v and omega together (same curvature) and say which one was active
    v2, w2, sat_v, sat_w = limit(3.0, 1.0, 1.5, 2.0)
    assert (v2, w2, sat_v, sat_w) == (1.5, 0.5, True, False)
    v2, w2, sat_v, sat_w = limit(1.0, -4.0, 1.5, 2.0)
    assert (v2, w2, sat_v, sat_w) == (0.5, -2.0, False, True)


def test_leader_velocity_estimate_from_poses():
    vel = np.array([0.8, -0.3, 0.05])                # m/s, m/s, rad/s (map)
    raw, filtered = LeaderVelocityEstimate(0.0), LeaderVelocityEstimate(0.1)
    assert np.array_equal(raw.update(0.0, np.array([0.0, 0.0, math.pi - 0.01])), np.zeros(3))
    filtered.update(0.0, np.array([0.0, 0.0, math.pi - 0.01]))
    for k in range(1, 60):
        pose = np.array([0.0, 0.0, math.pi - 0.01]) + vel * k * 0.02
        pose[2] = (pose[2] + math.pi) % (2 * math.pi) - math.pi     # yaw wraps through pi
        est_raw, est_f = raw.update(k * 0.02, pose), filtered.update(k * 0.02, pose)
        assert np.allclose(est_raw, vel, atol=1e-9)
    assert np.allclose(est_f, vel, atol=1e-9)        # constant velocity: the filter agrees
    assert np.array_equal(raw.update(59 * 0.02, pose), est_raw)     # repeated time: no change
    assert np.array_equal(raw.update(0.0, pose), np.zeros(3))       # time went back: anew


@pytest.mark.parametrize("mode", [1, 2, 3])
def test_static_leader_error_mode_decays_at_its_eigenvalue(mode):
    """Analytic check: errors along the followers' common heading give omega = 0, so the
    projected points move exactly u dt and mode m of the chain Laplacian (eigenvalue lambda_m)
    decays as (1 - dt (k_L + k_c lambda_m))^k, i.e. at the continuous rate k_L + k_c lambda_m."""
    dt, n_steps = 0.01, 200
    lam, vec = np.linalg.eigh(_laplacian())
    rate = K_L + K_C * lam[mode]
    leader = np.array([3.0, 1.0, 0.3])
    heading = np.array([math.cos(leader[2]), math.sin(leader[2])])
    e0 = 0.5 * vec[:, mode][:, None] * heading
    pts = _slots(leader, L_PROJ) + e0
    states = np.column_stack([pts - L_PROJ * heading, np.full(4, leader[2])])
    ctrls = _controllers(dt=dt)
    model = Unicycle()
    lead_pose = from_planar(leader)
    for k in range(n_steps):
        refs = np.vstack([lead_pose, from_planar(states)])
        cmds = np.array([c.step(k * dt, refs, refs[i + 1]) for i, c in enumerate(ctrls)])
        assert np.max(np.abs(cmds[:, 5])) < 1e-12
        states = model.step(states, cmds, dt)
    e = projected_points(states, L_PROJ) - _slots(leader, L_PROJ)
    assert np.allclose(e, (1.0 - dt * rate) ** n_steps * e0, rtol=0, atol=1e-12)
    measured = -math.log(np.linalg.norm(e) / np.linalg.norm(e0)) / (n_steps * dt)
    assert measured == pytest.approx(rate, rel=dt * rate)


def test_without_feedforward_a_straight_leader_leaves_the_lag_v_over_k_leader():
    scenario = load_scenario("consensus_line")
    scenario["leader"] = {**scenario["leader"], "steering_rate": []}
    scenario["controller"] = {"overrides": {"feedforward": False}}
    scenario["t_end"] = 16.0
    run = run_offline(build_setup(scenario))
    # u = 1 m/s, k_L = 0.5 1/s: the agreement mode settles 2 m behind each slot
    assert np.allclose(run["status.position_error"][-1], 1.0 / 0.5, rtol=2e-3)
    assert np.allclose(run["status.formation_error"][-1, :, 0], 2.0, rtol=2e-3)


def test_consensus_line_converges_offline():
    """Bounds measured on consensus_line (20 s, dt 0.02): worst |e_p| 0.0518 m for t >= 8 s
    (during the curve), 0.0069 m for t >= 15 s, 0.0005 m at 20 s; closest pair 1.500 m."""
    setup = build_setup("consensus_line")
    run = run_offline(setup)
    assert_never_trips(run, setup.dt)               # a shipped scenario: no health-monitor trip
    t, err = run["t"], run["status.position_error"]
    assert err[0].min() > 0.9                       # starts well off the formation
    assert err[t >= 8.0].max() < 0.055
    assert err[t >= 15.0].max() < 0.0075
    assert err[-1].max() < 1e-3
    # the status error is the geometric one formation-eval computes: |p_L + R(psi_L) d - p|
    lead = run["planar"][:, 0]
    for j, f in enumerate(setup.follower_names):
        c, s = np.cos(lead[:, 2]), np.sin(lead[:, 2])
        d = setup.extra["offsets"][f]
        slot = lead[:, :2] + np.stack([c * d[0] - s * d[1], s * d[0] + c * d[1]], axis=-1)
        assert np.allclose(np.linalg.norm(slot - run["planar"][:, j + 1, :2], axis=1),
                           err[:, j], atol=1e-12)
    pos = run["planar"][:, :, :2]
    gaps = [np.linalg.norm(pos[:, a] - pos[:, b], axis=1).min()
            for a in range(5) for b in range(a + 1, 5)]
    assert min(gaps) > 1.45


def test_parameters_are_checked_and_runtime_changes_apply():
    with pytest.raises(ParameterError, match="graph.neighbors"):
        controller_from_params({"graph.references": "leader,f1", "vehicle": "f1",
                                "graph.neighbors": "f9"})
    with pytest.raises(ParameterError, match="graph.offsets"):
        controller_from_params({"graph.references": "leader,f1,f2", "vehicle": "f1"})
    with pytest.raises(ParameterError, match="vehicle"):
        controller_from_params({"vehicle": "leader"})
    ctrl = _controllers()[0]
    with pytest.raises(ParameterError, match="cannot be changed at runtime"):
        ctrl.update_params({"graph.neighbors": ""})
    with pytest.raises(ParameterError, match="gain.leader"):
        ctrl.update_params({"gain.leader": -1.0})
    ctrl.update_params({"spec.offset": [-3.0, 1.0, 0.0]})
    leader = np.array([0.0, 0.0, 0.0])
    refs = from_planar(np.vstack([leader, np.column_stack([_slots(leader), np.zeros(4)])]))
    own = from_planar(np.array([-3.0, 1.0, 0.0]))
    ctrl.step(0.0, refs, own)
    st = ctrl.status()
    assert st["commanded"]["offset"] == [-3.0, 1.0, 0.0] and st["position_error"] < 1e-12


def test_non_finite_input_holds_the_last_command():
    ctrl = _controllers()[1]
    leader = np.array([0.0, 0.0, 0.0])
    refs = from_planar(np.vstack([leader, np.column_stack([_slots(leader) + 0.3, np.zeros(4)])]))
    first = ctrl.step(0.0, refs, refs[2])
    refs[1, 0] = np.nan                             # a neighbour's pose (f1 is f2's neighbour)
    assert np.array_equal(ctrl.step(0.01, refs, refs[2]), first)
    assert ctrl.status()["input_rejected"]


# --------------------------------------------------------------------------------- over DDS

T_DDS = 2.0


@pytest.fixture(scope="module")
def consensus_bag(tmp_path_factory):
    from dds_util import formation_run
    bags = tmp_path_factory.mktemp("consensus_bags")
    result = formation_run("consensus_line", "--t-end", str(T_DDS), "--bag-dir", str(bags),
                           "--name", "cl")
    assert result.returncode == 0, result.stdout + result.stderr
    return bags / "cl"


def test_lockstep_dds_run_equals_offline_and_reruns_identically(consensus_bag):
    """Every follower subscribes to the other followers' poses (they are its references):
    the lockstep run equals the offline one, and the bag re-runs bit for bit."""
    from formation_ctrl.bag import pose_from_msg
    from formation_ctrl.evaluation import evaluate
    from sim_world.rerun import rerun

    from dds_util import read_bag
    setup = build_setup("consensus_line", None, {"t_end": T_DDS})
    offline = run_offline(setup)
    topics = read_bag(consensus_bag)
    for i, vehicle in enumerate(setup.world_vehicles):
        dds = np.array([pose_from_msg(m) for _, m in topics[f"/{vehicle}/pose"]])
        assert len(dds) == setup.n_steps
        assert np.max(np.abs(dds - offline["poses"][:setup.n_steps, i])) <= 1e-9, vehicle
    ev = evaluate(consensus_bag)
    for j, f in enumerate(setup.follower_names):
        assert ev.report["followers"][f]["kind"] == "body_offset"
        assert np.allclose(ev.followers[f].geometry["e_norm"],
                           offline["status.position_error"][:setup.n_steps, j], atol=1e-9)
    assert rerun(consensus_bag)["identical"]


def _follow(slot_kind: str, leader: np.ndarray, offset=(-1.0, 0.0)) -> tuple[np.ndarray, list]:
    """One consensus follower (diff-drive limits 0.925 m/s, 1.85 rad/s) behind scripted leader
    poses ``(m, 3)`` at 50 Hz, its unicycle integrated (Euler); (own states, statuses)."""
    dt = 0.02
    ctrl = controller_from_params({
        "vehicle": "f1", "dt": dt, "graph.references": "leader,f1", "graph.offsets": list(offset),
        "spec.offset": [*offset, 0.0], "slot.kind": slot_kind, "limits.speed": 0.925,
        "limits.yaw_rate": 1.85, "gain.leader": 1.0})

    def command(k: int, lead: np.ndarray, own: tuple) -> tuple[np.ndarray, dict]:
        refs = np.stack([from_planar(lead), from_planar(own)])
        return ctrl.step(k * dt, refs, from_planar(own)), ctrl.status()
    start = (leader[0, 0] + offset[0], leader[0, 1] + offset[1], leader[0, 2])
    return follow_kinematically(command, leader, start, dt)


def test_path_slots_hold_behind_a_robot_turning_in_place():
    """A diff drive drives 2 m east at 0.5 m/s, turns 90 deg left in place at 1 rad/s (a
    corridor corner) and drives 3 m north: the rigid slot 1 m behind sweeps a quarter circle at
    1 m/s (beyond the follower's 0.925 m/s: it falls 0.4 m off its slot and cuts the corner);
    the path slot stands while the leader turns (the follower with it), then the follower takes
    the corner on the path. Status kind PATH_OFFSET."""
    dt, n_turn = 0.02, round(math.pi / 2 / 0.02)
    seg = [np.array([0.5 * dt * k, 0.0, 0.0]) for k in range(200)]
    seg += [np.array([2.0, 0.0, math.pi / 2 * (k + 1) / n_turn]) for k in range(n_turn)]
    seg += [np.array([2.0, 0.5 * dt * (k + 1), math.pi / 2]) for k in range(300)]
    leader = np.array(seg)
    turning = slice(200 + 5, 200 + n_turn)
    path_own, path_status = _follow("path", leader)
    rigid_own, rigid_status = _follow("rigid", leader)
    assert {s["commanded"]["kind"] for s in path_status} == {PATH_OFFSET}
    assert {s["commanded"]["kind"] for s in rigid_status} == {BODY_OFFSET}
    path_err = np.array([s["position_error"] for s in path_status])
    rigid_err = np.array([s["position_error"] for s in rigid_status])
    assert path_err[turning].max() < 0.06       # the lag of the abrupt stop, decaying
    assert path_err[200 + n_turn - 1] < 0.03      # measured 0.014 m at the end of the turn
    assert np.abs(np.diff(path_own[turning, :2], axis=0)).max() < 0.005    # stands (m/step)
    assert rigid_err[turning].max() > 0.3
    assert path_err[-50:].max() < 0.05
    # on the path: east along y = 0, then north along x = 2 (within the corner's rounding over
    # 2 x 0.5 m: measured 0.012 / 0.071 m); the rigid slot's follower swings 0.7 m off the line
    east, north = path_own[:, 0] < 1.7, path_own[:, 1] > 0.3
    assert np.abs(path_own[east, 1]).max() < 0.02 and np.abs(path_own[north, 0] - 2.0).max() < 0.1
    assert np.abs(rigid_own[rigid_own[:, 0] < 1.7, 1]).max() > 0.5
    assert max(abs(s["commanded_speed"]) for s in path_status) <= 0.925 + 1e-12

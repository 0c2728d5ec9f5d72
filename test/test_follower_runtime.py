"""The follower runtime's policies without DDS: stale leader, bad input, sync, start wait, delay
compensation, checkpoint, batched group; and, over DDS, that a bag re-run feeds the neighbours
the safety filter needs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl.params import ParameterError
from formation_ctrl.pose import from_planar
from formation_ctrl.runtime import FollowerRuntime, RuntimeConfig, RuntimeGroup, StepInputs
from formation_ctrl.runtime.follower import START_WAIT_NS
from formation_ctrl.schemes import get_scheme
from formation_ctrl.schemes.contract import ControllerBase
from sim_world.scenario import build_setup, load_scenario

from support.scripted import BAD_POSES, DT, DT_NS, MiniWorld, bad_pose, straight

ORIGIN = 10**18          # host time (ns) of world step 0


def v_shape_runtime(name: str = "f1", **settings) -> FollowerRuntime:
    setup = build_setup("v_shape")
    config = RuntimeConfig(name=name, references=("leader",), t_start=setup.t_start, dt=DT,
                           **settings)
    return FollowerRuntime(get_scheme("nn_leader_follower"), setup.controller_params(name),
                           config)


def feed(rt: FollowerRuntime, k: int, leader: np.ndarray | None, own: np.ndarray,
         now_ns: int | None = None):
    """Leader and own pose of step k (frame map) in, the step's output out."""
    now = k * DT_NS if now_ns is None else now_ns
    if leader is not None:
        rt.on_reference("leader", k * DT_NS, "map", leader)
    rt.on_own_pose(k * DT_NS, "map", own, now)
    return rt.step(now)


# --- stale leader ------------------------------------------------------------------------------

def test_stale_leader_brakes_then_resumes_rate_limited():
    rt = v_shape_runtime(sync="latest", delay_compensation=False)
    world = MiniWorld()
    for k in range(150):
        out = feed(rt, k, world.leader(k), from_planar(world.own))
        assert not out.leader_stale and "leader_stale" not in out.status
        world.step(out.command[0], out.command[5])
    assert out.command[0] > 5.0
    speeds, stale_at = [], None
    for k in range(150, 250):                      # the leader falls silent for 1 s
        out = feed(rt, k, None, from_planar(world.own))
        world.step(out.command[0], out.command[5])
        speeds.append(out.command[0])
        if out.leader_stale and stale_at is None:
            stale_at = k
            assert out.status["leader_stale"] and out.status["commanded_yaw_rate"] == 0.0
            assert out.status["commanded_speed"] == out.command[0]
    assert stale_at is not None and (stale_at - 149) * DT <= 0.5
    assert stale_at - 149 == 31                    # first own pose more than 0.3 s after
    braking = np.array(speeds[stale_at - 150:])
    assert np.all(np.diff(braking) <= 1e-12) and np.all(braking >= 0.0)
    assert np.allclose(np.diff(braking)[braking[1:] > 0], -3.0 * DT)   # 3 m/s^2
    resumed = []
    for k in range(250, 400):                      # the leader is back
        out = feed(rt, k, world.leader(k), from_planar(world.own))
        world.step(out.command[0], out.command[5])
        assert not out.leader_stale
        resumed.append(out.command[0])
    steps = np.diff([braking[-1]] + resumed)
    assert np.max(steps) <= 3.0 * DT + 1e-9 and np.isclose(steps[0], 3.0 * DT)
    assert np.all(np.isfinite(resumed)) and max(resumed) <= 60.0


def test_stale_before_the_first_step_waits_instead_of_braking():
    rt = v_shape_runtime(sync="latest", delay_compensation=False)
    leader, _ = straight(0)
    rt.on_reference("leader", 0, "map", leader)
    assert feed(rt, 100, None, straight(100)[1]) is None      # history only: nothing to brake
    assert feed(rt, 101, *straight(101)) is not None


# --- bad input ---------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", BAD_POSES)
def test_bad_leader_input_is_rejected_counted_and_the_command_stays_bounded(bad):
    rt = v_shape_runtime()
    for k in range(30):
        out = feed(rt, k, *straight(k))
        assert out is not None and not out.input_rejected
    leader, own = straight(30)
    bad_leader, stamp, frame = bad_pose(bad, leader, 30, DT_NS)
    rt.on_reference("leader", stamp, frame, bad_leader, clock_ns=30 * DT_NS)   # receiver clock
    assert rt.guards["leader"].rejected == 1
    out = feed(rt, 30, leader, own)                # exact: the good pose of stamp 30 releases it
    assert out.input_rejected and out.missed_inputs == 1
    assert out.status["input_rejected"] and out.status["missed_inputs"] == 1
    cmd = out.command
    assert np.all(np.isfinite(cmd)) and 0.0 <= cmd[0] <= 60.0 and abs(cmd[5]) <= 1.0
    for k in range(31, 40):                        # and it carries on normally
        out = feed(rt, k, *straight(k))
        assert not out.input_rejected and out.missed_inputs == 1
        assert np.all(np.isfinite(out.command))


def test_bad_own_pose_is_skipped_and_the_next_one_answered():
    rt = v_shape_runtime()
    for k in range(10):
        feed(rt, k, *straight(k))
    leader, own = straight(10)
    own[0] = math.nan
    assert feed(rt, 10, leader, own) is None
    out = feed(rt, 11, *straight(11))
    assert out.stamp_ns == 11 * DT_NS and out.input_rejected and np.all(np.isfinite(out.command))


def test_non_finite_neighbours_are_ignored_and_flagged():
    setup = build_setup("hexagon_safe")
    rt = FollowerRuntime(get_scheme("virtual_leader"), setup.controller_params("f1"),
                         RuntimeConfig(references=("vl1", "vl2"), dt=setup.dt))
    assert rt.needs.neighbors
    rt.on_neighbors(0, np.array([[math.nan, 0.0, 0.0]]))
    assert rt.neighbors is None and rt.rejected_since_step


# --- synchronisation ---------------------------------------------------------------------------

def hexagon_safe_runtime(sync: str = "exact"):
    setup = build_setup("hexagon_safe")
    rt = FollowerRuntime(get_scheme("virtual_leader"), setup.controller_params("f1"),
                         RuntimeConfig(name="f1", references=("vl1", "vl2"), sync=sync,
                                       t_start=setup.t_start, dt=setup.dt))
    world = setup.make_world()
    return setup, rt, setup.reference_source.poses(setup.time(0)), world.poses()[0]


def test_exact_sync_waits_for_every_input_of_the_stamp():
    setup, rt, refs, own = hexagon_safe_runtime()
    rt.on_reference("vl1", 0, "map", refs[0])
    rt.on_own_pose(0, "map", own, 0)
    assert rt.step(0) is None                       # vl2 and the neighbours missing
    rt.on_reference("vl2", 0, "map", refs[1])
    assert rt.step(0) is None                       # the neighbours of stamp 0 missing
    rt.on_neighbors(DT_NS, np.zeros((0, 3)))
    assert rt.step(0) is None                       # ... of another stamp do not count
    rt.on_neighbors(0, np.zeros((0, 3)))
    out = rt.step(0)
    assert out is not None and out.stamp_ns == 0
    assert rt.step(0) is None                       # nothing new: no second step


def test_latest_sync_steps_on_each_own_pose_with_the_newest_inputs():
    rt = v_shape_runtime(sync="latest", delay_compensation=False, predict_references=False)
    seen = []
    inner = rt.controller

    class Spy(ControllerBase):
        def step(self, t, refs, own, **kw):
            seen.append((t, refs.copy(), own.copy()))
            return inner.step(t, refs, own, **kw)

        def status(self):
            return inner.status()

    rt.controller = Spy()
    for k in (0, 1, 2):
        rt.on_reference("leader", k * DT_NS, "map", straight(k)[0])
    out = feed(rt, 5, None, straight(5)[1])
    assert out.stamp_ns == 5 * DT_NS
    t, refs, own = seen[-1]
    assert t == build_setup("v_shape").time(5)
    assert np.array_equal(refs[0], straight(2)[0])  # the newest reference, not extrapolated
    assert np.array_equal(own, straight(5)[1])
    predicting = v_shape_runtime(sync="latest", delay_compensation=False)
    for k in (0, 1, 2):
        predicting.on_reference("leader", k * DT_NS, "map", straight(k)[0])
    predicting.on_own_pose(5 * DT_NS, "map", straight(5)[1], 0)
    inputs = predicting.take_inputs(5 * DT_NS, 0)
    assert isinstance(inputs, StepInputs)
    assert np.allclose(inputs.references[0], straight(5)[0], atol=1e-9)   # extrapolated to 5


# --- start wait and delay compensation ---------------------------------------------------------

def test_restarted_follower_waits_for_a_fresh_own_pose_then_starts():
    rt = v_shape_runtime(sync="latest", uplink_delay=0.0)
    assert rt.compensate
    rt.on_time_origin(ORIGIN)
    now = ORIGIN + 500 * DT_NS                      # the run is 5 s old: history arrives first
    for k in range(100, 110):                       # 4 s old poses: history, not a start
        assert feed(rt, k, *straight(k), now_ns=now + (k - 100)) is None
    assert not rt.stepped
    out = feed(rt, 480, *straight(480), now_ns=now + 11)   # 0.2 s old: fresh
    assert out is not None and rt.stepped and out.stamp_ns == 480 * DT_NS
    late = v_shape_runtime(sync="latest")            # no fresh pose at all: starts after the wait
    late.on_time_origin(ORIGIN)
    assert feed(late, 0, *straight(0), now_ns=ORIGIN + 10**9) is None
    assert feed(late, 1, *straight(1), now_ns=ORIGIN + 10**9 + START_WAIT_NS) is not None


def test_no_time_origin_starts_without_compensation_after_the_wait():
    rt = v_shape_runtime(sync="latest")
    assert feed(rt, 0, *straight(0), now_ns=5) is None
    out = feed(rt, 1, *straight(1), now_ns=5 + START_WAIT_NS)
    assert out is not None and out.target_ns == out.stamp_ns


def test_delay_compensation_targets_the_step_the_command_acts_on():
    """100 ms down, 50 ms up: the pose of step s is answered for step s + 15; the own pose is
    predicted there by replaying the commands sent, the reference extrapolated there."""
    rt = v_shape_runtime(sync="latest", uplink_delay=0.05)
    rt.on_time_origin(ORIGIN)
    outs = []
    for s in range(0, 20):
        now = ORIGIN + (s + 10) * DT_NS + 1         # the poses of step s arrive 100 ms later
        leader, own = straight(s)
        outs.append(feed(rt, s, leader, own, now_ns=now))
    assert outs[0].target_ns == 15 * DT_NS
    assert all(o.target_ns == (i + 15) * DT_NS for i, o in enumerate(outs))
    assert rt.link.downlink_ns() == 10 * DT_NS + 1
    s = 20
    leader, own = straight(s)
    rt.on_reference("leader", s * DT_NS, "map", leader)
    rt.on_own_pose(s * DT_NS, "map", own, ORIGIN + (s + 10) * DT_NS + 1)
    inputs = rt.take_inputs(s * DT_NS, ORIGIN + (s + 10) * DT_NS + 1)
    assert rt.target_ns == (s + 15) * DT_NS
    assert inputs.t == pytest.approx(build_setup("v_shape").t_start + (s + 15) * DT, abs=1e-12)
    replayed = rt.own_motion.predict(own, s, s + 15)
    assert np.array_equal(inputs.own, replayed) and not np.array_equal(inputs.own, own)
    assert np.allclose(inputs.references[0], straight(s + 15)[0], atol=1e-9)


def test_without_compensation_the_pose_stamp_is_the_target():
    rt = v_shape_runtime(sync="latest", delay_compensation=False)
    rt.on_time_origin(ORIGIN)
    out = feed(rt, 3, *straight(3), now_ns=ORIGIN + 50 * DT_NS)
    assert out.target_ns == out.stamp_ns == 3 * DT_NS


# --- checkpoint --------------------------------------------------------------------------------

def test_checkpoint_saves_and_restores_the_learned_state(tmp_path):
    """A restarted follower warm-starts from the NN weights its predecessor saved."""
    import logging

    from formation_ctrl.runtime.checkpoint import Checkpoint
    from formation_ctrl.schemes.nn_leader_follower.controller import controller_from_params
    params = build_setup("v_shape").controller_params("f2")
    trained = controller_from_params(params)
    trained.core.W += 0.25                       # stands for weights learned during a run
    path = tmp_path / "f2_learned.npz"
    log = logging.getLogger("test")
    saver = Checkpoint(str(path), period=1.0)
    saver.maybe_save(trained, 0.0, log)
    assert path.exists()
    restarted = controller_from_params(params)
    Checkpoint(str(path), period=1.0).restore(restarted, log)
    assert np.array_equal(restarted.core.W, trained.core.W)
    assert np.array_equal(restarted.core.V, trained.core.V)
    other = controller_from_params({**params, "nn.hidden": 5})   # does not fit: ignored
    Checkpoint(str(path), period=1.0).restore(other, log)
    assert not np.any(other.core.W)


def test_runtime_checkpoint_round_trip(tmp_path):
    path = tmp_path / "f1.npz"
    rt = v_shape_runtime(checkpoint_file=str(path), checkpoint_period=0.5)
    world = MiniWorld()
    for k in range(101):                         # saved after the steps at 0, 0.5 and 1 s
        out = feed(rt, k, world.leader(k), from_planar(world.own))
        world.step(out.command[0], out.command[5])
    assert path.exists() and rt.checkpoint.last == pytest.approx(1.0)
    saved = {k: v.copy() for k, v in rt.controller.learned_state().items()}
    restarted = v_shape_runtime(checkpoint_file=str(path))
    for key, value in restarted.controller.learned_state().items():
        assert np.array_equal(value, saved[key]), key
    assert np.any(restarted.controller.core.W)


# --- batched group -----------------------------------------------------------------------------

def test_group_steps_the_same_numbers_as_one_runtime_each():
    names = ["f1", "f2", "f3"]
    singles = [v_shape_runtime(n) for n in names]
    group = RuntimeGroup([v_shape_runtime(n) for n in names])
    assert group.shared == [1, 2]
    setup = build_setup("v_shape")
    world = setup.make_world()
    for k in range(50):
        p = world.poses()
        fidx = [setup.world_vehicles.index(n) for n in names]
        lead = p[setup.world_vehicles.index("leader")]
        want = []
        for rt, j in zip(singles, fidx):
            rt.on_reference("leader", k * DT_NS, "map", lead)
            rt.on_own_pose(k * DT_NS, "map", p[j], 0)
            want.append(rt.step(0).command)
        group.members[0].on_reference("leader", k * DT_NS, "map", lead)
        for rt, j in zip(group.members, fidx):
            rt.on_own_pose(k * DT_NS, "map", p[j], 0)
        got = group.step(0)
        assert [i for i, _ in got] == [0, 1, 2]
        for (_, out), w in zip(got, want):
            assert np.allclose(out.command, w, rtol=0, atol=1e-12)   # floats vs arrays: rounding
        world.step(np.stack(want))


# --- the re-run feeds the neighbours (DDS) -----------------------------------------------------

@pytest.fixture(scope="module")
def hexagon_safe_bag(tmp_path_factory) -> Path:
    """A 2 s lockstep hexagon_safe run over DDS with the filter working from the start
    (d_s = 12 m: several pairs closer at t = 0)."""
    import yaml

    from dds_util import formation_run
    tmp = tmp_path_factory.mktemp("safe")
    scenario = load_scenario("hexagon_safe")
    scenario["safety"]["distance"] = 12.0
    path = tmp / "hexagon_safe_close.yaml"
    path.write_text(yaml.safe_dump(scenario, sort_keys=False))
    proc = formation_run(str(path), "--t-end", "2", "--bag-dir", str(tmp), "--name", "safe",
                         "--no-markers", "--no-eval", timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return tmp / "safe"


def test_hexagon_safe_dds_bag_reruns_identically_with_its_neighbours(hexagon_safe_bag):
    from formation_ctrl.evaluation import load_run
    from sim_world.rerun import recorded_neighbors, rerun
    run = load_run(hexagon_safe_bag)
    assert all(recorded_neighbors(run, f) for f in run.followers)   # recorded in the bag
    active = np.concatenate([run.status[f].fields["safety_active"] for f in run.followers])
    assert np.any(active)                                          # the filter did act
    res = rerun(hexagon_safe_bag)
    assert res["input_guard"] and res["identical"], res["followers"]
    assert rerun(hexagon_safe_bag, closed_loop=False)["identical"]   # recorded neighbours


def test_hexagon_safe_rerun_without_neighbours_differs(hexagon_safe_bag, monkeypatch):
    """Withholding the detections (every sensor sees nothing) breaks the identity, so the test
    above proves the neighbours are passed."""
    from formation_ctrl.runtime.follower import FollowerRuntime as Runtime
    from sim_world.rerun import rerun
    original = Runtime.on_neighbors
    monkeypatch.setattr(Runtime, "on_neighbors",
                        lambda self, ns, seen: original(self, ns, np.zeros((0, 3))))
    res = rerun(hexagon_safe_bag)
    assert not res["identical"]


def test_a_spoofed_future_stamp_is_rejected_against_the_receivers_clock():
    """One leader pose stamped 4 s ahead used to be accepted and then lock out the genuine poses
    as 'stamp went backwards' for 4 s; measured against the receiver's clock it is rejected and
    the genuine stream goes on."""
    from formation_ctrl.runtime.input_guard import PoseGuard
    guard = PoseGuard("leader")
    pose = np.array([0.0, 0, 0, 0, 0, 0, 1])
    dt = 10_000_000
    assert guard.check(dt, "map", pose, now_ns=dt)[1] is None
    spoof = guard.check(dt + 4_000_000_000, "map", pose, now_ns=2 * dt)[1]
    assert spoof and "ahead of the receiver's clock" in spoof
    genuine = [guard.check(k * dt, "map", pose, now_ns=k * dt)[1] for k in range(2, 400)]
    assert genuine == [None] * len(genuine) and guard.rejected == 1


def test_a_reference_rejected_for_longer_than_the_stale_timeout_brakes():
    """A spoof inside the tolerance (0.4 s ahead) is accepted, and the genuine poses after it
    are rejected as going backwards: after stale_timeout (0.3 s) of rejections the follower
    brakes and says leader_stale, instead of steering on the spoofed reference."""
    rt = v_shape_runtime(sync="latest", delay_compensation=False)
    outs = []
    for k in range(1, 121):
        ns = k * DT_NS
        leader, own = straight(k)
        leader_ns = ns + 400_000_000 if k == 50 else ns
        rt.on_reference("leader", leader_ns, "map", leader, clock_ns=ns)
        rt.on_own_pose(ns, "map", own, ns, clock_ns=ns)
        outs.append(rt.step(ns))
    stale = [k for k, out in enumerate(outs, start=1) if out is not None and out.leader_stale]
    assert stale and 50 + 30 <= stale[0] <= 50 + 32, stale[:3]
    assert outs[-1] is not None and not outs[-1].leader_stale      # genuine again past 0.4 s


def test_a_tripped_member_brakes_alone_and_the_others_stay_in_command():
    """One member's health monitor trips (here forced): it brakes to rest, the other members
    keep commanding the same numbers as one runtime each (before: the whole group fell silent,
    seen as 87 of 1050 statuses of f1 in a real-time link test beside a CPU hog)."""
    names = ["f1", "f2", "f3"]
    singles = [v_shape_runtime(n) for n in names]
    group = RuntimeGroup([v_shape_runtime(n) for n in names])
    setup = build_setup("v_shape")
    world = setup.make_world()
    fidx = [setup.world_vehicles.index(n) for n in names]
    braking = []
    for k in range(60):
        if k == 20:
            for rt in (singles[0], group.members[0]):      # the member that builds the refs
                rt.health.trip(0, "forced by the test")
        p = world.poses()
        lead = p[setup.world_vehicles.index("leader")]
        want = []
        for rt, j in zip(singles, fidx):
            rt.on_reference("leader", k * DT_NS, "map", lead)
            rt.on_own_pose(k * DT_NS, "map", p[j], 0)
            want.append(rt.step(0))
        group.members[0].on_reference("leader", k * DT_NS, "map", lead)
        for rt, j in zip(group.members, fidx):
            rt.on_own_pose(k * DT_NS, "map", p[j], 0)
        got = group.step(0)
        assert [i for i, _ in got] == [0, 1, 2], k
        for (i, out), w in zip(got, want):
            assert bool(out.fault) == bool(w.fault) == (i == 0 and k >= 20)
            if i > 0:
                assert np.allclose(out.command, w.command, rtol=0, atol=1e-12), (k, i)
        braking.append(got[0][1].command[0])
        world.step(np.stack([w.command for w in want]))
    assert np.all(np.diff(braking[20:]) <= 0)      # the tripped member only slows down


def _step_singles_and_group(k: int, poses: np.ndarray, setup, singles: list, group: RuntimeGroup):
    """Step ``k`` of the world ``poses`` through one runtime per follower and through the
    group (leader pose fed to its first member only): (the singles' outputs, the group's)."""
    lead = poses[setup.world_vehicles.index("leader")]
    fidx = [setup.world_vehicles.index(rt.config.name) for rt in singles]
    want = []
    for rt, j in zip(singles, fidx):
        rt.on_reference("leader", k * DT_NS, "map", lead)
        rt.on_own_pose(k * DT_NS, "map", poses[j], 0)
        want.append(rt.step(0))
    group.members[0].on_reference("leader", k * DT_NS, "map", lead)
    for rt, j in zip(group.members, fidx):
        rt.on_own_pose(k * DT_NS, "map", poses[j], 0)
    return want, group.step(0)


def test_a_member_changes_its_own_parameters_and_only_it_is_rebuilt():
    """``spec.distance`` of one member (the NN batch has no per-row update): that member is
    rebuilt alone with the new slot, warm-started from its row's weights, and steps beside the
    batch; the other members command the same numbers as one runtime each; an invalid update
    is refused and changes nothing."""
    names = ["f1", "f2", "f3"]
    singles = [v_shape_runtime(n) for n in names]
    group = RuntimeGroup([v_shape_runtime(n) for n in names])
    setup = build_setup("v_shape")
    world = setup.make_world()
    with pytest.raises(ParameterError):
        group.members[1].update_params({"spec.distance": -1.0})
    distance = group.members[1].params["spec.distance"]          # m, f2's slot
    assert not group.detached
    commanded = []
    for k in range(80):
        if k == 30:
            weights = group.batch.learned_state(1)
            group.members[1].update_params({"spec.distance": distance + 2.0})
            assert group.detached == {1}
            restored = group.members[1].controller.learned_state()
            assert all(np.array_equal(restored[n], weights[n]) for n in weights)
        want, got = _step_singles_and_group(k, world.poses(), setup, singles, group)
        assert [i for i, _ in got] == [0, 1, 2], k
        for (i, out), w in zip(got, [w.command for w in want]):
            if i != 1 or k < 30:
                assert np.allclose(out.command, w, rtol=0, atol=1e-12), (k, i)
        commanded.append(got[1][1].status["commanded"]["distance"])
        world.step(np.stack([out.command for _, out in got]))
    assert commanded[29] == distance and commanded[-1] == distance + 2.0
    assert group.members[1].params["spec.distance"] == distance + 2.0

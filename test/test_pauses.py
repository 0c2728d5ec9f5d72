"""Pauses and outages (offline, step-exact; the DDS runs are in test_dds_pauses.py): a follower,
the world or the link pausing, what each length of pause does, and a follower rejoining after a
stale leader or a trip. The model is :func:`sim_world.offline.run_over_link` with outages: the
followers' real-time runtimes (delay compensation on), the world's command timeout."""

from __future__ import annotations

import numpy as np
import pytest

from formation_ctrl.runtime import FollowerRuntime, RuntimeConfig
from formation_ctrl.runtime.prediction import LinkClock
from formation_ctrl.schemes import get_scheme
from formation_ctrl.schemes.contract import ControllerBase
from sim_world.offline import Outage, run_over_link
from sim_world.pose_faults import apply_faults, parse_faults
from sim_world.scenario import ScenarioError, build_setup, load_scenario
from sim_world.stepping import CommandTimeout

T_END = 9.0                       # s: transient, the right turn and the counter-turn's start
PAUSES = (1.0, 2.0, 3.5, 5.0, 6.5)   # s: every follower at once, transient included


def closest_pair(run: dict) -> float:
    """The smallest distance (m) between two vehicles over the run."""
    p = run["planar"][:, :, :2]
    n = p.shape[1]
    return min(float(np.min(np.linalg.norm(p[:, i] - p[:, j], axis=1)))
               for i in range(n) for j in range(i + 1, n))


def outage_run(duration: float, times=PAUSES, streams: str = "all", t_end: float = T_END,
               scenario: dict | None = None) -> dict:
    setup = build_setup(scenario or "v_shape", None, {"t_end": t_end})
    return run_over_link(setup, 0, 0, outages=[Outage(t, duration, streams) for t in times])


@pytest.fixture(scope="module")
def nominal() -> dict:
    return outage_run(0.0, times=())


@pytest.mark.parametrize("duration", [0.3, 0.5])
def test_pauses_up_to_half_a_second_are_held_without_a_trip(nominal, duration):
    """Five pauses of every follower (its process, the world or the link: nothing crosses) of
    0.3 / 0.5 s, the first two in the transient: no trip, no stale braking, the closest pair as
    without pauses (within 0.3 m), the formation back on its slots. Before the resync and the
    command timeout, 0.5 s tripped f2 and f3 on heading flips and brought two vehicles 0.24 m
    apart."""
    run = outage_run(duration)
    assert not run["status.fault_trips"][-1].any() and not run["status.fault"].any()
    assert not run["status.leader_stale"].any()
    assert closest_pair(run) > closest_pair(nominal) - 0.3
    final, nominal_final = run["status.position_error"][-1], nominal["status.position_error"][-1]
    assert np.all(final < nominal_final + 0.1)       # as on the counter-turn without pauses


def test_a_one_second_pause_brakes_the_vehicle_then_the_follower_rejoins():
    """1 s: the vehicle holds its command 0.1 s, drives straight, and is braked by its
    failsafe from 0.75 s on; the follower, back, replans from where it is and rejoins."""
    setup = build_setup("v_shape", None, {"t_end": 8.0})
    run = run_over_link(setup, 0, 0, outages=[Outage(2.0, 1.0)])
    k = np.searchsorted(run["t"], 2.9)
    assert np.all(run["commands"][k, :, 5] == 0.0)                   # braking, not turning
    assert np.all(np.diff(run["commands"][k - 5:k + 1, :, 0], axis=0) < 0)
    assert not run["status.fault_trips"][-1].any()
    assert np.all(run["status.position_error"][-1] < 0.1)


def test_a_three_second_pause_on_the_straight_brakes_and_rejoins():
    """3 s (from the counter-turn on): braked for 2.25 s, 10-20 m behind; the follower closes in
    at <= 5 m/s and is back on its slot. (In a turn, without collision avoidance, the V can be
    scrambled: README "Robustness".)"""
    run = outage_run(3.0, times=(8.0,), t_end=16.0)
    assert not run["status.fault_trips"][-1].any()
    assert np.all(np.isfinite(run["commands"]))
    assert np.all(run["status.position_error"][-1] < 0.5)


@pytest.mark.parametrize("duration, stale", [(0.3, False), (0.5, True), (1.0, True)])
def test_a_leader_link_outage_brakes_only_beyond_the_stale_timeout(nominal, duration, stale):
    """Only the leader's poses stop: up to 0.3 s the follower extrapolates the leader; beyond,
    it brakes (stale reference) and rejoins without a trip when the poses return."""
    run = outage_run(duration, streams="references", times=(1.0, 4.5), t_end=14.0)
    assert run["status.leader_stale"].any() == stale
    assert not run["status.fault_trips"][-1].any()
    assert closest_pair(run) > closest_pair(nominal) - 0.5
    assert np.all(run["status.position_error"][-1] < 0.5)


def test_a_nan_burst_on_the_leader_pose_is_rejected_braked_and_rejoined():
    """1 s of NaN leader poses: rejected by the input guard, a stale reference, braking; then
    healthy poses: the follower rejoins its slot within 10 s (< 1 m), no trip."""
    scenario = load_scenario("v_shape")
    scenario["faults"] = [{"vehicle": "leader", "start": 3.0, "end": 4.0, "pose": "nan"}]
    setup = build_setup(scenario, None, {"t_end": 14.0})
    run = run_over_link(setup, 0, 0)
    t, err = run["t"], run["status.position_error"]
    assert run["status.leader_stale"].any() and not run["status.fault_trips"][-1].any()
    assert np.all(np.isfinite(run["commands"]))
    back = t >= 4.0 + 10.0 - 1e-9
    assert np.all(err[back] < 1.0)


def test_pose_faults_corrupt_the_published_pose_only_and_bad_ones_are_refused():
    faults = parse_faults([{"vehicle": "leader", "start": 1.0, "end": 2.0,
                            "offset": [150, 0, 0]}], ["leader", "f1"])
    poses = np.zeros((2, 7))
    poses[:, 6] = 1.0
    assert apply_faults(faults, 0.5, ["leader", "f1"], poses) is poses
    moved = apply_faults(faults, 1.5, ["leader", "f1"], poses)
    assert moved[0, 0] == 150.0 and moved[1, 0] == 0.0 and poses[0, 0] == 0.0
    scenario = load_scenario("v_shape")
    for bad, field in (({"vehicle": "f9", "start": 1, "end": 2, "pose": "nan"}, "vehicle"),
                       ({"vehicle": "leader", "start": 2, "end": 1, "pose": "nan"}, "end"),
                       ({"vehicle": "leader", "start": 1, "end": 2}, "faults.0"),
                       ({"vehicle": "leader", "start": 1, "end": 2, "offset": [1, 2]}, "offset")):
        scenario["faults"] = [bad]
        with pytest.raises(ScenarioError, match=f"field 'faults.0(.{field})?'"):
            build_setup(scenario)


def test_command_timeout_holds_then_stops_turning_then_brakes():
    timeout = CommandTimeout("twist", 0.01, hold=0.1, lost_after=0.75, decel=3.0)
    cmd = np.array([20.0, 0, 0, 0, 0, 0.5])
    assert np.array_equal(timeout.applied(cmd, 0), cmd)
    assert np.array_equal(timeout.applied(cmd, 10), cmd)              # held 0.1 s
    straight = timeout.applied(cmd, 11)
    assert straight[0] == 20.0 and straight[5] == 0.0
    braking = timeout.applied(cmd, 75)
    assert braking[0] == pytest.approx(20.0 - 0.03) and braking[5] == 0.0


def test_link_clock_counts_a_late_pose_from_its_arrival():
    """A world catching up after a stall publishes old steps late: the command acts at the step
    the world is at (the late pose's), not the one the wall clock says."""
    dt = 10_000_000
    clock = LinkClock(dt, uplink_ns=0)
    clock.set_origin(0)
    for k in range(20):                                  # on time: 1 ms after each step
        clock.arrival(k * dt, k * dt + 1_000_000)
    assert clock.apply_stamp(19 * dt, 19 * dt + 2_000_000) == 19 * dt
    clock.arrival(20 * dt, 50 * dt + 1_000_000)          # step 20 published 300 ms late
    assert clock.apply_stamp(20 * dt, 50 * dt + 2_000_000) == 20 * dt


def test_a_second_pose_for_the_same_world_step_resends_its_command():
    """Two own poses answered within one world step (the follower fell behind) both act on that
    step: the second gets the first's command, the controller is stepped once."""
    setup = build_setup("v_shape", None, {"t_end": 1.0})
    scheme = get_scheme("nn_leader_follower")
    calls = []

    class Counting(ControllerBase):
        def __init__(self, inner):
            self.inner = inner

        def step(self, t, refs, own, **kw):
            calls.append(t)
            return self.inner.step(t, refs, own, **kw)

        def status(self):
            return self.inner.status()

        def resync(self):
            self.inner.resync()

    config = RuntimeConfig(name="f1", references=("leader",), sync="latest", dt=setup.dt,
                           t_start=setup.t_start, uplink_delay=0.0)
    rt = FollowerRuntime(scheme, setup.controller_params("f1"), config,
                         controller=Counting(setup.make_controller("f1")))
    rt.on_time_origin(0)
    dt = 10_000_000
    leader = np.array([10.0, 0, 0, 0, 0, 0, 1.0])
    own = np.array([0.0, 0, 0, 0, 0, 0, 1.0])
    outs = []
    # (pose step, arrival, stepping) in steps: pose 1 stepped just after step 2 began, pose 2
    # right after it, both inside world step 2
    for k, arrival, stepping in ((0, 0.1, 0.2), (1, 1.9, 2.05), (2, 2.1, 2.2)):
        rt.on_reference("leader", k * dt, "map", leader + [25 * k * 0.01, 0, 0, 0, 0, 0, 0])
        rt.on_own_pose(k * dt, "map", own, int(arrival * dt))
        outs.append(rt.step(int(stepping * dt)))
    assert [o.target_ns for o in outs] == [0, 2 * dt, 2 * dt] and len(calls) == 2
    assert np.array_equal(outs[2].command, outs[1].command) and outs[2].stamp_ns == 2 * dt

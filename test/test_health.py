"""Health monitor (formation_ctrl.runtime.health): trips on what a diverging controller does, never on
a shipped scenario, and times the recovery."""

from __future__ import annotations

import numpy as np
import pytest

from formation_ctrl.runtime.health import HealthLimits, HealthMonitor, LearnedStateHistory
from sim_world.offline import run_offline
from sim_world.scenario import build_setup, load_scenario

DT = 0.01


# Every shipped scenario runs with the monitor without a trip: each scheme's module checks it on
# the run it shares (support.monitor.assert_never_trips): test_offline_v_shape (v_shape default
# and literal), test_virtual_leader (hexagon), test_multibody (v_shape_multibody),
# test_consensus (consensus_line).


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                            "ignore:invalid value encountered:RuntimeWarning")
def test_a_diverging_nn_is_stopped_and_never_commands_nan():
    """G = F = 1e6 without the weight projection drove the commands to NaN at t = 4.82 s. The
    followers' runtimes trip earlier, on the estimate, brake to rest at 3 m/s^2 and publish
    only finite commands; each recovery is counted."""
    scenario = load_scenario("v_shape")
    scenario["t_end"] = 8.0
    scenario["controller"] = {"preset": "engineered", "overrides": {
        "nn.G": 1e6, "nn.F": 1e6, "nn.weight_bound_V": 0.0, "nn.weight_bound_W": 0.0}}
    setup = build_setup(scenario)
    run = run_offline(setup)
    assert np.all(np.isfinite(run["commands"]))
    fault = run["status.fault"].astype(bool)
    assert fault.any(axis=0).all()                                   # every follower tripped
    k_trip = int(np.flatnonzero(fault.any(axis=1))[0])
    assert run["t"][k_trip] < 4.82
    speed = run["commands"][:, :, 0]
    braking = fault[1:] & fault[:-1]
    drop = speed[:-1][braking] - speed[1:][braking]
    assert np.all((np.abs(drop - 3.0 * setup.dt) < 1e-9) | (speed[1:][braking] == 0.0))
    assert np.all(run["status.fault_trips"][-1] >= 1)


def _healthy_status(err: float = 1.0) -> dict:
    return {"position_error": [err], "leader_term_estimate": [[0.1, 0.2]],
            "speed_saturated": [False], "yaw_rate_saturated": [False], "heading_flip": [False]}


@pytest.mark.parametrize("command, status, reason", [
    ([np.nan, 0, 0, 0, 0, 0], {}, "non-finite command"),
    ([1.0, 0, 0, 0, 0, np.inf], {}, "non-finite command"),
    ([1.0, 0, 0, 0, 0, 0], {"leader_term_estimate": [[np.nan, 0.0]]}, "non-finite leader-term"),
    ([1.0, 0, 0, 0, 0, 0], {"leader_term_estimate": [[5e3, 0.0]]}, "leader-term estimate 5e+03"),
    ([1.0, 0, 0, 0, 0, 0], {"position_error": [150.0]}, "position error 150 m beyond 100 m"),
])
def test_each_check_trips_with_its_reason(command, status, reason):
    mon = HealthMonitor(HealthLimits(), DT)
    assert mon.check(0.0, np.array([[1.0, 0, 0, 0, 0, 0]]), _healthy_status()) == [""]
    reasons = mon.check(DT, np.array([command], float), {**_healthy_status(), **status})
    assert reasons[0].startswith(reason) and mon.tripped[0] and mon.trips[0] == 1


def test_a_formation_that_starts_far_off_is_not_a_fault_one_that_runs_away_is():
    mon = HealthMonitor(HealthLimits(), DT)
    cmd = np.zeros((1, 6))
    assert mon.check(0.0, cmd, _healthy_status(120.0)) == [""]       # first error 120 m
    assert mon.check(DT, cmd, _healthy_status(170.0)) == [""]        # < 1.5 x 120 m
    assert mon.check(2 * DT, cmd, _healthy_status(181.0))[0].startswith("position error 181")


def test_sustained_saturation_and_repeated_flips_trip():
    mon = HealthMonitor(HealthLimits(saturation_time=0.5), DT)
    cmd = np.zeros((1, 6))
    sat = {**_healthy_status(), "speed_saturated": [True]}
    reasons = [mon.check(k * DT, cmd, sat)[0] for k in range(60)]
    assert reasons[:50] == [""] * 50 and reasons[50].startswith("saturated for more than 0.5 s")
    mon = HealthMonitor(HealthLimits(max_flips=3, flip_window=2.0), DT)
    flip = {**_healthy_status(), "heading_flip": [True]}
    out = [mon.check(t, cmd, flip)[0] for t in np.arange(8) * 0.5]    # one flip every 0.5 s
    assert out[:3] == [""] * 3 and out[3] == "4 heading flips within 2 s"   # 0 ... 1.5 s


def test_recovery_needs_healthy_inputs_for_the_recover_time_without_a_break():
    mon = HealthMonitor(HealthLimits(recover_time=1.0), DT)
    mon.trip(0, "test")
    times = np.round(np.arange(0, 2.5, 0.1), 10)
    healthy = [t < 0.5 or t >= 0.8 for t in times]                    # a break at 0.5-0.7 s
    ready = [bool(mon.inputs(float(t), h)[0]) for t, h in zip(times, healthy)]
    assert ready.index(True) == list(times).index(1.8)                # 1 s after 0.8 s
    mon.recovered(0, 2.5)
    assert not mon.tripped[0] and mon.trips[0] == 1 and mon.rejoining[0]


def test_a_rejoining_follower_closing_in_from_far_is_not_beyond_the_bound_again():
    """After a trip the follower rejoins from where its braking left it (here 150 m off, the
    run's bound 100 m): the error may fall, saturation is expected; twice the starting error
    trips, and so does a rejoin that does not arrive within rejoin_time."""
    mon = HealthMonitor(HealthLimits(saturation_time=0.5, rejoin_time=10.0), DT)
    cmd = np.zeros((1, 6))
    assert mon.check(0.0, cmd, _healthy_status(5.0)) == [""]             # first error 5 m
    mon.trip(0, "test")
    mon.recovered(0, 1.0)
    sat = {"speed_saturated": [True]}
    for k, err in enumerate(np.linspace(150.0, 2.0, 600)):            # 6 s closing in, saturated
        assert mon.check(1.0 + k * DT, cmd, {**_healthy_status(err), **sat}) == [""], k
    assert mon.rejoining[0]
    assert mon.check(7.0, cmd, _healthy_status(0.5)) == [""] and not mon.rejoining[0]
    reasons = [mon.check(7.0 + k * DT, cmd, {**_healthy_status(0.5), **sat})[0] for k in range(60)]
    assert reasons[51].startswith("saturated")                         # normal checks again
    mon = HealthMonitor(HealthLimits(rejoin_time=10.0), DT)
    mon.start_rejoin(0, 0.0)
    assert mon.check(0.0, cmd, _healthy_status(150.0)) == [""]
    assert mon.check(0.1, cmd, _healthy_status(301.0))[0].startswith("position error 301 m beyond 300")
    mon = HealthMonitor(HealthLimits(rejoin_time=10.0), DT)
    mon.start_rejoin(0, 0.0)
    assert mon.check(0.0, cmd, _healthy_status(20.0)) == [""]
    assert mon.check(10.01, cmd, _healthy_status(19.0))[0].startswith("rejoin: position error 19")
    assert mon.trips[0] == 1


def test_the_restored_learned_state_is_at_least_one_period_old():
    class Learner:
        w = 0.0

        def learned_state(self):
            return {"w": np.array([self.w])}

    ctrl, hist = Learner(), LearnedStateHistory(period=1.0)
    for k in range(35):                                               # 0 ... 3.4 s
        ctrl.w = k * 0.1
        hist.record(k * 0.1, ctrl)
    assert float(hist.pending["w"][0]) == pytest.approx(3.0)
    assert float(hist.good["w"][0]) == pytest.approx(2.0)


def test_over_dds_a_tripped_follower_brakes_and_publishes_no_nan(tmp_path):
    """The follower node runs the same monitor: absurd in-range gains over DDS (lockstep) give
    finite commands only and statuses that say fault, with the reason."""
    import yaml

    from dds_util import formation_run, read_bag
    scenario = load_scenario("v_shape")
    scenario["controller"] = {"preset": "engineered", "overrides": {
        "nn.G": 1e6, "nn.F": 1e6, "nn.weight_bound_V": 0.0, "nn.weight_bound_W": 0.0}}
    path = tmp_path / "absurd.yaml"
    path.write_text(yaml.safe_dump(scenario, sort_keys=False))
    result = formation_run(str(path), "--t-end", "1.0", "--no-markers", "--bag-dir",
                           str(tmp_path / "bags"), "--name", "absurd")
    bag = read_bag(tmp_path / "bags" / "absurd")
    commands = np.array([[m.twist.linear.x, m.twist.angular.z] for _, m in bag["/f1/cmd_vel"]])
    assert len(commands) > 50 and np.all(np.isfinite(commands)), result.stdout + result.stderr
    statuses = [m for _, m in bag["/f1/status"]]
    assert any(m.fault for m in statuses)
    assert any("leader-term estimate" in m.fault_reason for m in statuses)
    assert result.returncode == 1 and "f1 tripped its health monitor" in result.stdout

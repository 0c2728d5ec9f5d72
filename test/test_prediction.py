"""Prediction over slow links: the reference predictor (exact on constant-turn motion), the
own-motion (Smith) predictor and link clock, and what they buy in the offline link model."""

from __future__ import annotations

import numpy as np

from formation_ctrl.evaluation.metrics import position_error_leader_axes, window_max, worst_norm
from formation_ctrl.pose import from_planar, planar
from formation_ctrl.runtime.prediction import LinkClock, OwnMotionPredictor, ReferencePredictor
from sim_world.offline import run_offline, run_over_link
from sim_world.scenario import build_setup
from sim_world.vehicles import Unicycle


def circle(t: float, radius: float = 80.0, speed: float = 30.0, z_rate: float = 0.0) -> np.ndarray:
    w = speed / radius
    pose = from_planar([radius * np.sin(w * t), radius * (1 - np.cos(w * t)), w * t])
    pose[2] = z_rate * t
    return pose


def test_constant_turn_motion_is_predicted_exactly():
    predictor = ReferencePredictor(max_horizon=1.0)
    predictor.add(1_000_000_000, circle(1.0, z_rate=0.5))
    predictor.add(1_010_000_000, circle(1.01, z_rate=0.5))
    for age in (0.0, 0.05, 0.1, 0.4):
        ns = 1_010_000_000 + int(round(age * 1e9))
        got = predictor.predict(ns)
        want = circle(1.01 + age, z_rate=0.5)
        assert np.allclose(got[:3], want[:3], atol=1e-9), age
        assert abs(planar(got)[2] - planar(want)[2]) < 1e-12


def test_the_reference_is_taken_at_the_stamp_not_newer():
    predictor = ReferencePredictor(max_horizon=1.0)
    for k in range(10):
        predictor.add(k * 10_000_000, circle(0.01 * k))
    assert np.allclose(predictor.predict(45_000_000)[:2], circle(0.045)[:2], atol=1e-9)
    assert np.array_equal(predictor.predict(30_000_000), circle(0.03))


def test_horizon_is_capped_and_one_sample_is_held():
    predictor = ReferencePredictor(max_horizon=0.1)
    predictor.add(0, circle(0.0))
    assert np.array_equal(predictor.predict(5 * 10**8), circle(0.0))
    predictor.add(10_000_000, circle(0.01))
    far = predictor.predict(10_000_000 + 10**9)
    assert np.allclose(far[:2], circle(0.11)[:2], atol=1e-9)


def worst_error(run: dict, t_from: float) -> float:
    """Worst follower |e_p| (m) for t > t_from, against the TRUE leader (not the one it saw)."""
    names = list(run["vehicle_names"])
    lead, fidx = names.index("leader"), [names.index(f) for f in run["follower_names"]]
    f_c = np.stack([run["status.commanded.distance"], run["status.commanded.bearing"]], -1)
    pl = np.asarray(run["planar"])
    worst = worst_norm(position_error_leader_axes(pl[:, lead], pl[:, fidx], f_c))
    return window_max(run["t"], worst, t_from)


def over_link(delay_steps: int, loss: float, t_end: float = 16.0, **kw) -> float:
    """Worst V-shape error (t > 8 s) with every follower behind a delayed, lossy link."""
    setup = build_setup("v_shape", None, {"t_end": t_end})
    return worst_error(run_over_link(setup, delay_steps, delay_steps, loss, **kw), 8.0)


def test_link_model_without_delay_or_loss_is_the_offline_run():
    setup = build_setup("v_shape", None, {"t_end": 2.0})
    ref = run_offline(setup)
    for compensate in (True, False):
        got = run_over_link(setup, 0, 0, 0.0, compensate=compensate)
        assert np.array_equal(got["poses"], ref["poses"])
        assert np.array_equal(got["commands"], ref["commands"])


def test_predictor_keeps_the_formation_when_only_the_leader_is_late_and_lossy():
    """100 ms + 20 % loss on the leader's pose only (own localisation on board). Measured
    (default preset, t > 8 s of 16 s): 0.038 m, against 0.011 m without a link: the runtime's
    constant-turn extrapolation of the leader over 100 ms, blind to its acceleration, costs
    the rest; without the predictor 3.9 m."""
    with_predictor = over_link(10, 0.2, own_over_link=False)
    # t > 8 s of 10 s: a lower bound on the worst error of a shorter window (3.93 m, as of 16 s)
    without = over_link(10, 0.2, own_over_link=False, max_prediction=0.0, t_end=10.0)
    assert with_predictor <= 0.08, with_predictor
    assert without > 10.0 * with_predictor  # the stale leader alone would break the formation


def test_delay_compensation_keeps_the_whole_loop_with_100ms_and_20_percent_loss():
    """Own pose, leader pose and command all cross the link (100 ms each way, 20 % loss).
    Measured (default preset, t > 8 s of 16 s): 0.125 m (the engineered preset: 0.31 m);
    without compensation 1.2 m (a 20-step round trip: inside the precise loop's delay margin
    of 28 steps, so it does not diverge as the engineered preset's, margin 2 steps, did)."""
    compensated = over_link(10, 0.2)
    assert compensated <= 0.25, compensated
    assert over_link(10, 0.2, compensate=False, t_end=10.0) > 5.0 * compensated


# --- the own-motion (Smith) predictor and the link clock ---------------------------------------

def test_own_motion_replay_equals_the_kinematic_world():
    dt, state = 0.01, np.array([[3.0, -2.0, 0.4]])
    predictor = OwnMotionPredictor(dt)
    rng = np.random.default_rng(1)
    start = from_planar(state[0])
    for step in range(20):
        command = np.zeros(6)
        command[0], command[5] = rng.uniform(5, 30), rng.uniform(-0.5, 0.5)
        predictor.record(100 + step, command)
        state = Unicycle().step(state, command[None], dt)
    got = predictor.predict(start, 100, 120)
    assert np.allclose(got[:2], state[0, :2], atol=1e-9)
    assert abs(planar(got)[2] - np.arctan2(np.sin(state[0, 2]), np.cos(state[0, 2]))) < 1e-12
    assert np.array_equal(predictor.predict(start, 120, 120), start)


def test_own_motion_holds_the_newest_command_and_zero_before_any():
    predictor = OwnMotionPredictor(0.01)
    first, second, third = (np.eye(6)[0] * v for v in (1.0, 2.0, 3.0))
    predictor.record(10, first)
    predictor.record(12, second)
    predictor.record(12, third)                 # superseded before it acted: the newer one holds
    assert np.array_equal(predictor.in_force(9), np.zeros(6))
    assert np.array_equal(predictor.in_force(11), first)
    assert np.array_equal(predictor.in_force(50), third)
    predictor.record(11, second)                # a later answer for an earlier step replaces both
    assert np.array_equal(predictor.in_force(12), second)


def test_link_clock_gives_the_step_a_command_acts_on():
    dt = 10_000_000
    clock = LinkClock(dt)
    assert clock.apply_stamp(50 * dt, 123) == 50 * dt            # no origin: no compensation
    origin = 1_000_000_000_000
    clock.set_origin(origin)
    for k, jitter in ((40, 3_000_000), (41, 1_000_000), (42, 7_000_000)):
        clock.arrival(k * dt, origin + k * dt + 100_000_000 + jitter)   # 100 ms link + jitter
    assert clock.downlink_ns() == 101_000_000
    now = origin + 42 * dt + 107_000_000                         # answering the pose of step 42
    assert clock.apply_stamp(42 * dt, now) == (42 + 20) * dt     # + 10.7 down + 10.1 up
    fixed = LinkClock(dt, uplink_ns=0)
    fixed.set_origin(origin)
    assert fixed.apply_stamp(42 * dt, now) == (42 + 10) * dt
    assert fixed.apply_stamp(60 * dt, now) == 60 * dt            # never before the answered pose

"""The reference predictor: exact on constant-turn motion, and what it buys over a slow link."""

from __future__ import annotations

import numpy as np
import pytest

from formation_ctrl.geometry import desired_position
from formation_ctrl.pose import from_planar, planar
from formation_ctrl.prediction import ReferencePredictor
from sim_world.scenario import build_setup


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


def leader_over_slow_link(delay_steps: int, loss: float, predict: bool, t_end: float = 16.0,
                          seed: int = 0) -> float:
    """Worst follower error (t > 8 s) of the V-shape when the leader pose arrives late and lossy
    (the followers' own poses are local), as the follower node handles it in real time."""
    setup = build_setup("v_shape", None, {"t_end": t_end})
    world = setup.make_world()
    names = list(setup.world_vehicles)
    lead, fidx = names.index("leader"), [names.index(f) for f in setup.follower_names]
    controllers = [setup.make_controller(f) for f in setup.follower_names]
    predictors = [ReferencePredictor(0.5) for _ in controllers]
    rng = np.random.default_rng(seed)
    history, worst = [], 0.0
    for k in range(setup.n_steps):
        poses = world.poses()
        history.append(poses[lead])
        stamp = k * 10_000_000
        commands = np.zeros((len(controllers), 6))
        for j, c in enumerate(controllers):
            kr = k - delay_steps
            if kr >= 0 and rng.random() >= loss:
                predictors[j].add(kr * 10_000_000, history[kr])
            if not predictors[j].samples:
                predictors[j].add(0, history[0])
            ref = predictors[j].predict(stamp) if predict else predictors[j].samples[-1][1]
            commands[j] = c.step(setup.time(k), ref[None], poses[fidx[j]])
            if setup.time(k) > 8.0:   # error against the TRUE leader, not the one it saw
                params = setup.controller_params(setup.follower_names[j])
                slot = desired_position(planar(poses[lead]), params["spec.distance"],
                                        params["spec.bearing"])
                worst = max(worst, float(np.linalg.norm(slot - poses[fidx[j], :2])))
        world.step(commands)
    return worst


@pytest.fixture(scope="module")
def nominal() -> float:
    return leader_over_slow_link(0, 0.0, predict=False)


def test_predictor_keeps_the_formation_with_100ms_and_20_percent_loss(nominal):
    with_predictor = leader_over_slow_link(10, 0.2, predict=True)
    without = leader_over_slow_link(10, 0.2, predict=False)
    assert with_predictor <= 2.0 * nominal, (with_predictor, nominal)
    assert without > 2.0 * nominal          # the stale leader alone would break the target

"""V-shape scenario end to end (offline loop, setup contract, spec §15 table within 15 %)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.evaluation.metrics import first_time_below, settle_time_below, window_max
from formation_ctrl.pose import from_planar, planar
from formation_ctrl.schemes import scheme_names
from formation_ctrl.schemes.nn_leader_follower.controller import controller_from_params
from sim_world.offline import run_offline
from sim_world.scenario import ScenarioError, load_scenario
from sim_world.schemes.nn_leader_follower.builder import build_setup
from sim_world.schemes.nn_leader_follower.studies import spec_row as nn_leader_follower_summary

from support.monitor import assert_never_trips

_RUNS: dict[str, dict] = {}
# presets whose batched path (run_offline fast=True) equals the reference loop bit for bit over
# the whole scenario (every array; test_fast_path_equals_reference_loop asserts it for
# true_delta, whose reference loop it needs); precise's batched path rounds differently: its
# reference loop, what the nodes run, is the run checked
_FAST = {"literal", "no_nn", "engineered"}


def run(preset: str) -> dict:
    if preset not in _RUNS:
        _RUNS[preset] = run_offline(build_setup(load_scenario("v_shape"), preset),
                                    fast=preset in _FAST)
    return _RUNS[preset]


def summary(preset: str) -> dict:
    return nn_leader_follower_summary(run(preset))


def test_setup_contract() -> None:
    setup = build_setup(load_scenario("v_shape"))
    assert setup.world_vehicles == ["leader", "f1", "f2", "f3"]
    assert setup.follower_names == ["f1", "f2", "f3"] and setup.reference_names == ["leader"]
    assert setup.t_start == -0.5 and setup.n_steps == 2550 and setup.preset == "precise"
    assert "nn_leader_follower" in scheme_names() and "virtual_leader" in scheme_names()
    params = setup.controller_params("f3")
    assert params["spec.distance"] == pytest.approx(15.7479, abs=1e-4)
    assert params["spec.bearing"] == pytest.approx(0.3197, abs=1e-4)
    assert params["dt"] == 0.01 and params["preinit.time"] == 0.5
    for v in params.values():
        assert isinstance(v, (str, float, int, bool)) or (
            isinstance(v, list) and all(isinstance(x, (float, str)) for x in v))
    world = setup.make_world()
    p0 = planar(world.poses())
    np.testing.assert_allclose(p0[0], [-12.5, 0, 0], atol=1e-12)        # leader at t = -0.5
    np.testing.assert_allclose(p0[2, :2], [-34.5, 14.0], atol=1e-12)     # f2, rear-left
    assert p0[2, 2] == pytest.approx(math.atan2(-14.0, 22.0))           # pointing at the leader
    # make_controller == controller_from_params(controller_params(name))
    a, b = setup.make_controller("f2"), controller_from_params(setup.controller_params("f2"))
    poses = world.poses()
    for k in range(5):
        assert np.array_equal(a.step(setup.time(k), poses[:1], poses[2]),
                              b.step(setup.time(k), poses[:1], poses[2]))
    world.step(np.tile([5.0, 0, 0, 0, 0, 0.1], (3, 1)))
    p1 = planar(world.poses())
    np.testing.assert_allclose(p1[0], [-12.25, 0, 0], atol=1e-12)        # leader ignores commands
    assert world.t == pytest.approx(-0.49)


def test_offline_series_shapes_and_leader() -> None:
    out = run("engineered")
    k = 2551
    assert out["t"].shape == (k,) and out["t"][0] == -0.5 and out["t"][-1] == pytest.approx(25.0)
    assert out["poses"].shape == (k, 4, 7) and out["commands"].shape == (k, 3, 6)
    assert out["status.formation_error"].shape == (k, 3, 2)
    assert out["status.leader_term_estimate"].shape == (k, 3, 2)
    tr = build_setup(load_scenario("v_shape")).leader_trajectory
    np.testing.assert_allclose(out["planar"][50:, 0, :2], tr.state[:, :2], atol=1e-9)
    np.testing.assert_allclose(out["leader_velocity"][50:], tr.nu, atol=0)
    assert not out["status.heading_flip"].any()
    assert np.all(out["commands"][:, :, 1] == 0.0)
    # the followers' own poses went through the quaternion form
    np.testing.assert_allclose(from_planar(out["planar"]), out["poses"], atol=1e-15)


def test_metric_functions() -> None:
    t = np.arange(0, 10, 1.0)
    x = np.array([5, 3, 0.5, 2, 0.5, 0.2, 0.1, 0.05, 0.04, 0.03])
    assert first_time_below(t, x, 1.0) == 2.0
    assert settle_time_below(t, x, 1.0) == 4.0
    assert math.isnan(first_time_below(t, x, 0.01))
    assert math.isnan(settle_time_below(t, np.r_[x[:-1], 2.0], 1.0))
    assert window_max(t, x, 4.0) == 0.2


# spec §15 (prototype) values; tolerance 15 %
@pytest.mark.parametrize("preset,key,expected", [
    ("literal", "max_ss", 0.82),
    ("literal", "max_post", 0.70),
    ("literal", "ss_distance", 0.80),
    ("true_delta", "max_ss", 0.067),
    ("true_delta", "max_post", 0.00096),
    ("true_delta", "first<0.1", 2.18),
    ("true_delta", "settle<0.01", 15.54),
    ("no_nn", "max_ss", 11.4),
    ("no_nn", "max_post", 9.1),
    ("engineered", "max_ss", 0.105),
    ("engineered", "first<0.1", 4.35),
    ("engineered", "settle<0.01", 20.72),
    ("engineered", "rms_delta1", 0.126),
])
def test_v_shape_table(preset: str, key: str, expected: float) -> None:
    assert summary(preset)[key] == pytest.approx(expected, rel=0.15)


@pytest.mark.parametrize("preset", ["precise", "literal"])
def test_shipped_scenario_never_trips_the_health_monitor(preset: str) -> None:
    """v_shape's default preset (precise) and the seed's literal law, which never converges,
    run without a health-monitor trip (every shipped scenario does; the runs shared here)."""
    assert_never_trips(run(preset), load_scenario("v_shape")["dt"])


def test_v_shape_engineered_bounds_and_literal_never_converges() -> None:
    eng = summary("engineered")
    assert eng["max_ss"] <= 0.11 and eng["max_post"] <= 0.005
    assert 3.0 <= eng["max_gain"] < 8.0 and eng["flip_steps"] == 0
    lit = summary("literal")
    assert math.isnan(lit["first<0.1"]) and 25.0 <= lit["speed_min"] < lit["speed_max"] < 37.0


def test_v_shape_precise_beats_the_seed_claim_with_the_leader_motion_unknown() -> None:
    """The default preset (leader motion estimated from its poses, yaw-lag inverse, mid-step
    speed) within the seed's +-1 mm after the maneuver and 1 cm through it (measured: 3.5 mm
    for t > 10 s, 0.18 mm for t > 21 s, first below 0.1 m at 2.82 s; the lockstep DDS run is
    the same run)."""
    out = run("precise")
    m = summary("precise")
    m10 = nn_leader_follower_summary(out, t_ss=10.0)
    assert m10["max_ss"] <= 0.006 and m["max_post"] <= 0.0005
    assert m["first<0.1"] <= 3.2 and m["flip_steps"] == 0
    assert m["rms_delta1"] < 0.02 and m["rms_delta2"] < 0.002
    est = out["status.reference_motion_estimate"]            # [vx, vy, r, ax, ay, r_dot]
    assert est.shape == (len(out["t"]), 3, 6)
    psi = out["planar"][:, 0, 2]
    nu = out["leader_velocity"]
    vx = np.cos(psi) * nu[:, 0] - np.sin(psi) * nu[:, 1]
    sel = out["t"] > 0.0
    assert np.max(np.abs(est[sel, :, 0] - vx[sel, None])) < 0.01
    assert np.max(np.abs(est[sel, :, 2] - nu[sel, None, 2])) < 1e-3


@pytest.mark.parametrize("change,field", [
    ({"formation": {"type": "hexagon"}}, "formation.type"),
    ({"controller": {"preset": "magic"}}, "controller.preset"),
    ({"controller": {"overrides": {"gain.k9": 1.0}}}, "controller.overrides"),
    ({"followers": []}, "followers"),
])
def test_invalid_scenario_raises(change: dict, field: str) -> None:
    sc = load_scenario("v_shape")
    sc.update(change)
    with pytest.raises(ScenarioError, match=field):
        build_setup(sc)


def test_fast_path_equals_reference_loop() -> None:
    ref = run("true_delta")
    fast = run_offline(build_setup(load_scenario("v_shape"), "true_delta"), fast=True)
    assert set(fast) == set(ref)
    for key, val in ref.items():
        if isinstance(val, np.ndarray):
            assert np.array_equal(val, fast[key], equal_nan=True), key

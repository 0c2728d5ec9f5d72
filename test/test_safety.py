"""Decentralized collision avoidance: range sensor, CBF safety filter, hexagon_safe scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.params import ParameterError
from formation_ctrl.pose import from_planar
from formation_ctrl.safety import (
    SAFETY_PARAMETERS,
    ClarabelQP,
    SafeController,
    cbf_rows,
    single_constraint,
    solve_filter,
)
from formation_ctrl.schemes.virtual_leader import SCHEME
from formation_ctrl.schemes.virtual_leader import controller as vl
from sim_world.offline import run_offline
from sim_world.range_sensor import RangeSensor, sensor_from_config
from sim_world.scenario import ScenarioError, load_scenario
from sim_world.schemes.virtual_leader.builder import build_setup
from sim_world.schemes.virtual_leader.studies import random_start_states, simulate_random_starts

# 24 s: over 30 s every run here settled (< 0.1 m for good) by 21.1 s (literal_P filtered;
# the others by 20.4 s), its closest pair before 7.2 s, the filter's last action before 9.4 s:
# the same figures as over 30 s (a run not settled by 24 s fails its t_settle assertion)
T_END_STEPS = 2400


def _hexagon_states(sc: dict) -> np.ndarray:
    f = sc["followers"]
    return np.stack([f["x"], f["y"], f["heading"], f["speed"]], -1)[None]


# --------------------------------------------------------------------------------------------
# range sensor
# --------------------------------------------------------------------------------------------

def test_range_sensor_body_frame_radius_and_order():
    poses = from_planar(np.array([[0.0, 0.0, math.pi / 2], [0.0, 3.0, 0.0], [-1.0, 0.0, 1.0],
                                  [30.0, 0.0, 0.0]]))
    out = RangeSensor(radius=10.0).measure(poses, [0, 1, 3])
    # vehicle 0 heads north: (0, 3) is 3 m ahead, (-1, 0) is 1 m to the left; nearest first
    np.testing.assert_allclose(out[0], [[0.0, 1.0, 0.0], [3.0, 0.0, 0.0]], atol=1e-12)
    # vehicle 1 heads east: vehicle 0 is 3 m to its right, vehicle 2 at (-1, -3)
    np.testing.assert_allclose(out[1], [[0.0, -3.0, 0.0], [-1.0, -3.0, 0.0]], atol=1e-12)
    assert out[2].shape == (0, 3)                      # 30 m away: nobody within 10 m


def test_range_sensor_noise_dropout_seeded_and_blocks():
    rng = np.random.default_rng(0)
    poses = from_planar(np.column_stack([rng.uniform(-5, 5, (12, 2)), rng.uniform(-3, 3, 12)]))
    a = RangeSensor(50.0, 0.1, 0.3, seed=7).measure(poses, range(12))
    b = RangeSensor(50.0, 0.1, 0.3, seed=7).measure(poses, range(12))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    kept = sum(len(x) for x in a) / (12 * 11)
    assert 0.5 < kept < 0.9                            # dropout 0.3
    assert RangeSensor(50.0, dropout=1.0).measure(poses, [0])[0].shape == (0, 3)
    rel, valid = RangeSensor(50.0, block=4).measure_dense(poses)
    assert rel.shape == (12, 3, 3) and valid.all()      # three independent worlds of 4
    true = np.linalg.norm(poses[[4, 6, 7], :2] - poses[5, :2], axis=-1)
    np.testing.assert_allclose(np.sort(np.linalg.norm(rel[5], axis=-1)), np.sort(true))
    with pytest.raises(ValueError, match="sensing.radius"):
        sensor_from_config({"radius": -1.0})
    with pytest.raises(ValueError, match="unknown"):
        sensor_from_config({"radius": 5.0, "range": 3})


def test_world_neighbors_idempotent_within_a_step():
    setup = build_setup(load_scenario("hexagon_safe"))
    world = setup.make_world()
    first, again = world.neighbors(), world.neighbors()
    assert len(first) == 6 and all(np.array_equal(x, y) for x, y in zip(first, again))
    world.step(np.tile([10.0, 0, 0, 0, 0, 0], (6, 1)))
    assert not all(np.array_equal(x, y) for x, y in zip(first, world.neighbors()))


# --------------------------------------------------------------------------------------------
# CBF and QP
# --------------------------------------------------------------------------------------------

def test_cbf_rows_match_finite_differences_of_h():
    """For a neighbour moving at constant velocity and share = 1:
    L mu - b == h'' + 2 g h' + g^2 h along the unicycle's motion (finite differences)."""
    g, d_s, a, r = 1.7, 2.5, 0.8, -0.6
    x0 = np.array([1.0, 2.0, 0.4, 3.0])                # own x, y, psi, u
    pj0, vj = np.array([6.0, 4.0]), np.array([-1.0, 0.5])

    def h_of(t):
        # closed-form unicycle under constant (a, r): integrate finely
        n = 4000
        s = np.linspace(0.0, t, n + 1)
        psi = x0[2] + r * s
        u = x0[3] + a * s
        vx, vy = u * np.cos(psi), u * np.sin(psi)
        px = x0[0] + np.trapezoid(vx, s) if t > 0 else x0[0]
        py = x0[1] + np.trapezoid(vy, s) if t > 0 else x0[1]
        p = np.array([px, py]) - (pj0 + vj * t)
        return p @ p - d_s ** 2

    e = 1e-3
    hm, h0, hp = h_of(0.0), h_of(e), h_of(2 * e)
    hd = (hp - hm) / (2 * e)
    hdd = (hp - 2 * h0 + hm) / e ** 2
    p = x0[:2] - pj0
    v = x0[3] * np.array([math.cos(x0[2]), math.sin(x0[2])]) - vj
    L, b, h = cbf_rows(p[None, None], v[None, None], np.array([x0[2]]), np.array([x0[3]]),
                       d_s, g, share=1.0)
    assert h[0, 0] == pytest.approx(hm, rel=1e-12)
    # the derivatives were taken around t = e: compare with the exact value there
    lhs = L[0, 0] @ [a, r] - b[0, 0]
    rhs_at_e = hdd + 2 * g * hd + g * g * h0
    assert lhs == pytest.approx(rhs_at_e, rel=2e-3)


def test_closed_form_equals_qp_single_constraint():
    rng = np.random.default_rng(3)
    qp = ClarabelQP()
    n_active = 0
    for _ in range(200):
        lim = rng.uniform(0.5, 5.0, 2) * rng.choice([1.0, np.inf], 2, p=[0.7, 0.3])
        lo, hi = -lim, lim
        mu_nom = np.clip(rng.normal(0, 2, 2), lo, hi)
        w = np.array([1.0, rng.uniform(0.5, 100.0)])
        L = rng.normal(0, 1, 2)
        b = L @ mu_nom + rng.normal(0.5, 1.0)
        cf, feas = single_constraint(mu_nom, w, L, b, lo, hi)
        if not feas or b <= L @ mu_nom:                # inactive: cf == mu_nom, no QP is run
            np.testing.assert_array_equal(cf, mu_nom) if feas else None
            continue
        n_active += 1
        ref = qp.solve(mu_nom, w, L[None], np.array([b]), lo, hi)
        np.testing.assert_allclose(cf, ref, atol=1e-6 * (1 + np.abs(ref).max()))
        assert L @ cf >= b - 1e-9 and np.all(cf >= lo - 1e-12) and np.all(cf <= hi + 1e-12)
    assert n_active > 80


def test_auto_equals_qp_with_several_constraints():
    rng = np.random.default_rng(4)
    n, m = 300, 3
    mu_nom = rng.normal(0, 2, (n, 2))
    w = np.column_stack([np.ones(n), rng.uniform(1, 50, n)])
    L = rng.normal(0, 1, (n, m, 2))
    x_ok = rng.uniform(-5, 5, (n, 2))                  # a feasible point: the QPs are feasible
    b = np.einsum("nmc,nc->nm", L, x_ok) - rng.exponential(1.0, (n, m))
    use = rng.random((n, m)) < 0.8
    lo, hi = np.full((n, 2), -20.0), np.full((n, 2), 20.0)
    auto, act_a, qp_a = solve_filter(mu_nom, w, L, b, use, lo, hi, ClarabelQP(), "auto")
    ref, act_q, qp_q = solve_filter(mu_nom, w, L, b, use, lo, hi, ClarabelQP(), "qp")
    np.testing.assert_array_equal(act_a, act_q)
    assert 0 < qp_a.sum() < act_a.sum()                # both paths exercised
    np.testing.assert_allclose(auto, ref, atol=1e-6)
    lhs = np.einsum("nmc,nc->nm", L, auto)
    assert np.all(~use | (lhs >= b - 1e-6))            # feasible within the box here


def test_infeasible_box_gives_least_violating_command():
    qp = ClarabelQP()
    mu = qp.solve(np.zeros(2), np.ones(2), np.array([[1.0, 0.0]]), np.array([5.0]),
                  np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    np.testing.assert_allclose(mu, [1.0, 0.0], atol=1e-6)
    assert qp.infeasible == 1 and qp.failures == 0


# --------------------------------------------------------------------------------------------
# SafeController and parameters
# --------------------------------------------------------------------------------------------

def test_filter_inactive_when_far_apart():
    refs = np.array([[0, 0, 0, 0, 0, 0, 1.0], [10, 0, 0, 0, 0, 0, 1.0]])
    own = from_planar(np.array([20.0, -20.0, 0.3]))
    plain = vl.controller_from_params({"initial_speed": 3.0})
    safe = vl.controller_from_params({"initial_speed": 3.0, "safety.enabled": True})
    assert isinstance(safe, SafeController) and SCHEME.needs({"safety.enabled": True}).neighbors
    for k in range(5):
        far = np.array([[15.0, 3.0, 0.0], [-12.0, -9.0, 0.0]])   # >= 15 m, no closing motion
        c1 = plain.step(0.01 * k, refs, own)
        c2 = safe.step(0.01 * k, refs, own, neighbors=far)
        np.testing.assert_array_equal(c1, c2)
        st = safe.status()
        assert st["safety_active"] is False and st["safety_correction"] == 0.0
    assert safe.status()["commanded_speed"] == plain.status()["commanded_speed"]


def test_head_on_pair_is_kept_apart():
    """Two vehicles driven head-on at each other by their nominal law (slots swapped through
    each other): with the filter they never come closer than 2 m."""
    from sim_world.schemes.virtual_leader.vehicles import SpeedUnicycleWorld
    for enabled in (False, True):
        ctl = vl.batch_from_params([
            {"vehicle": "a", "initial_speed": 5.0, "spec.distance": 10.0, "spec.bearing": 0.0,
             "safety.enabled": enabled},
            {"vehicle": "b", "initial_speed": 5.0, "spec.distance": 10.0,
             "spec.bearing": math.pi, "safety.enabled": enabled}])
        world = SpeedUnicycleWorld(np.array([[-12.0, 0.0, 0.0, 5.0], [12.0, 0.02, math.pi, 5.0]]),
                                   0.01, 0.0, RangeSensor(20.0))
        refs = np.array([[0, 0, 0, 0, 0, 0, 1.0], [10.0, 0, 0, 0, 0, 0, 1.0]])  # static VLs
        dmin = np.inf
        for k in range(600):
            kw = {"neighbors": world.neighbors()} if enabled else {}
            world.step(ctl.step(0.01 * k, refs, world.poses(), **kw))
            dmin = min(dmin, float(np.linalg.norm(world.x[0, :2] - world.x[1, :2])))
        if enabled:
            assert dmin > 2.4
        else:
            assert dmin < 1.0


def test_safety_parameters_exposed_flat_and_runtime():
    names = {s.name for s in vl.PARAMETERS}
    assert {s.name for s in SAFETY_PARAMETERS} <= names
    for s in SAFETY_PARAMETERS:                         # ROS-compatible types only
        assert type(s.default) in (bool, int, float, str)
    assert not isinstance(vl.controller_from_params({}), SafeController)
    assert not isinstance(vl.controller_from_params({"safety.enabled": False}), SafeController)
    safe = vl.controller_from_params({"safety.enabled": True, "safety.gamma": 3.0})
    assert safe.params["safety.gamma"] == 3.0 and safe.params["spec.distance"] == 10.0
    safe.update_params({"safety.distance": 3.0, "spec.distance": 8.0})
    assert safe.params["safety.distance"] == 3.0 and safe.params["spec.distance"] == 8.0
    with pytest.raises(ParameterError, match="safety.gamma"):
        safe.update_params({"safety.gamma": -1.0, "spec.distance": 5.0})
    assert safe.params["spec.distance"] == 8.0          # nothing changed
    with pytest.raises(ParameterError):
        safe.update_params({"safety.distance": 4.0, "spec.distance": -5.0})
    assert safe.params["safety.distance"] == 3.0
    safe.update_params({"safety.enabled": False})       # switched off at runtime: pass-through
    assert safe.params["safety.enabled"] is False
    with pytest.raises(ParameterError, match="2-D"):
        vl.controller_from_params({"model": "uuv", "safety.enabled": True})


def test_scenario_validation():
    sc = load_scenario("hexagon_safe")
    setup = build_setup(sc)
    p = setup.controller_params("f3")
    assert p["safety.enabled"] is True and p["safety.distance"] == 2.5
    assert all(isinstance(v, (str, float, int, bool, list)) for v in p.values())
    assert isinstance(setup.make_controller("f3"), SafeController)
    assert setup.make_controller("f3").params == vl.controller_from_params(p).params
    bad = dict(sc)
    bad.pop("sensing")
    with pytest.raises(ScenarioError, match="sensing"):
        build_setup(bad)
    with pytest.raises(ScenarioError, match="safety.radius"):
        build_setup(dict(sc, safety={"enabled": True, "radius": 3.0}))


# --------------------------------------------------------------------------------------------
# the hexagon and random starts
# --------------------------------------------------------------------------------------------

def _ten_random_starts() -> np.ndarray:
    """10 seeded random starts (as the scaled scenarios draw them, min. separation 5 m)."""
    return random_start_states(10, 6, seed=11, min_separation=5.0)


@pytest.fixture(scope="module")
def rigid_c_unfiltered() -> dict:
    """rigid_C without the filter from the hexagon's start (run 0) and the ten random starts
    (runs 1-10) as one batch: without the filter no sensor noise is drawn, so every run's
    numbers are those of its own batch (byte-equal)."""
    sc = load_scenario("hexagon_safe")
    x0 = np.concatenate([_hexagon_states(sc), _ten_random_starts()])
    return simulate_random_starts(build_setup(sc, "rigid_C"), x0, n_steps=T_END_STEPS,
                                  safety=False)


def _runs(res: dict, runs: slice) -> dict:
    """The per-run series of :func:`simulate_random_starts`'s result ``res`` for ``runs``."""
    return {"max_error": res["max_error"][:, runs], "min_pair_run": res["min_pair_run"][runs],
            "t_settle": res["t_settle"][runs]}


@pytest.mark.parametrize("preset", ["literal_P", "rigid_C", "rigid_P"])
def test_hexagon_safe_no_pair_below_2m_and_convergence(preset, rigid_c_unfiltered):
    sc = load_scenario("hexagon_safe")
    setup = build_setup(sc, preset)
    x0 = _hexagon_states(sc)
    off = (_runs(rigid_c_unfiltered, slice(0, 1)) if preset == "rigid_C" else
           simulate_random_starts(setup, x0, n_steps=T_END_STEPS, safety=False))
    on = simulate_random_starts(setup, x0, n_steps=T_END_STEPS)
    print(f"{preset}: min pair {off['min_pair_run'][0]:.3f} m -> {on['min_pair_run'][0]:.3f} m, "
          f"t(<0.1 m) {off['t_settle'][0]:.2f} s -> {on['t_settle'][0]:.2f} s")
    assert off["min_pair_run"][0] < 1.0                # the unfiltered transient collides
    assert on["min_pair_run"][0] > 2.0
    assert on["t_settle"][0] <= 1.5 * off["t_settle"][0]
    assert on["safety_active"].any()


def test_hexagon_default_preset_filter_never_acts():
    """literal_C keeps >= 3.46 m unfiltered: the filter never modifies a command."""
    sc = load_scenario("hexagon_safe")
    setup = build_setup(sc)
    on = simulate_random_starts(setup, _hexagon_states(sc), n_steps=1000)
    off = simulate_random_starts(setup, _hexagon_states(sc), n_steps=1000, safety=False)
    assert not on["safety_active"].any()
    np.testing.assert_array_equal(on["max_error"], off["max_error"])


def test_run_offline_reference_loop_equals_fast_path():
    sc = dict(load_scenario("hexagon_safe"), t_end=5.0)
    setup = build_setup(sc, "rigid_C")
    ref = run_offline(setup)
    fast = run_offline(setup, fast=True)
    np.testing.assert_allclose(ref["poses"], fast["poses"], atol=1e-9)
    assert ref["status.safety_active"].shape == (501, 6) and ref["status.safety_active"].any()
    np.testing.assert_allclose(ref["status.safety_correction"], fast["status.safety_correction"],
                               atol=1e-7)
    pos = ref["poses"][:, :, :2]
    iu, ju = np.triu_indices(6, 1)
    assert np.linalg.norm(pos[:, iu] - pos[:, ju], axis=-1).min() > 2.0


def test_ten_random_starts_with_and_without_filter(rigid_c_unfiltered):
    """10 seeded random starts (as the scaled scenarios draw them, minimum initial separation
    5 m), rigid_C: no pair below 2 m with the filter; the unfiltered runs are reported."""
    setup = build_setup(load_scenario("hexagon_safe"), "rigid_C")
    off = _runs(rigid_c_unfiltered, slice(1, None))
    on = simulate_random_starts(setup, _ten_random_starts(), n_steps=T_END_STEPS)
    viol = np.nonzero(off["min_pair_run"] < 2.0)[0]
    print("unfiltered runs with a pair < 2 m:", viol.tolist(),
          np.round(off["min_pair_run"][viol], 3).tolist())
    assert len(viol) >= 3                              # the comparison has something to show
    assert on["min_pair_run"].min() > 2.0
    assert np.all(np.isfinite(on["t_settle"]))
    assert np.all(on["t_settle"] <= 1.5 * off["t_settle"])

"""Multibody (constraint-force) formation control: math against finite differences, the closed
loop against spec MULTIBODY_CONSTRAINT_FORMATION §9.1 (within 10 %)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.params import ParameterError
from formation_ctrl.pose import from_planar
from formation_ctrl.schemes.multibody import car, estimator, solver
from formation_ctrl.schemes.multibody import controller as mb
from formation_ctrl.schemes.multibody import vehicle_model as dyn
from formation_ctrl.slots import body_offset_slot_rates
from sim_world.offline import run_offline
from sim_world.scenario import ScenarioError, build_setup, load_scenario
from sim_world.schemes.multibody.studies import spec_figures as summarize

from support.analysis import actuated_solve
from support.monitor import assert_never_trips

MODEL = car.DesignModel()
RNG = np.random.default_rng(7)


def _state():
    eta = np.array([12.0, -3.0, 0.4])
    eta_dot = np.array([27.0 * math.cos(0.4) - 0.5, 27.0 * math.sin(0.4) + 0.3, 0.12])
    return eta, eta_dot


# ----------------------------------------------------------------------------- kinematics

@pytest.mark.parametrize("ell", [0.0, 2.0])
def test_jacobian_matches_finite_differences(ell):
    eta, eta_dot = _state()
    h = np.array([3.0, 1.0])
    w = solver.jacobian(eta, ell, heading=True)
    eps = 1e-6
    fd = np.column_stack([(solver.constraint(eta + eps * e, h, ell, 0.1)
                           - solver.constraint(eta - eps * e, h, ell, 0.1)) / (2 * eps)
                          for e in np.eye(3)])
    np.testing.assert_allclose(w, fd, atol=1e-8)
    # W' eta' = d/dt(W(eta(t))) eta'
    dw = (solver.jacobian(eta + eps * eta_dot, ell, True)
          - solver.jacobian(eta - eps * eta_dot, ell, True)) / (2 * eps)
    np.testing.assert_allclose(solver.jacobian_dot_eta_dot(eta, eta_dot, ell, True), dw @ eta_dot, atol=1e-6)


def test_slot_derivatives_match_finite_differences():
    def leader(t):
        return np.array([25 * t + 0.3 * t ** 3, 2 * t ** 2, 0.1 * t + 0.05 * t ** 2])

    def offset(t):
        return np.array([-10 + math.sin(t), 3 * math.cos(0.5 * t)])

    t, e = 1.3, 1e-4
    def d1(f, t):
        return (f(t + e) - f(t - e)) / (2 * e)

    def d2(f, t):
        return (f(t + e) - 2 * f(t) + f(t - e)) / e ** 2

    def h_of(s):
        return body_offset_slot_rates(leader(s), d1(leader, s), d2(leader, s), offset(s),
                                      d1(offset, s), d2(offset, s))[0]
    h, hd, hdd = body_offset_slot_rates(leader(t), d1(leader, t), d2(leader, t), offset(t),
                                        d1(offset, t), d2(offset, t))
    np.testing.assert_allclose(hd, d1(h_of, t), atol=1e-6)
    np.testing.assert_allclose(hdd, d2(h_of, t), atol=2e-3)


def test_inertial_transformation_cancels_coriolis():
    """§4: with M = diag(m, m, Iz), M_eta = M and n_eta = R (n without Coriolis)."""
    eta, eta_dot = _state()
    nu = car.rot3(eta[2]).T @ eta_dot
    m_eta, n_eta = car.n_inertial(eta, eta_dot, MODEL.n_body(nu), MODEL.mass_matrix)
    np.testing.assert_allclose(m_eta, MODEL.mass_matrix, atol=1e-9)
    u, v, r = nu
    no_coriolis = MODEL.n_body(nu) - np.array([-MODEL.m * v * r, MODEL.m * u * r, 0.0])
    np.testing.assert_allclose(n_eta, car.rot3(eta[2]) @ no_coriolis, rtol=1e-12, atol=1e-8)


def test_design_model_equals_linear_plant():
    """M nu' + n = B mu of the controller is the plant
    formation_ctrl.schemes.multibody.vehicle_model (linear tyres)."""
    p = dyn.VehicleParams()
    x = dyn.initial_state(1.0, 2.0, 0.3, 28.0, 0.4, 0.08)
    mu = np.array([900.0, 0.03])
    dx = dyn.vehicle_dynamics(x, dyn.car_input(mu[0], mu[1]), p)
    nu_dot = np.linalg.solve(MODEL.mass_matrix, MODEL.input_matrix @ mu - MODEL.n_body(x[3:6]))
    np.testing.assert_allclose(dx[3:6], nu_dot, rtol=1e-12)


# ----------------------------------------------------------------------------- solves

def _terms(ell, heading):
    eta, eta_dot = _state()
    nu = car.rot3(eta[2]).T @ eta_dot
    m_eta, n_eta = car.n_inertial(eta, eta_dot, MODEL.n_body(nu), MODEL.mass_matrix)
    w = solver.jacobian(eta, ell, heading)
    wd = solver.jacobian_dot_eta_dot(eta, eta_dot, ell, heading)
    p = w.shape[0]
    hdd = RNG.normal(size=p)
    c, c_dot = RNG.normal(size=p), RNG.normal(size=p)
    return eta, eta_dot, nu, m_eta, n_eta, w, wd, hdd, c, c_dot


@pytest.mark.parametrize("ell", [0.0, 2.0])
def test_multiplier_solve_enforces_baumgarte_dynamics(ell):
    eta, eta_dot, nu, m_eta, n_eta, w, wd, hdd, c, c_dot = _terms(ell, heading=True)
    kp, kd = 1.0, 2.0
    tau0 = RNG.normal(size=3) * 100
    lam = solver.multiplier_solve(w, m_eta, tau0, n_eta, wd, -hdd, c, c_dot, kp, kd)
    eta_ddot = np.linalg.solve(m_eta, tau0 - n_eta - w.T @ lam)
    c_ddot = w @ eta_ddot + wd - hdd
    np.testing.assert_allclose(c_ddot, -kd * c_dot - kp * c, atol=1e-10)


@pytest.mark.parametrize("ell", [0.0, 2.0, 5.0])
def test_actuated_solve_equals_closed_form_and_enforces_constraint(ell):
    eta, eta_dot, nu, m_eta, n_eta, w, wd, hdd, c, c_dot = _terms(ell, heading=False)
    rb = car.rot3(eta[2]) @ MODEL.input_matrix
    mu = actuated_solve(w, m_eta, rb, n_eta, wd, hdd, c, c_dot, 1.0, 2.0)
    a_des = car.rot2(eta[2]).T @ (hdd - 2.0 * c_dot - 1.0 * c)
    closed = car.car_command(a_des, nu, MODEL, ell, nu[0])
    np.testing.assert_allclose(mu, closed, rtol=1e-9, atol=1e-9)
    eta_ddot = np.linalg.solve(m_eta, rb @ mu - n_eta)
    np.testing.assert_allclose(w @ eta_ddot + wd - hdd, -2.0 * c_dot - c, atol=1e-9)


def test_command_filter_is_exact():
    l, ld, lc, w = np.array([-13.0, 1.5]), np.array([0.2, -0.1]), np.array([-10.0, 0.0]), 1.0
    a, ad = mb.filter_step(l, ld, lc, w, 0.3)
    b, bd = mb.filter_step(*mb.filter_step(l, ld, lc, w, 0.1), lc, w, 0.2)
    np.testing.assert_allclose([a, ad], [b, bd], atol=1e-12)
    x, xd = l.copy(), ld.copy()  # fine Euler reference
    for _ in range(30000):
        x, xd = x + 1e-5 * xd, xd + 1e-5 * (w * w * (lc - x) - 2 * w * xd)
    np.testing.assert_allclose(a, x, atol=1e-4)


def test_leader_kalman_tracks_cubic_motion():
    kf = estimator.LeaderKalman((0.01, 0.01, 0.001), (30.0, 30.0, 3.0))
    for k in range(300):
        t = 0.01 * k
        kf.update(t, np.array([25 * t + 0.2 * t ** 3, 0.5 * t ** 2, 0.01 * t ** 3]))
    _, vel, acc, _ = kf.estimate()
    np.testing.assert_allclose(vel, [25 + 0.6 * t ** 2, t, 0.03 * t ** 2], atol=1e-3)
    np.testing.assert_allclose(acc, [1.2 * t, 1.0, 0.06 * t], atol=1e-2)


# ----------------------------------------------------------------------------- parameters

def test_make_controller_equals_controller_from_params_and_update_params():
    setup = build_setup("v_shape_multibody")
    params = setup.controller_params("f2")
    assert all(isinstance(v, (str, float, int, bool, list)) for v in params.values())
    ctrl = setup.make_controller("f2")
    assert ctrl.params == mb.controller_from_params(params).params
    with pytest.raises(ParameterError):
        ctrl.update_params({"gains.kp": 2.0, "limits.delta_max": -1.0})
    assert ctrl.params["gains.kp"] == 1.0  # unchanged: all or nothing
    with pytest.raises(ParameterError):
        ctrl.update_params({"variant": "fully_actuated"})  # not a runtime parameter
    ctrl.update_params({"spec.offset": [-12.0, 3.0, 0.0]})
    np.testing.assert_allclose(ctrl.l_cmd, [-12.0, 3.0])
    with pytest.raises(ParameterError):
        mb.controller_from_params({**params, "lookahead": -1.45})  # unstable zero dynamics


def test_invalid_scenario_content_raises_scenario_error():
    data = load_scenario("v_shape_multibody")
    data["followers"][0]["offset"] = [1.0]
    with pytest.raises(ScenarioError, match="offset"):
        build_setup(data)
    data = load_scenario("v_shape_multibody")
    data["plant"]["tyre"] = "magic"
    with pytest.raises(ScenarioError, match="tyre"):
        build_setup(data)


def test_invalid_input_is_rejected_and_command_held():
    ctrl = build_setup("v_shape_multibody").make_controller("f1")
    lead = from_planar(np.array([0.0, 0.0, 0.0]))
    own = from_planar(np.array([-13.0, 1.5, 0.0]))
    ctrl.step(-0.02, lead[None], own)
    cmd = ctrl.step(-0.01, lead[None] + [[0.25, 0, 0, 0, 0, 0, 0]], own + [0.27, 0, 0, 0, 0, 0, 0])
    bad = own.copy()
    bad[0] = math.nan
    np.testing.assert_array_equal(ctrl.step(0.0, lead[None], bad), cmd)
    assert ctrl.status()["input_rejected"] and ctrl.status()["missed_inputs"] == 1


# ----------------------------------------------------------------------------- closed loop

def _run(preset, t_end=None, never_trips=False):
    """The spec figures of an offline run (t_end s; None: the scenario's); ``never_trips``:
    also assert that no follower trips the health monitor."""
    setup = build_setup("v_shape_multibody", preset,
                        overrides={} if t_end is None else {"t_end": t_end})
    run = run_offline(setup)
    if never_trips:
        assert_never_trips(run, setup.dt)
    return summarize(setup, run)


@pytest.mark.parametrize("preset", ["underactuated_truth", "fully_actuated_truth"])
def test_spec_9_1_with_leader_acceleration_given(preset):
    m = _run(preset, 12.0)
    assert m["t_01"] == pytest.approx(5.28, rel=0.1)
    assert m["t_001"] == pytest.approx(8.05, rel=0.1)
    assert m["steady_max"] <= 1.8e-3 * 1.1
    assert m["peak_error"] == pytest.approx(3.35, rel=0.01)
    assert -1.30 * 1.1 <= m["ax_min"] and m["ax_max"] <= 2.39 * 1.1   # realistic, far from [-8, 5]
    if preset.startswith("underactuated"):
        assert -0.038 * 1.1 <= m["delta_min"] and m["delta_max"] <= 0.057 * 1.1  # |delta| << 0.5
        assert m["delta_rate_max_engaged"] <= 0.31 * 1.1


def test_spec_with_own_leader_estimate_within_3mm_after_10s():
    """The default, the follower's own leader estimate (leader_motion filter): max |e| for
    t >= 10 s within 3 mm (measured 2.07 mm; 1.89 mm with the leader's acceleration given);
    the shipped scenario (the whole manoeuvre, 25 s) never trips the health monitor."""
    assert load_scenario("v_shape_multibody")["default_preset"] == "underactuated"
    m = _run("underactuated", never_trips=True)
    assert m["steady_max"] <= 3e-3
    assert m["t_01"] < 6.0
    assert max(abs(m["delta_min"]), abs(m["delta_max"])) <= 0.5
    assert -8.0 <= m["ax_min"] and m["ax_max"] <= 5.0


def test_naive_projection_is_exact_for_cg_constraint():
    """§6.1: for ell = 0, the fully actuated position-only force with the yaw moment dropped and
    the lateral force realised by steering gives the same (F_x, delta) as the exact law."""
    eta, eta_dot, nu, m_eta, n_eta, w, wd, hdd, c, c_dot = _terms(0.0, heading=False)
    lam = solver.multiplier_solve(w, m_eta, np.zeros(3), n_eta, wd, -hdd, c, c_dot, 1.0, 2.0)
    tau = car.rot3(eta[2]).T @ (-w.T @ lam)
    assert abs(tau[2]) < 1e-9
    a_des = car.rot2(eta[2]).T @ (hdd - 2.0 * c_dot - c)
    fx, delta = car.car_command(a_des, nu, MODEL, 0.0, nu[0])
    np.testing.assert_allclose([fx, delta], [tau[0], tau[1] / MODEL.cf], rtol=1e-9)


@pytest.mark.parametrize("tyre", ["tanh", "pacejka"])
def test_nonlinear_tyres_have_the_linear_cornering_stiffness(tyre):
    p = dyn.VehicleParams(tyre=tyre)
    lin = dyn.VehicleParams()
    eps = 1e-5
    fy = np.array(dyn.tyre_forces(30.0, 0.0, 0.0, eps, p))
    fy_lin = np.array(dyn.tyre_forces(30.0, 0.0, 0.0, eps, lin))
    np.testing.assert_allclose(fy, fy_lin, rtol=1e-4)
    big = np.array(dyn.tyre_forces(30.0, 0.0, 0.0, 0.5, p))[0]
    assert big <= p.mu * dyn.axle_loads(p)[0] + 1e-9  # saturates at mu F_z


def test_steering_lag_is_first_order():
    p = dyn.VehicleParams(steer_lag=0.1)
    x = dyn.initial_state(0, 0, 0, 30.0)
    x = dyn.rk4_step(x, 0.0, 0.1, dyn.held(dyn.car_input(0.0, 0.02)), p, substeps=20)
    assert x[6] == pytest.approx(0.02 * (1 - math.exp(-1.0)), rel=1e-6)


def test_fully_actuated_scenario_file_selects_the_variant():
    setup = build_setup("v_shape_multibody_fully_actuated")
    assert setup.extra["fully_actuated"] and setup.world_vehicles == ["leader", "f1", "f2", "f3"]
    assert setup.reference_names == ["leader"]
    assert not build_setup("v_shape_multibody_fully_actuated", "underactuated").extra["fully_actuated"]

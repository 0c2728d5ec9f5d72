"""The precise preset's compensation math against analytic results (nn_leader_follower.precise)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.geometry import wrap
from formation_ctrl.schemes.nn_leader_follower.controller import NNAdaptiveBatch, resolve_params
from formation_ctrl.schemes.nn_leader_follower.precise import (
    integrator_limit,
    lateral_loop_matrix,
    leader_term_ff,
    spectral_radius,
)
from formation_ctrl.slots import leader_term

DT = 0.01
FROZEN = {"preset": "precise", "nn.F": 0.0, "nn.G": 0.0, "preinit.time": 0.0,
          "filter.heading_correction": 0.0}


def test_feedforward_leader_term_is_the_spec_term() -> None:
    rng = np.random.default_rng(3)
    d = rng.uniform(1, 30, 200)
    gamma, psi_l = rng.uniform(-math.pi, math.pi, (2, 200))
    nu = rng.normal(0, [20, 1, 0.2], (200, 3))           # body [u, v, r]
    vel = np.stack([nu[:, 0] * np.cos(psi_l) - nu[:, 1] * np.sin(psi_l),
                    nu[:, 0] * np.sin(psi_l) + nu[:, 1] * np.cos(psi_l)], axis=1)
    np.testing.assert_allclose(leader_term_ff(d, gamma, vel, nu[:, 2]),
                               leader_term(d, wrap(gamma - psi_l), nu), atol=1e-12)


def slot(leader: np.ndarray, d: float, phi: float) -> np.ndarray:
    ang = leader[2] + phi
    return np.array([leader[0] - d * math.cos(ang), leader[1] - d * math.sin(ang)])


def run_turn(params: dict, steps: int = 150) -> NNAdaptiveBatch:
    """Leader on a circle (25 m/s, 0.1 rad/s), the follower fed its exact slot pose (f_c =
    [15, 0.3]) with the heading of the slot's velocity."""
    u, w, d, phi = 25.0, 0.1, 15.0, 0.3
    ctrl = NNAdaptiveBatch(resolve_params({**params, "spec.distance": d, "spec.bearing": phi}))
    for k in range(steps):
        t = k * DT
        psi = w * t
        lead = np.array([u / w * math.sin(psi), u / w * (1 - math.cos(psi)), psi])
        p = slot(lead, d, phi)
        centre = np.array([0.0, u / w])
        tangent = math.atan2(p[1] - centre[1], p[0] - centre[0]) + math.pi / 2
        ctrl.step(t, lead[None], np.array([[p[0], p[1], tangent]]))
    return ctrl


def test_constant_turn_the_lead_removes_the_heading_lag() -> None:
    """In the slot of a leader turning at w, the command is the slot's motion: speed
    w R_slot and yaw rate w; with the yaw-lag inverse the filter's heading psi_F equals the
    command psi_bar, without it lags by T_d w (spec §14)."""
    u, w, d, phi = 25.0, 0.1, 15.0, 0.3
    r_slot = math.hypot(*(slot(np.array([0.0, 0.0, 0.0]), d, phi) - [0.0, u / w]))
    with_lead = run_turn(FROZEN)
    assert with_lead.u[0] == pytest.approx(w * r_slot, abs=1e-4)
    assert with_lead.r[0] == pytest.approx(w, abs=1e-5)
    assert abs(wrap(with_lead.psi_bar[0] - with_lead.psi_f[0] + w * DT)) < 1e-5
    without = run_turn({**FROZEN, "feedforward.heading_rate": False})
    assert without.r[0] == pytest.approx(w, abs=1e-3)
    lag = wrap(without.psi_bar[0] - without.psi_f[0] + w * DT)
    assert lag == pytest.approx(0.1 * w, rel=0.05)               # T_d w


@pytest.mark.parametrize("mid_step", [True, False])
def test_mid_step_speed_on_an_accelerating_leader(mid_step: bool) -> None:
    """Behind a leader accelerating at a on a straight line, the held speed is the law at the
    middle of the step: the slot's speed u_L(t) + a Ts/2, plus k times the distance the
    provisional command (the speed at t) falls behind by then, a (Ts/2)^2 / 2 (k1 = 3); at the
    sample time without mid-step evaluation."""
    a, u0, d = 1.8, 25.0, 10.0
    ctrl = NNAdaptiveBatch(resolve_params({**FROZEN, "spec.distance": d,
                                           "feedforward.mid_step": mid_step}))
    for k in range(120):
        t = k * DT
        x = u0 * t + 0.5 * a * t * t
        ctrl.step(t, np.array([[x, 0.0, 0.0]]), np.array([[x - d, 0.0, 0.0]]))
    tau = DT / 2
    expected = u0 + a * t + (a * tau + 3.0 * a * tau * tau / 2 if mid_step else 0.0)
    assert ctrl.u[0] == pytest.approx(expected, abs=1e-6)


def test_integrator_limit_without_the_lead_is_routh_hurwitz() -> None:
    """T_d s^3 + s^2 + k s + K_I is stable iff K_I < k / T_d (= 30): the sampled loop tends
    to it as Ts -> 0; the lead raises the limit."""
    assert integrator_limit(3.0, 0.1, 0.001, 30.0, lead=False) == pytest.approx(30.0, rel=0.01)
    assert integrator_limit(3.0, 0.1, 0.01, 30.0, lead=False) == pytest.approx(28.2, rel=0.01)
    assert integrator_limit(3.0, 0.1, 0.01, 30.0, lead=True) > 35.0
    a = lateral_loop_matrix(3.0, 0.1, 0.01, 0.0, 30.0, lead=False)
    assert np.sum(np.abs(np.linalg.eigvals(a) - 1.0) < 1e-9) == 2     # I and psi - psi_F


def test_precise_nn_gain_has_margin_against_the_integrator_limit() -> None:
    """K_I <= F (N2 + 1) of the preset against the limit with a one-step unknown delay and a
    10 ms yaw-rate lag (the Monte-Carlo extremes): a gain margin above 5; and the preset's
    loop stays stable with 0.25 s of unknown delay, the engineered one's not with 30 ms."""
    p = resolve_params({"preset": "precise"})
    k_i = p["nn.F"] * (p["nn.hidden"] + 1)
    limit = integrator_limit(p["gain.k1"], p["filter.yaw_time_constant"], p["dt"], 30.0,
                             delay=1, lag=0.01)
    assert limit / k_i > 5.0
    assert spectral_radius(lateral_loop_matrix(3.0, 0.1, 0.01, k_i, 30.0, delay=25)) < 1.0
    eng = resolve_params({"preset": "engineered"})
    k_i_eng = eng["nn.F"] * (eng["nn.hidden"] + 1)
    assert spectral_radius(lateral_loop_matrix(3.0, 0.1, 0.01, k_i_eng, 30.0, delay=3,
                                               lead=False)) > 1.0


def test_own_heading_covers_a_lost_step_and_follows_the_measured_heading() -> None:
    """psi_F after a lost own pose: the held yaw rate acted over the whole interval (2 dt);
    with T_o it is pulled to the measured heading by min(1, h / T_o) of the difference."""
    ctrl = NNAdaptiveBatch(resolve_params({**FROZEN, "filter.heading_correction": 0.0}))
    pl = ctrl.precision
    pl.own_heading(1.00, np.array([0.3]), np.array([0.3]), np.array([0.5]), DT)
    psi = pl.own_heading(1.02, np.array([0.3 + 0.5 * DT]), np.array([9.9]), np.array([0.5]),
                         DT)
    assert psi[0] == pytest.approx(0.3 + 0.5 * 2 * DT, abs=1e-12)
    ctrl = NNAdaptiveBatch(resolve_params({**FROZEN, "filter.heading_correction": 0.1}))
    pl = ctrl.precision
    pl.own_heading(1.00, np.array([0.0]), np.array([0.0]), np.array([0.0]), DT)
    psi = pl.own_heading(1.01, np.array([0.0]), np.array([0.02]), np.array([0.0]), DT)
    assert psi[0] == pytest.approx(0.1 * 0.02, abs=1e-12)


def test_one_follower_on_floats_equals_the_batch() -> None:
    """The law of one follower (computed on floats) equals its row of a batch (arrays)."""
    u, w = 25.0, 0.1
    specs = np.array([[15.0, 0.3], [10.0, 0.0], [12.0, -0.4]])
    batch = NNAdaptiveBatch(resolve_params({"preset": "precise"}), specs=specs)
    singles = [NNAdaptiveBatch(resolve_params({"preset": "precise", "spec.distance": d,
                                               "spec.bearing": b})) for d, b in specs]
    for k in range(200):
        t = k * DT - 0.5
        psi = w * max(t, 0.0)
        lead = np.array([u / w * math.sin(psi), u / w * (1 - math.cos(psi)), psi])
        own = np.array([slot(lead, d + 0.5, b) for d, b in specs])
        own = np.column_stack([own, np.full(3, psi + 0.05)])
        ub, rb = batch.step(t, np.tile(lead, (3, 1)), own)
        for i, c in enumerate(singles):
            us, rs = c.step(t, lead[None], own[i:i + 1])
            assert us[0] == pytest.approx(ub[i], abs=1e-9)
            assert rs[0] == pytest.approx(rb[i], abs=1e-9)


@pytest.mark.parametrize("batch", [1, 2])
def test_no_heading_lead_at_rest(batch: int) -> None:
    """A follower at rest in the slot of a leader at rest: |c_bar| = 0 holds the heading, and
    the lead adds nothing (the mid-step heading of a zero command is undefined)."""
    ctrl = NNAdaptiveBatch(resolve_params({**FROZEN, "spec.distance": 10.0}), batch=batch)
    lead = np.tile([5.0, 2.0, 0.7], (batch, 1))
    own = np.tile([*slot(lead[0], 10.0, 0.0), 0.7], (batch, 1))
    for k in range(60):
        u, r = ctrl.step(k * DT, lead, own)
        assert np.all(u == 0.0) and np.all(r == 0.0)

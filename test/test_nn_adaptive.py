"""NN adaptive controller (spec §7-§9): matrix formulas, batch == single, pre-initialisation,
parameters and status."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl.geometry import unicycle_arc, wrap
from formation_ctrl.params import ParameterError
from formation_ctrl.pose import from_planar
from formation_ctrl.schemes.nn_leader_follower.controller import (
    PARAMETERS,
    NNAdaptiveBatch,
    NNAdaptiveController,
    controller_from_params,
    resolve_params,
)
from formation_ctrl.slots import distance_bearing_of as formation_spec

MSG = Path(__file__).resolve().parents[1] / "msg_defs" / "msg" / "FollowerStatus.msg"


def _closed_loop(ctrls, batch, n=300, dt=0.01, t0=-0.5):
    """Leader on a gentle curve, 3 unicycle followers; returns the command histories."""
    leader = np.array([0.0, 0.0, 0.0])
    fol = np.array([[-14.0, 0.0, 0.0], [-22.0, 14.0, -0.5], [-22.0, -14.0, 0.5]])
    fol_b = fol.copy()
    out_single, out_batch = [], []
    for k in range(n):
        t = t0 + k * dt
        cmds = np.array([c.step(t, from_planar(leader)[None], from_planar(fol[i]))
                         for i, c in enumerate(ctrls)])
        u, r = batch.step(t, np.tile(leader, (3, 1)), fol_b)
        out_single.append(cmds[:, [0, 5]])
        out_batch.append(np.column_stack([u, r]))
        fol = unicycle_arc(fol, cmds[:, 0], cmds[:, 5], dt)
        fol_b = unicycle_arc(fol_b, u, r, dt)
        leader = unicycle_arc(leader, 25.0, 0.05 if t > 0 else 0.0, dt)
    return np.array(out_single), np.array(out_batch)


@pytest.mark.parametrize("preset", ["literal", "engineered", "no_nn"])
def test_batch_equals_single(preset: str) -> None:
    specs = np.array([[10.0, 0.0], [15.7479, -0.3197], [15.7479, 0.3197]])
    ctrls = [controller_from_params({"preset": preset, "spec.distance": d, "spec.bearing": b})
             for d, b in specs]
    batch = NNAdaptiveBatch({"preset": preset}, specs=specs)
    single, batched = _closed_loop(ctrls, batch)
    assert np.all(np.isfinite(single))
    # poses go through quaternions in the single path: the planar yaw differs by <= 1 ulp-level
    np.testing.assert_allclose(single, batched, rtol=0, atol=1e-9)
    # identical numbers when fed identical planar inputs
    b1 = NNAdaptiveBatch({"preset": preset}, specs=specs[1:2])
    b3 = NNAdaptiveBatch({"preset": preset}, specs=np.repeat(specs[1:2], 3, axis=0))
    leader = np.array([[0.0, 0.0, 0.0]])
    own = np.array([[-20.0, 5.0, 0.1]])
    for k in range(200):
        u1, r1 = b1.step(-0.5 + 0.01 * k, leader, own)
        u3, r3 = b3.step(-0.5 + 0.01 * k, np.repeat(leader, 3, 0), np.repeat(own, 3, 0))
        assert np.array_equal(np.repeat(u1, 3), u3) and np.array_equal(np.repeat(r1, 3), r3)
        own = unicycle_arc(own, u1, r1, 0.01)
        leader = unicycle_arc(leader, 25.0, 0.0, 0.01)
    assert np.array_equal(np.repeat(b1.W, 3, 0), b3.W)


def test_step_matches_spec_matrix_formulas() -> None:
    """One step against the literal matrix expressions of §7-§8 (σ̂' 11x10, a = σ̂ - σ̂'V̂ᵀx̄)."""
    p = {"preset": "engineered", "nn.modification": "e", "gain.k2": 0.3, "gain.k3": 0.2,
         "spec.distance": 12.0, "spec.bearing": 0.2}
    c = NNAdaptiveBatch(p)
    rng = np.random.default_rng(5)
    c.V = rng.normal(0, 0.5, c.V.shape)
    c.W = rng.normal(0, 2.0, c.W.shape)
    leader, own = np.array([[3.0, 1.0, 0.2]]), np.array([[-9.0, -2.0, 0.1]])
    c.step(-0.01, leader, own)                      # first step: f_prev = f, cbar_prev = 0
    V, W = c.V[0].copy(), c.W[0].copy()
    f_prev, cbar_prev, f_d = c.f_prev[0].copy(), c.cbar_prev[0].copy(), c.f_d[0].copy()
    leader2, own2 = np.array([[3.3, 1.05, 0.21]]), np.array([[-8.7, -2.0, 0.12]])
    c.step(0.0, leader2, own2)                      # filter on from t >= 0: f_d := f(t)
    d, phi, gamma, _ = formation_spec(leader2[0], own2[0])
    f_d = np.array([d, phi])
    e = f_d - np.array([d, phi])
    x = np.array([1, d / 20, phi, f_prev[0] / 20, f_prev[1], wrap(0.12 - 0.21),
                  cbar_prev[0] / 30, cbar_prev[1] / 30])
    z = V.T @ x
    sig = 1 / (1 + np.exp(-z))
    s_hat = np.concatenate([[1.0], sig])
    s_p = np.vstack([np.zeros((1, 10)), np.diag(sig * (1 - sig))])
    dhat = W.T @ s_hat
    k_n = 3.0 + 0.3 * (x @ x) * np.linalg.norm(W.T @ s_p, "fro") ** 2 \
        + 0.2 * np.linalg.norm(s_p @ V.T @ x) ** 2
    fdd = np.array([12.0 - d, wrap(0.2 - phi)]) / 0.5
    cbar = -np.diag([1, d]) @ (fdd + k_n * e - dhat)
    ne = np.linalg.norm(e)
    v_new = V - 0.01 * 100 * (np.outer(x, e @ W.T @ s_p) + 1e-4 * ne * V)
    w_new = W - 0.01 * 2 * (np.outer(s_hat - s_p @ V.T @ x, e) + 1e-4 * ne * W)
    np.testing.assert_allclose(c.delta_hat[0], dhat, rtol=1e-12)
    assert c.k_n[0] == pytest.approx(k_n, rel=1e-12)
    np.testing.assert_allclose(c.cbar[0], cbar, rtol=1e-12)
    assert c.u[0] == pytest.approx(min(np.hypot(*cbar), 60.0), rel=1e-12)
    psi_bar = wrap(math.atan2(cbar[1], cbar[0]) + gamma)
    assert c.psi_bar[0] == pytest.approx(psi_bar, abs=1e-12)
    assert c.r[0] == pytest.approx(np.clip(wrap(psi_bar - c.psi_f[0] + 0.01 * c.r[0]) / 0.1,
                                           -1, 1), abs=1e-9)
    np.testing.assert_allclose(c.V[0], v_new, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(c.W[0], w_new, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(c.f_d[0], f_d + 0.01 * fdd, rtol=1e-12)


def test_preinit_freezes_then_reinitialises_filter() -> None:
    c = NNAdaptiveBatch({"preset": "literal", "spec.distance": 10.0})
    leader, own = np.array([[0.0, 0.0, 0.0]]), np.array([[-14.0, 0.0, 0.0]])
    for k in range(50):                                 # t = -0.5 ... -0.01
        c.step(-0.5 + 0.01 * k, leader, own)
        assert c.f_d[0, 0] == 14.0 and not c.filter_on
        own = unicycle_arc(own, c.u, c.r, 0.01)
        leader = unicycle_arc(leader, 25.0, 0.0, 0.01)
    assert np.abs(c.W).sum() > 0                        # the NN adapted during the warm-up
    d_now = formation_spec(leader[0], own[0])[0]
    c.step(0.0, leader, own)
    assert c.filter_on and c.e[0, 0] == 0.0             # f_d(0) = f(0)
    assert c.f_d[0, 0] == pytest.approx(d_now + 0.01 * (10.0 - d_now) / 0.5)


def test_limits_and_hold() -> None:
    c = NNAdaptiveBatch({"preset": "no_nn"})
    # leader right next to the follower: zero command -> speed 0, heading held
    u, r = c.step(0.0, np.array([[0.0, 0.0, 0.0]]), np.array([[-10.0, 0.0, 0.3]]))
    assert u[0] == 0.0 and c.psi_bar[0] == 0.3 and r[0] == 0.0 and not c.flip[0]
    c = NNAdaptiveBatch({"preset": "true_delta", "spec.distance": 100.0})
    c.step(0.0, np.array([[0.0, 0.0, 0.0]]), np.array([[-10.0, 0.0, 1.5]]),
           leader_velocity=np.array([[100.0, 0.0, 0.0]]))
    assert c.u[0] == 60.0 and c.u_sat[0] and abs(c.r[0]) == 1.0 and c.r_sat[0]
    c = NNAdaptiveBatch({"preset": "literal"})
    c.step(0.0, np.array([[0.0, 0.0, 0.0]]), np.array([[-0.1, 0.0, 0.0]]))
    assert c.d_clamped[0]
    with pytest.raises(ValueError, match="true velocity"):
        NNAdaptiveBatch({"preset": "true_delta"}).step(0.0, np.zeros((1, 3)), -np.ones((1, 3)))


def test_params_presets_and_update() -> None:
    names = [p.name for p in PARAMETERS]
    assert len(names) == len(set(names))
    eng = resolve_params({"preset": "engineered"})
    assert eng["nn.input_scale_distance"] == 20.0 and eng["nn.kW"] == 1e-4
    assert resolve_params({"preset": "engineered", "nn.kW": 0.5})["nn.kW"] == 0.5
    for v in eng.values():
        assert isinstance(v, (str, float, int, bool, list))
    with pytest.raises(ParameterError):
        resolve_params({"preset": "nope"})
    with pytest.raises(ParameterError):
        resolve_params({"gain.k1": -1.0})
    c = controller_from_params(eng)
    assert isinstance(c, NNAdaptiveController)
    before = dict(c.params)
    with pytest.raises(ParameterError):
        c.update_params({"spec.distance": 12.0, "gain.k1": "x"})
    with pytest.raises(ParameterError, match="runtime"):
        c.update_params({"nn.hidden": 5})
    assert c.params == before and c.core.f_c[0, 0] == 10.0
    c.update_params({"spec.distance": 12.0, "spec.bearing": -0.2, "gain.k1": 4.0})
    assert c.core.f_c[0].tolist() == [12.0, -0.2] and c.core.k1 == 4.0
    c.update_params({"preset": "engineered"})  # unchanged restart-only values are accepted


def test_status_fields_are_follower_status_fields() -> None:
    fields = set()
    for line in MSG.read_text().splitlines():
        code = line.split("#")[0]
        m = re.match(r"^\s*[\w/\[\]]+\s+(\w+)\s*$", code)
        if m and "=" not in code:
            fields.add(m.group(1))
    c = controller_from_params({"preset": "engineered", "vehicle": "f2"})
    twist = c.step(-0.5, from_planar(np.array([[0.0, 0.0, 0.0]])),
                   from_planar(np.array([-20.0, 3.0, 0.0])))
    assert twist.shape == (6,) and twist[1] == 0.0
    st = c.status()
    assert set(st) <= fields, set(st) - fields
    assert st["vehicle"] == "f2" and st["controller"] == "nn_adaptive/engineered"
    assert st["commanded"]["distance"] == 10.0 and st["adaptive_gain"] >= 3.0
    assert st["position_error"] == pytest.approx(math.hypot(10.0, 3.0))
    assert all(math.isnan(v) for v in st["leader_term_true"])


def test_absurd_in_range_gains_cannot_make_the_estimate_run_away():
    """G = F = 1e6 (allowed) drove V_hat to 1e94 and the commands to NaN within 5 s; the
    projection keeps both weight matrices inside their balls and every command finite."""
    from sim_world.offline import run_offline
    from sim_world.scenario import build_setup, load_scenario
    scenario = load_scenario("v_shape")
    scenario["t_end"] = 6.0
    scenario["controller"] = {"preset": "engineered", "overrides": {"nn.G": 1e6, "nn.F": 1e6}}
    setup = build_setup(scenario)
    batch = setup.scheme.batch_from_params([setup.controller_params(n)
                                            for n in setup.follower_names])
    setup = dataclasses.replace(setup, scheme=dataclasses.replace(   # keep the one that ran
        setup.scheme, batch_from_params=lambda params: batch))
    run = run_offline(setup, fast=True)
    assert np.all(np.isfinite(run["commands"]))
    inner = batch.core if hasattr(batch, "core") else batch
    assert inner.started
    norms = [np.linalg.norm(w.reshape(len(w), -1), axis=1) for w in (inner.V, inner.W)]
    assert all(np.all(n <= 100.0 + 1e-9) for n in norms)


def test_the_projection_leaves_weights_inside_the_ball_untouched():
    from formation_ctrl.schemes.nn_leader_follower.controller import _project
    rng = np.random.default_rng(3)
    w = rng.normal(size=(4, 8, 10))
    norms = np.linalg.norm(w.reshape(4, -1), axis=1)
    bound = float(np.sort(norms)[1] + 1e-6)             # two rows inside, two outside
    out = _project(w, bound)
    inside = norms <= bound
    assert np.array_equal(out[inside], w[inside])
    assert np.allclose(np.linalg.norm(out[~inside].reshape((~inside).sum(), -1), axis=1), bound)
    assert _project(w, 0.0) is w


def test_speed_limits_cannot_exceed_what_the_input_guard_believes():
    """limits.speed_max accepted 1000 m/s while the guard rejects motion faster than 200 m/s:
    with 1000 the follower commanded 1000 m/s and then rejected its own poses as jumps."""
    from formation_ctrl.params import MAX_VEHICLE_SPEED
    from formation_ctrl.runtime.input_guard import MAX_SPEED
    from formation_ctrl.schemes import schemes
    assert MAX_SPEED == MAX_VEHICLE_SPEED == 200.0
    with pytest.raises(ParameterError, match="limits.speed_max"):
        resolve_params({"limits.speed_max": 1000.0})
    assert resolve_params({"limits.speed_max": 200.0})["limits.speed_max"] == 200.0
    for scheme in schemes().values():               # no scheme's speed limit goes beyond it
        for spec in scheme.parameters:
            if spec.name in ("limits.speed", "limits.speed_min", "limits.speed_max"):
                assert spec.max <= MAX_VEHICLE_SPEED, (scheme.name, spec.name)

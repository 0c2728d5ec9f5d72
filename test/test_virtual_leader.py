"""Tests of the two-virtual-leader scheme (spec VIRTUAL_LEADER_FORMATION)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl.geometry import DegenerateBaselineError, level_frame
from formation_ctrl.params import ParameterError
from formation_ctrl.pose import from_planar
from formation_ctrl.schemes.virtual_leader.controller import controller_from_params
from formation_ctrl.schemes.virtual_leader.estimator import PolyDerivativeEstimator
from formation_ctrl.schemes.virtual_leader.laws import (
    law_cartesian_2d,
    law_polar_2d,
    law_uuv_3d,
    uuv_axes,
)
from formation_ctrl.slots import angle_rates
from formation_ctrl.slots import virtual_leader_offsets as slot_offsets
from formation_ctrl.slots import virtual_leader_slot_rates as desired_spatial
from formation_ctrl.slots import virtual_leader_slot_rates_planar as desired_planar
from sim_world.offline import run_offline
from sim_world.scenario import ScenarioError, build_setup, load_scenario
from sim_world.schemes.virtual_leader.reference_motion import VirtualLeaderMotion
from sim_world.schemes.virtual_leader.studies import scaled_hexagon_scenario, simulate, spec_series
from sim_world.schemes.virtual_leader.studies import spec_figures as summarize
from sim_world.schemes.virtual_leader.vehicles import SpeedUnicycleWorld, UUVWorld

from support.analysis import lyapunov_certificate
from support.monitor import assert_never_trips

ROOT = Path(__file__).resolve().parent.parent
RNG = np.random.default_rng(7)
HEX_THETA = np.radians([30, 90, 150, -150, -90, -30])


def _vl_traj(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Smooth test trajectories of VL1 and VL2 (3-D, baseline not level, length varies)."""
    r1 = np.array([np.sin(0.7 * t) * 3 + t, 2 * np.cos(0.3 * t), 0.5 * np.sin(0.9 * t)])
    r2 = r1 + np.array([8 * np.cos(0.4 * t + 0.2), 6 * np.sin(0.4 * t) + 2,
                        1.5 + np.sin(0.5 * t)])
    return r1, r2


def _fd(f, t: float, h: float = 1e-4):
    """Value, first and second central differences of f at t."""
    f0, fp, fm = f(t), f(t + h), f(t - h)
    return f0, (fp - fm) / (2 * h), (fp - 2 * f0 + fm) / h ** 2


# ------------------------------------------------------------------------------------------
# geometry: exact derivatives vs finite differences (spec §4)
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("t", [0.0, 1.3, 4.1])
def test_planar_slot_derivatives_match_finite_differences(t):
    d, th = np.full(6, 10.0), HEX_THETA

    def vl(s):
        r1, r2 = _vl_traj(s)
        return r1[:2], r2[:2] - r1[:2]

    r1, v1, a1 = _fd(lambda s: vl(s)[0], t)
    p, pd, pdd = _fd(lambda s: vl(s)[1], t)
    rd, vd, ad = desired_planar(r1, v1, a1, p, pd, pdd, d, th)

    def slot(s):                         # the slot position depends on r1 and p only
        q1, pp = vl(s)
        z = np.zeros(2)
        return desired_planar(q1, z, z, pp, z, z, d, th)[0]

    s0, s1, s2 = _fd(slot, t)
    np.testing.assert_allclose(rd, s0, atol=1e-12)
    np.testing.assert_allclose(vd, s1, atol=2e-6)
    np.testing.assert_allclose(ad, s2, atol=2e-4)
    # slot i satisfies the constraints g_i1 = g_i2 = 0
    rel = rd - r1
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), d, atol=1e-12)
    ang = np.arctan2(rel[:, 1], rel[:, 0]) - np.arctan2(p[1], p[0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (ang - th))), 0.0, atol=1e-12)


@pytest.mark.parametrize("t", [0.0, 2.2])
def test_spatial_slot_derivatives_match_finite_differences(t):
    b = slot_offsets(np.full(6, 10.0), HEX_THETA, np.radians([35.26, -35.26] * 3))

    def slot(s):
        r1, r2 = _vl_traj(s)
        z = np.zeros(3)
        return desired_spatial(r1, z, z, r2 - r1, z, z, b)[0]

    r1, v1, a1 = _fd(lambda s: _vl_traj(s)[0], t)
    p, pd, pdd = _fd(lambda s: _vl_traj(s)[1] - _vl_traj(s)[0], t)
    rd, vd, ad = desired_spatial(r1, v1, a1, p, pd, pdd, b)
    s0, s1, s2 = _fd(slot, t)
    np.testing.assert_allclose(rd, s0, atol=1e-12)
    np.testing.assert_allclose(vd, s1, atol=2e-6)
    np.testing.assert_allclose(ad, s2, atol=5e-4)
    rib = level_frame(p)
    np.testing.assert_allclose(rib.T @ rib, np.eye(3), atol=1e-12)
    assert abs(rib[2, 1]) < 1e-15 and np.linalg.det(rib) > 0     # y_B horizontal, proper


def test_spatial_reduces_to_planar_for_a_level_baseline():
    r1, v1, a1 = RNG.normal(size=(3, 2))
    p, pd, pdd = RNG.normal(size=(3, 2)) * [[10], [1], [0.3]]
    d, th = RNG.uniform(1, 20, 5), RNG.uniform(-3, 3, 5)
    z = lambda v: np.append(v, 0.0)  # noqa: E731
    got = desired_spatial(z(r1), z(v1), z(a1), z(p), z(pd), z(pdd), slot_offsets(d, th))
    want = desired_planar(r1, v1, a1, p, pd, pdd, d, th)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g[:, :2], w, atol=1e-12)
        np.testing.assert_allclose(g[:, 2], 0.0, atol=1e-12)


def test_vl1_equal_vl2_is_rejected_everywhere():
    z = np.zeros(2)
    with pytest.raises(DegenerateBaselineError, match="coincide"):
        angle_rates(z, z, z)
    with pytest.raises(DegenerateBaselineError):
        desired_planar(z, z, z, z, z, z, np.ones(1), np.zeros(1))
    cfg = load_scenario("hexagon")["virtual_leaders"]
    cfg = dict(cfg, vl2=dict(cfg["vl2"], position=[-10.0, -20.0]))
    with pytest.raises(ValueError, match="VL1 = VL2"):
        VirtualLeaderMotion(cfg, 2)
    scen = load_scenario("hexagon")
    scen["virtual_leaders"]["vl2"]["position"] = [-10.0, -20.0]
    with pytest.raises(ScenarioError, match="VL1 = VL2"):
        build_setup(scen)
    # a controller rejects such an input instead of crashing, and holds its speed
    ctl = controller_from_params({"initial_speed": 3.0})
    ref = from_planar(np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 0.0]]))
    cmd = ctl.step(0.0, ref, from_planar(np.array([5.0, 5.0, 0.0])))
    assert np.all(np.isfinite(cmd)) and cmd[0] == 3.0 and cmd[5] == 0.0
    st = ctl.status()
    assert st["input_rejected"] and st["missed_inputs"] == 1


# ------------------------------------------------------------------------------------------
# virtual-leader motions (spec §6)
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("preset", ["literal_C", "rigid_C"])
def test_vl_motion_derivatives_exact_and_baseline_held(preset):
    motion = build_setup("hexagon", preset).reference_source
    for t in (0.0, 7.31, 33.3):
        s = motion.state(t)
        for pos, vel, acc in (("r1", "v1", "a1"), ("r2", "v2", "a2")):
            f0, f1, f2 = _fd(lambda x: getattr(motion.state(x), pos), t, 1e-3)
            np.testing.assert_allclose(getattr(motion.state(t), vel), f1, atol=1e-6)
            np.testing.assert_allclose(getattr(motion.state(t), acc), f2, atol=1e-4)
        assert abs(np.linalg.norm(s.r2 - s.r1) - 10.0) < 1e-9
    poses = motion.poses(0.0)
    assert poses.shape == (2, 7)
    np.testing.assert_allclose(poses[:, :2], [[-10, -20], [0, -20]], atol=1e-15)
    if preset == "literal_C":   # section 6.1: the literal VS never stops rotating
        om = [angle_rates(*(np.array(v)[:2] for v in (
            motion.state(t).r2 - motion.state(t).r1, motion.state(t).v2 - motion.state(t).v1,
            motion.state(t).a2 - motion.state(t).a1)))[1] for t in np.arange(0, 60, 0.5)]
        assert 0.099 < min(np.abs(om)) and max(np.abs(om)) < 0.31


# ------------------------------------------------------------------------------------------
# laws (spec §5)
# ------------------------------------------------------------------------------------------

def test_lyapunov_certificate_values_of_the_spec():
    cert = lyapunov_certificate([0.25, 0.25], [1.0, 1.0])
    assert cert["lambda_min"] == pytest.approx(0.562, abs=1e-3)
    assert cert["lambda_max"] == pytest.approx(4.563, abs=1e-3)
    assert cert["rate"] == pytest.approx(0.110, abs=1e-3)
    assert cert["overshoot"] == pytest.approx(2.85, abs=1e-2)
    p = cert["P"]
    h = np.block([[np.zeros((2, 2)), np.eye(2)], [-0.25 * np.eye(2), -np.eye(2)]])
    np.testing.assert_allclose(h.T @ p + p @ h, -np.eye(4), atol=1e-12)
    cert3 = lyapunov_certificate([0.25] * 3, [1.0] * 3)
    assert cert3["lambda_max"] == pytest.approx(cert["lambda_max"], abs=1e-12)
    with pytest.raises(ValueError):
        lyapunov_certificate([0.25, -1.0], [1.0, 1.0])


def test_law_c_linearises_exactly():
    n = 8
    pos, rd, vd, ad = RNG.normal(size=(4, n, 2)) * 5
    psi, u = RNG.uniform(-3, 3, n), RNG.uniform(0.5, 8, n)
    k0, k1 = np.array([0.25, 0.3]), np.array([1.0, 1.2])
    a, r = law_cartesian_2d(pos, psi, u, rd, vd, ad, k0, k1, eps=0.2)
    t = np.stack([np.cos(psi), np.sin(psi)], -1)
    acc = a[:, None] * t + (u * r)[:, None] * np.stack([-np.sin(psi), np.cos(psi)], -1)
    e, ed = pos - rd, u[:, None] * t - vd
    np.testing.assert_allclose(acc - ad, -k1 * ed - k0 * e, atol=1e-12)   # e'' = -K1 e' - K0 e


def test_law_p_linearises_exactly():
    n = 6
    r1, v1, a1 = RNG.normal(size=(3, 2))
    pos = r1 + RNG.normal(size=(n, 2)) * 12
    psi, u = RNG.uniform(-3, 3, n), RNG.uniform(0.5, 8, n)
    phib, om, omd = 0.4, 0.2, -0.03
    d, th = np.full(n, 10.0), HEX_THETA
    k0, k1 = np.array([0.25, 0.3]), np.array([1.0, 0.9])
    a, r, deg = law_polar_2d(pos, psi, u, r1, v1, a1, phib, om, omd, d, th, k0, k1, eps=0.1)
    assert not deg.any()
    tv = np.stack([np.cos(psi), np.sin(psi)], -1)
    x = a[:, None] * tv + (u * r)[:, None] * np.stack([-np.sin(psi), np.cos(psi)], -1)
    s, sd, sdd = pos - r1, u[:, None] * tv - v1, x - a1
    rho = np.linalg.norm(s, axis=1)
    rho_d = np.sum(s * sd, 1) / rho
    phi_d = (s[:, 0] * sd[:, 1] - s[:, 1] * sd[:, 0]) / rho ** 2
    rho_dd = (np.sum(sd * sd, 1) - rho_d ** 2) / rho + np.sum(s * sdd, 1) / rho
    phi_dd = (s[:, 0] * sdd[:, 1] - s[:, 1] * sdd[:, 0]) / rho ** 2 - 2 * rho_d * phi_d / rho
    e_phi = np.angle(np.exp(1j * (np.arctan2(s[:, 1], s[:, 0]) - phib - th)))
    np.testing.assert_allclose(rho_dd, -k0[0] * (rho - d) - k1[0] * rho_d, atol=1e-10)
    np.testing.assert_allclose(phi_dd - omd, -k0[1] * e_phi - k1[1] * (phi_d - om), atol=1e-10)


def test_uuv_law_linearises_exactly_and_guards_pitch():
    n = 5
    pos, rd, vd, ad = RNG.normal(size=(4, n, 3)) * 4
    th, psi, u = RNG.uniform(-1, 1, n), RNG.uniform(-3, 3, n), RNG.uniform(0.5, 8, n)
    k0, k1 = np.full(3, 0.25), np.full(3, 1.0)
    a, q, r, guard = law_uuv_3d(pos, th, psi, u, rd, vd, ad, k0, k1, eps=0.1)
    assert not guard.any()
    c, et, ep = uuv_axes(th, psi)
    acc = a[:, None] * c + (u * q)[:, None] * et + (u * np.cos(th) * r)[:, None] * ep
    e, ed = pos - rd, u[:, None] * c - vd
    np.testing.assert_allclose(acc - ad, -k1 * ed - k0 * e, atol=1e-11)
    # at the pitch limit an outward pitch-rate demand is cut
    a, q, r, guard = law_uuv_3d(np.zeros((1, 3)), np.array([1.35]), np.zeros(1), np.ones(1),
                                np.array([[0.0, 0.0, 50.0]]), np.zeros((1, 3)), np.zeros((1, 3)),
                                k0, k1, eps=0.1, pitch_limit=1.3)
    assert guard[0] and q[0] == 0.0 and np.isfinite(r).all()


def test_zero_speed_exact_law_singular_clamped_bounded():
    args = (np.array([[0.0, 0.0]]), np.zeros(1), np.zeros(1), np.array([[0.0, 5.0]]),
            np.zeros((1, 2)), np.zeros((1, 2)), np.full(2, 0.25), np.full(2, 1.0))
    _, r_exact = law_cartesian_2d(*args, eps=0.0)
    assert not np.isfinite(r_exact[0])                           # 1/u at u = 0: undefined
    a, r = law_cartesian_2d(*args, eps=0.2)
    assert np.isfinite(r[0]) and r[0] == pytest.approx(1.25 / 0.2)  # n.w / eps


def test_vehicle_on_vl1_law_p_degrades_law_c_regular():
    r1, v1, a1 = np.array([1.0, 2.0]), np.array([0.0, 1.0]), np.zeros(2)
    d, th, k0, k1 = np.full(1, 10.0), np.zeros(1), np.full(2, 0.25), np.full(2, 1.0)
    for off in (0.0, 1e-3):
        pos = (r1 + [off, 0.0])[None]
        psi, u = np.array([0.3]), np.array([2.0])
        a_x, r_x, deg_x = law_polar_2d(pos, psi, u, r1, v1, a1, 0.0, 0.0, 0.0, d, th, k0, k1,
                                       eps=0.2, rho_min=0.0)       # exact Law P
        if off == 0.0:       # rho = 0 exactly: undefined, never evaluated (always degrades)
            assert deg_x[0] and np.isfinite([a_x[0], r_x[0]]).all()
        else:                # 1 mm from VL1: impulsive commands (spec §8.4: ~1e3)
            assert not deg_x[0] and abs(a_x[0]) > 300 and abs(r_x[0]) > 300
        a, r, deg = law_polar_2d(pos, psi, u, r1, v1, a1, 0.0, 0.0, 0.0, d, th, k0, k1,
                                 eps=0.2, rho_min=0.5)
        q, z = np.array([1.0, 0.0]), np.zeros(2)
        rd, vd, ad = desired_planar(r1, v1, a1, q, z, z, d, th)
        ac, rc = law_cartesian_2d(pos, psi, u, rd, vd, ad, k0, k1, eps=0.2)
        assert deg[0] and a[0] == pytest.approx(ac[0]) and r[0] == pytest.approx(rc[0])
        assert abs(ac[0]) < 10 and abs(rc[0]) < 10                 # Law C regular at VL1
    with pytest.raises(ParameterError, match="Law P needs d > 0"):
        controller_from_params({"law": "polar", "spec.distance": 0.0})


def test_vehicle_starting_on_vl1_converges_with_both_laws():
    scen = load_scenario("hexagon")
    scen["followers"]["x"][0], scen["followers"]["y"][0] = -10.0, -20.0   # V1 on VL1
    scen["t_end"] = 30.0
    for preset in ("rigid_C", "rigid_P"):
        setup = build_setup(scen, preset)
        s = summarize(simulate(setup))
        assert s["t_0.1m"] < 19.5 and s["final_error"] < 1e-3, (preset, s)


# ------------------------------------------------------------------------------------------
# worlds and estimator
# ------------------------------------------------------------------------------------------

def test_unicycle_world_exact_on_a_circle_and_holds_bad_commands():
    w = SpeedUnicycleWorld(np.array([[0.0, 0.0, 0.0, 2.0], [0.0, 0.0, 0.0, 2.0]]), 0.1)
    cmd = np.array([[2.0, 0, 0, 0, 0, 0.5], [np.nan, 0, 0, 0, 0, 0.5]])
    for _ in range(10):
        w.step(cmd)
    # radius 4, turned 0.5 rad: exact arc
    np.testing.assert_allclose(w.x[0], [4 * np.sin(0.5), 4 * (1 - np.cos(0.5)), 0.5, 2.0],
                               atol=1e-13)
    np.testing.assert_allclose(w.x[1], [2.0, 0.0, 0.0, 2.0], atol=1e-13)
    assert w.t == pytest.approx(1.0)


def test_uuv_world_matches_fine_integration_and_twist_roundtrip():
    x0 = np.array([[1.0, 2.0, 3.0, 0.2, 0.5, 4.0]])
    w = UUVWorld(x0, 0.5)
    th, q, r = 0.2, 0.4, 0.3
    cmd = np.array([[5.0, 0, 0, r * np.sin(th), -q, r * np.cos(th)]])
    w.step(cmd)
    n, h = 4000, 0.5 / 4000
    f = lambda s: (4 + 2 * s) * np.array([np.cos(th + q * s) * np.cos(0.5 + r * s),  # noqa: E731
                                          np.cos(th + q * s) * np.sin(0.5 + r * s),
                                          np.sin(th + q * s)])
    pos = np.array([1.0, 2.0, 3.0]) + sum(h / 6 * (f(k * h) + 4 * f(k * h + h / 2)
                                                   + f(k * h + h)) for k in range(n))
    np.testing.assert_allclose(w.x[0, :3], pos, atol=1e-10)
    np.testing.assert_allclose(w.x[0, 3:], [th + q * 0.5, 0.5 + r * 0.5, 5.0], atol=1e-14)
    from formation_ctrl.pose import quat_to_euler
    eul = quat_to_euler(w.poses()[0, 3:7])
    assert -eul[1] == pytest.approx(w.x[0, 3]) and eul[2] == pytest.approx(w.x[0, 4])


def test_poly_estimator_exact_on_cubics_and_ahead():
    est = PolyDerivativeEstimator(3, 4)
    f = lambda t: np.array([1 + 2 * t - t ** 2 + 0.5 * t ** 3, 3 * t])  # noqa: E731
    for t in (0.0, 0.01, 0.02, 0.035, 0.05):              # non-uniform times are fine
        est.push(t, f(t))
    x, xd, xdd = est.estimate()
    np.testing.assert_allclose(x, f(0.05), atol=1e-12)
    np.testing.assert_allclose(xd, [2 - 2 * 0.05 + 1.5 * 0.05 ** 2, 3.0], atol=1e-9)
    np.testing.assert_allclose(xdd, [-2 + 3 * 0.05, 0.0], atol=1e-6)
    x, xd, xdd = est.estimate(0.005)
    np.testing.assert_allclose(x, f(0.055), atol=1e-12)
    np.testing.assert_allclose(xdd, [-2 + 3 * 0.055, 0.0], atol=1e-6)


# ------------------------------------------------------------------------------------------
# controller: parameters, status, batch = single
# ------------------------------------------------------------------------------------------

def _status_fields() -> set[str]:
    text = (ROOT / "msg_defs" / "msg" / "FollowerStatus.msg").read_text()
    return {m.group(1) for m in re.finditer(r"^\s*[\w/\[\]]+\s+(\w+)", text, re.M)}


def test_make_controller_equals_controller_from_params_and_status_fields():
    setup = build_setup("hexagon")
    p = setup.controller_params("f3")
    assert all(isinstance(v, (str, float, int, bool, list)) for v in p.values())
    a, b = setup.make_controller("f3"), controller_from_params(p)
    world = setup.make_world()
    for k in range(5):
        t = setup.time(k)
        ref, own = setup.reference_source.poses(t), world.poses()[2]
        ca, cb = a.step(t, ref, own), b.step(t, ref, own)
        np.testing.assert_array_equal(ca, cb)
    st = a.status()
    assert set(st) <= _status_fields(), set(st) - _status_fields()
    assert st["vehicle"] == "f3" and st["commanded"]["bearing"] == pytest.approx(math.radians(150))
    assert st["position_error"] > 10


def test_batch_equals_single_controllers():
    setup = build_setup("hexagon", None, {"t_end": 2.0})
    rb, rs = simulate(setup, batched=True), simulate(setup, batched=False)
    np.testing.assert_allclose(rb["pos"], rs["pos"], atol=1e-12, rtol=0)


def test_update_params_reshapes_and_rejects_atomically():
    ctl = controller_from_params({"spec.distance": 10.0, "spec.bearing": 0.5})
    ctl.update_params({"spec.distance": 12.0, "spec.bearing": -1.0})
    np.testing.assert_allclose(ctl.slots()[0], [12 * np.cos(-1.0), 12 * np.sin(-1.0), 0.0])
    before = ctl.params
    for bad in ({"spec.distance": 5.0, "spec.bearing": 9.0},      # out of range
                {"spec.distance": 5.0, "law": "polar"},            # not a runtime parameter
                {"gains.k0": [0.25, -1.0, 0.25]}):
        with pytest.raises(ParameterError):
            ctl.update_params(bad)
        assert ctl.params == before


def test_runtime_reshape_in_closed_loop():
    setup = build_setup("hexagon", "rigid_C", {"t_end": 40.0})
    ctl = setup.scheme.batch_from_params([setup.controller_params(n)
                                          for n in setup.follower_names])
    world = setup.make_world()
    for k in range(setup.n_steps):
        t = setup.time(k)
        if k == 2000:                                     # at 20 s: vehicle 1 moves to d = 15 m
            ctl.update_params({"spec.distance": 15.0}, index=0)
        world.step(ctl.step(t, setup.reference_source.poses(t), world.poses()))
    st = ctl.statuses()[0]
    assert st["measured"]["distance"] == pytest.approx(15.0, abs=0.02)
    assert ctl.statuses()[1]["measured"]["distance"] == pytest.approx(10.0, abs=1e-3)


# ------------------------------------------------------------------------------------------
# the spec's figures (§8)
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def hexagon_run():
    """``get(preset) -> (setup, run)``: the batched offline run of the hexagon (whole scenario)
    with that preset, run once per module."""
    runs: dict[str, tuple] = {}

    def get(preset: str) -> tuple:
        if preset not in runs:
            setup = build_setup("hexagon", preset)
            runs[preset] = (setup, run_offline(setup, fast=True))
        return runs[preset]
    return get


@pytest.mark.parametrize("preset,t01,t001,pair", [("literal_C", 17.7, 22.7, 3.46),
                                                  ("literal_P", 17.2, 22.3, 0.39),
                                                  ("rigid_C", 17.7, 22.8, 0.71)])
def test_hexagon_convergence_figures(hexagon_run, preset, t01, t001, pair):
    s = summarize(spec_series(*hexagon_run(preset)))
    print(f"\n{preset}: t(<0.1 m) = {s['t_0.1m']:.2f} s, t(<0.01 m) = {s['t_0.01m']:.2f} s, "
          f"rate = {s['rate']:.3f} 1/s, min pair = {s['min_pair']:.3f} m "
          f"(V{s['min_pair_i']}-V{s['min_pair_j']} at {s['min_pair_t']:.2f} s)")
    assert s["max_e0"] == pytest.approx(51.2, abs=0.05)
    assert s["t_0.1m"] == pytest.approx(t01, rel=0.1)
    assert s["t_0.01m"] == pytest.approx(t001, rel=0.1)
    assert s["rate"] == pytest.approx(0.472, rel=0.1)
    assert s["max_error_after_30s"] < 1e-3
    # the scheme has no collision avoidance: the transient minimum is what it is (spec §9)
    assert s["min_pair"] == pytest.approx(pair, rel=0.1)


def test_hexagon_never_trips_the_health_monitor(hexagon_run):
    """The shipped hexagon with its default preset runs without a health-monitor trip (every
    shipped scenario does)."""
    assert load_scenario("hexagon")["default_preset"] == "literal_C"
    setup, run = hexagon_run("literal_C")
    assert_never_trips(run, setup.dt)


def test_zero_initial_speed_converges_with_clamped_inverse():
    scen = load_scenario("hexagon")
    scen["followers"]["speed"][0] = 0.0
    setup = build_setup(scen, "rigid_C", {"t_end": 30.0})     # settled (< 0.01 m) by 22.8 s
    res = simulate(setup)
    s = summarize(res)
    assert s["t_0.1m"] == pytest.approx(17.7, rel=0.1)
    assert s["t_0.01m"] == pytest.approx(22.8, rel=0.1)
    assert np.all(np.isfinite(res["cmd"]))


def test_hexagon_3d_octahedron_converges():
    """40 s of the 60 s scenario: the fit of the rate ends where the error is below 1e-4 m
    (32.6 s), the octahedron is read at 40 s (every figure as over 60 s)."""
    setup = build_setup("hexagon_3d", None, {"t_end": 40.0})
    res = simulate(setup)
    s = summarize(res)
    print(f"\n3-D rigid: t(<0.1 m) = {s['t_0.1m']:.2f} s, t(<0.01 m) = {s['t_0.01m']:.2f} s, "
          f"rate = {s['rate']:.3f}, min pair = {s['min_pair']:.3f} m")
    assert s["t_0.1m"] == pytest.approx(17.6, rel=0.1)
    assert s["t_0.01m"] == pytest.approx(22.7, rel=0.1)
    assert s["rate"] == pytest.approx(0.472, rel=0.1)
    assert s["min_pair"] == pytest.approx(2.63, rel=0.1)
    final = res["pos"][-1]
    dist = np.linalg.norm(final[:, None] - final[None], axis=-1)[np.triu_indices(6, 1)]
    assert set(np.round(dist, 2)) == {14.14, 20.0}                  # regular octahedron
    assert res["pos"][..., 2].max() <= -2.0 + 1e-9                   # never surfaces


def test_scaled_generator_and_shipped_files():
    for n in (6, 24, 96):
        scen = scaled_hexagon_scenario(n)
        setup = build_setup(scen, None, {"t_end": 0.05})
        assert len(setup.follower_names) == n and setup.reference_names == ["vl1", "vl2"]
    shipped = load_scenario("hexagon_scaled_24")
    assert len(shipped["followers"]["x"]) == 24
    with pytest.raises(ScenarioError, match="followers.y"):
        bad = load_scenario("hexagon")
        bad["followers"]["y"] = bad["followers"]["y"][:5]
        build_setup(bad)


def test_lead_offline_runner_fast_and_reference_paths_agree():
    from sim_world.offline import run_offline
    setup = build_setup("hexagon", None, {"t_end": 1.0})
    fast, ref = run_offline(setup, fast=True), run_offline(setup)
    np.testing.assert_allclose(fast["poses"], ref["poses"], atol=1e-12, rtol=0)
    for key in ("status.position_error", "status.commanded_yaw_rate", "status.measured.bearing",
                "status.formation_error"):
        np.testing.assert_allclose(fast[key], ref[key], atol=1e-9, rtol=0)
    ours = simulate(setup)
    np.testing.assert_allclose(fast["poses"][:, :, :3], ours["pos"], atol=1e-12, rtol=0)

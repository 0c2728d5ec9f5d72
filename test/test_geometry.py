"""Geometry of the NN leader-follower scheme (spec §2-§5, §10) against analytic results and
finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.geometry import DegenerateBaselineError, level_frame, to_leader_axes, unicycle_arc, wrap
from formation_ctrl.schemes.nn_leader_follower.geometry import v_shape_constants, v_shape_specs
from formation_ctrl.slots import distance_bearing_of as formation_spec
from formation_ctrl.slots import distance_bearing_slot as desired_position
from formation_ctrl.slots import leader_term

from support.analysis import formation_rate, invert_los_velocity, los_velocity

RNG = np.random.default_rng(1)


def random_configs(n: int) -> tuple[np.ndarray, np.ndarray]:
    leader = np.column_stack([RNG.uniform(-50, 50, n), RNG.uniform(-50, 50, n),
                              RNG.uniform(-math.pi, math.pi, n)])
    d = RNG.uniform(3, 30, n)
    ang = RNG.uniform(-math.pi, math.pi, n)
    follower = np.column_stack([leader[:, 0] + d * np.cos(ang), leader[:, 1] + d * np.sin(ang),
                                RNG.uniform(-math.pi, math.pi, n)])
    return leader, follower


def test_wrap_range_and_values() -> None:
    a = np.linspace(-20, 20, 4001)
    w = wrap(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert wrap(3 * math.pi) == pytest.approx(math.pi)
    assert isinstance(wrap(1.0), float)


def test_formation_spec_quadrants_and_inverse() -> None:
    # follower straight behind, behind-left, behind-right of a leader heading +y
    leader = np.array([0.0, 0.0, math.pi / 2])
    d, phi, gamma, phi_i = formation_spec(leader, np.array([0.0, -10.0, math.pi / 2]))
    assert (d, phi, gamma, phi_i) == pytest.approx((10.0, 0.0, math.pi / 2, 0.0))
    _, phi_left, _, _ = formation_spec(leader, np.array([-3.0, -10.0, 0.0]))  # left of leader
    _, phi_right, _, _ = formation_spec(leader, np.array([3.0, -10.0, 0.0]))
    assert phi_left < 0 < phi_right
    leader, follower = random_configs(2000)
    d, phi, _, _ = formation_spec(leader, follower)
    np.testing.assert_allclose(desired_position(leader, d, phi), follower[:, :2], atol=1e-12)
    assert np.all(np.abs(phi) <= math.pi)


def test_v_shape_constants() -> None:
    big_l, phi = v_shape_constants(10.0, 7.0)
    assert big_l == pytest.approx(15.7479, abs=5e-5)
    assert phi == pytest.approx(0.3197, abs=5e-5)
    specs = v_shape_specs(10.0, 7.0)
    leader = np.array([0.0, 0.0, 0.0])
    rel = to_leader_axes(leader, desired_position(leader, specs[:, 0], specs[:, 1]))
    np.testing.assert_allclose(rel, [[-10, 0], [-14.9497, 4.9497], [-14.9497, -4.9497]],
                               atol=1e-4)  # f2 (phi < 0) on the left, f3 on the right


def _flow(state: np.ndarray, nu: np.ndarray, h: float) -> np.ndarray:
    return unicycle_arc(state, nu[:, 0], nu[:, 2], h, v=nu[:, 1])


def test_formation_rate_identity_vs_finite_differences() -> None:
    leader, follower = random_configs(2000)
    nu_l = np.column_stack([RNG.uniform(20, 35, 2000), RNG.uniform(-2, 2, 2000),
                            RNG.uniform(-0.5, 0.5, 2000)])
    nu_i = np.column_stack([RNG.uniform(0, 40, 2000), RNG.uniform(-2, 2, 2000),
                            RNG.uniform(-1, 1, 2000)])
    h = 1e-5
    fp = formation_spec(_flow(leader, nu_l, h), _flow(follower, nu_i, h))
    fm = formation_spec(_flow(leader, nu_l, -h), _flow(follower, nu_i, -h))
    fd = np.column_stack([(fp[0] - fm[0]) / (2 * h), wrap(fp[1] - fm[1]) / (2 * h)])
    d, phi, _, phi_i = formation_spec(leader, follower)
    np.testing.assert_allclose(formation_rate(d, phi, phi_i, nu_i, nu_l), fd, atol=1e-5)


def test_leader_term_straight_behind() -> None:
    delta = leader_term(np.array(10.0), np.array(0.0), np.array([25.0, 0.0, 0.1]))
    np.testing.assert_allclose(delta, [25.0, -0.1])


def test_underactuated_inversion() -> None:
    cbar = RNG.normal(0, 20, (1000, 2))
    gamma = RNG.uniform(-math.pi, math.pi, 1000)
    u, psi = invert_los_velocity(cbar, gamma)
    c = los_velocity(u, np.zeros_like(u), wrap(gamma - psi))
    np.testing.assert_allclose(c, cbar, atol=1e-12, rtol=0)
    assert np.all(u >= 0)


def test_unicycle_arc_exact() -> None:
    s0 = np.array([1.0, 2.0, 0.3])
    # straight line, r = 0
    np.testing.assert_allclose(unicycle_arc(s0, 10.0, 0.0, 0.5),
                               [1 + 5 * math.cos(0.3), 2 + 5 * math.sin(0.3), 0.3], atol=1e-14)
    # circle of radius u/r: full revolution returns to the start
    np.testing.assert_allclose(unicycle_arc(s0, 5.0, 0.5, 4 * math.pi)[:2], s0[:2], atol=1e-12)
    # quarter circle from the origin heading +x, left turn: ends at (R, R)
    np.testing.assert_allclose(unicycle_arc(np.zeros(3), 2.0, 1.0, math.pi / 2),
                               [2.0, 2.0, math.pi / 2], atol=1e-14)
    # r -> 0 is continuous, and fine substeps agree (composition property)
    a = unicycle_arc(s0, 10.0, 1e-12, 0.1)
    np.testing.assert_allclose(a, unicycle_arc(s0, 10.0, 0.0, 0.1), atol=1e-12)
    s = s0.copy()
    for _ in range(100):
        s = unicycle_arc(s, 7.0, -0.8, 0.001, v=0.3)
    np.testing.assert_allclose(s, unicycle_arc(s0, 7.0, -0.8, 0.1, v=0.3), atol=1e-12)
    # batched
    out = unicycle_arc(np.tile(s0, (4, 1)), np.array([0, 1, 2, 3.0]), np.array([0, .1, .2, .3]), .1)
    assert out.shape == (4, 3)


def test_level_frame_batched_rows_equal_the_single_frame_and_the_vector_form() -> None:
    p = RNG.normal(size=(50, 3)) * [10.0, 10.0, 3.0]
    frames = level_frame(p)
    assert frames.shape == (50, 3, 3)
    for q, r in zip(p, frames):
        assert np.array_equal(r, level_frame(q))          # one formula, bit for bit
    x_b = p / np.linalg.norm(p, axis=-1, keepdims=True)  # x along p, y horizontal, z up-ish
    z_b = np.array([0.0, 0.0, 1.0]) - x_b[:, 2:3] * x_b
    z_b /= np.linalg.norm(z_b, axis=-1, keepdims=True)
    np.testing.assert_allclose(frames[:, :, 0], x_b, atol=1e-12)
    np.testing.assert_allclose(frames[:, :, 1], np.cross(z_b, x_b), atol=1e-12)
    np.testing.assert_allclose(frames[:, :, 2], z_b, atol=1e-12)
    with pytest.raises(DegenerateBaselineError):
        level_frame(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]))  # second one vertical

"""The leader-motion estimator against analytic motion (formation_ctrl.leader_motion)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.leader_motion import LeaderMotionEstimator, divided_difference_weights

DT = 0.01


def line(t: np.ndarray, u0: float = 25.0, a: float = 0.0, psi: float = 2.5) -> np.ndarray:
    """``(K, 3)`` poses of straight motion along psi, speed u0 + a t."""
    s = u0 * t + 0.5 * a * t * t
    return np.stack([10.0 + s * math.cos(psi), -5.0 + s * math.sin(psi),
                     np.full_like(t, psi)], axis=1)


def circle(t: np.ndarray, u: float = 25.0, r: float = 0.1, psi0: float = 3.0) -> np.ndarray:
    """``(K, 3)`` poses of a constant turn (speed u, yaw rate r, no sideslip)."""
    psi = psi0 + r * t
    return np.stack([u / r * (np.sin(psi) - math.sin(psi0)),
                     -u / r * (np.cos(psi) - math.cos(psi0)), psi], axis=1)


def feed(est: LeaderMotionEstimator, t: np.ndarray, poses: np.ndarray) -> None:
    for k in range(len(t)):
        est.update(t[k], np.broadcast_to(poses[k], (est.batch, 3)))


def test_divided_difference_weights_give_the_third_derivative_of_a_cubic() -> None:
    t = np.array([0.0, 0.013, 0.021, 0.04])            # irregular stamps
    w = divided_difference_weights(t)
    assert np.sum(w * (2.0 + 3.0 * t - t ** 2 + 0.5 * t ** 3)) == pytest.approx(3.0, rel=1e-9)
    assert abs(np.sum(w * (1.0 + t + t ** 2))) < 1e-6   # a quadratic has none


def test_constant_speed_is_exact_and_still() -> None:
    t = np.arange(300) * DT
    est = LeaderMotionEstimator(2)
    feed(est, t, line(t))
    m = est.estimate()
    np.testing.assert_allclose(m.velocity, [[25 * math.cos(2.5), 25 * math.sin(2.5)]] * 2,
                               atol=1e-7)
    np.testing.assert_allclose(m.acceleration, 0.0, atol=1e-5)
    np.testing.assert_allclose(m.yaw_rate, 0.0, atol=1e-9)
    np.testing.assert_allclose(m.body_velocity()[:, :2], [[25.0, 0.0]] * 2, atol=1e-7)
    assert est.ready.all()


def test_constant_acceleration_is_exact_also_ahead() -> None:
    t = np.arange(200) * DT
    est = LeaderMotionEstimator(1)
    feed(est, t, line(t, u0=20.0, a=1.8, psi=-0.4))
    for ahead in (0.0, 0.005, 0.1):
        m = est.estimate(ahead)
        speed = 20.0 + 1.8 * (t[-1] + ahead)
        np.testing.assert_allclose(m.velocity[0], speed * np.array([math.cos(-0.4),
                                                                    math.sin(-0.4)]), atol=1e-6)
        np.testing.assert_allclose(m.acceleration[0], 1.8 * np.array([math.cos(-0.4),
                                                                      math.sin(-0.4)]), atol=1e-4)
        assert m.t[0] == pytest.approx(t[-1] + ahead)


def test_constant_turn_through_the_angle_wrap() -> None:
    t = np.arange(400) * DT                              # psi 3.0 -> 3.4 rad: crosses +pi
    est = LeaderMotionEstimator(1)
    p = circle(t)
    p[:, 2] = np.arctan2(np.sin(p[:, 2]), np.cos(p[:, 2]))   # poses carry wrapped yaw
    feed(est, t, p)
    m = est.estimate()
    psi = 3.0 + 0.1 * t[-1]
    assert m.yaw_rate[0] == pytest.approx(0.1, abs=1e-9)
    assert m.yaw[0] == pytest.approx(psi, abs=1e-9)                # tracked unwrapped
    np.testing.assert_allclose(m.velocity[0], 25.0 * np.array([math.cos(psi), math.sin(psi)]),
                               atol=1e-5)
    # centripetal acceleration u r towards the centre
    np.testing.assert_allclose(m.acceleration[0], 2.5 * np.array([-math.sin(psi), math.cos(psi)]),
                               atol=2e-3)


def test_lost_samples_and_irregular_stamps() -> None:
    """Rows that miss samples (``valid`` False) or have jittered stamps are as exact on
    quadratic motion as the regular row, and the other rows are not disturbed."""
    rng = np.random.default_rng(0)
    t = np.arange(300) * DT
    jitter = t + rng.uniform(-0.3, 0.3, len(t)) * DT
    est = LeaderMotionEstimator(3)
    ref = LeaderMotionEstimator(1)
    for k in range(len(t)):
        stamps = np.array([t[k], t[k], jitter[k]])
        poses = np.stack([line(np.array([s]), 22.0, -1.2, 0.7)[0] for s in stamps])
        took = est.update(stamps, poses, valid=np.array([True, k % 7 != 3 and k != 150, True]))
        assert took[0] and took[2] and took[1] == (k % 7 != 3 and k != 150)
        ref.update(t[k], poses[:1])
    m, r = est.estimate(), ref.estimate()
    np.testing.assert_allclose(m.velocity[0], r.velocity[0], rtol=1e-12)  # row 1 no influence
    for row, stamp in ((0, t[-1]), (1, t[-1]), (2, jitter[-1])):
        speed = 22.0 - 1.2 * stamp
        np.testing.assert_allclose(m.velocity[row], speed * np.array([math.cos(0.7),
                                                                      math.sin(0.7)]), atol=1e-5)
    assert est.samples[1] == len(t) - len([k for k in range(len(t)) if k % 7 == 3 or k == 150])


def test_bad_samples_are_refused() -> None:
    est = LeaderMotionEstimator(2)
    assert est.update(0.0, np.zeros((2, 3))).all()
    took = est.update(np.array([0.0, 0.01]), np.array([[1.0, 0, 0], [np.nan, 0, 0]]))
    assert not took.any()                     # a repeated stamp, a non-finite pose
    assert est.update(0.01, np.zeros((2, 3))).tolist() == [True, True]
    with pytest.raises(ValueError):
        LeaderMotionEstimator(1, yaw_std=0.0)


def test_noise_statistics_and_the_estimated_noise() -> None:
    """With 1 cm / 2 mrad white pose noise the filter finds the noise level (on average
    within 5 %, every row within 30 %),
    its estimate is far less noisy than the poses, and its own covariance bounds its velocity
    error without being useless (normalised error variance below 1.2 and above 0.3: on a
    straight line, below 1, since the model allows for a jerk the line does not have)."""
    rng = np.random.default_rng(1)
    b, n = 40, 1500
    t = np.arange(n) * DT
    truth = line(t, 25.0, 0.0, 0.3)
    est = LeaderMotionEstimator(b)
    pos_err, vel_err, yaw_err, nees = [], [], [], []
    for k in range(n):
        meas = truth[k] + rng.standard_normal((b, 3)) * [0.01, 0.01, 0.002]
        est.update(t[k], meas)
        if k > 500:
            m = est.estimate()
            pos_err.append(m.position[:, 0] - truth[k, 0])
            vel_err.append(m.velocity[:, 0] - 25.0 * math.cos(0.3))
            yaw_err.append(m.yaw - 0.3)
            nees.append(vel_err[-1] ** 2 / est.filter.cov[:, 0, 1, 1])
    np.testing.assert_allclose(est.noise_std.mean(axis=0), [0.01, 0.01, 0.002], rtol=0.05)
    np.testing.assert_allclose(est.noise_std, np.tile([0.01, 0.01, 0.002], (b, 1)), rtol=0.3)
    assert np.std(pos_err) < 0.5 * 0.01 and np.std(yaw_err) < 0.5 * 0.002
    assert 0.3 < np.mean(nees) < 1.2


def test_noise_free_stream_sits_at_the_floor() -> None:
    t = np.arange(200) * DT
    est = LeaderMotionEstimator(1, noise_floor=(1e-4, 1e-5))
    feed(est, t, circle(t))
    np.testing.assert_allclose(est.noise_std, [[1e-4, 1e-4, 1e-5]])
    fixed = LeaderMotionEstimator(1, adaptive_noise=False)
    feed(fixed, t, circle(t))
    np.testing.assert_allclose(fixed.noise_std, [[0.01, 0.01, 0.002]])


def test_one_padded_filter_is_the_textbook_kalman_filter() -> None:
    """x (order 4) and psi (order 3) of the padded filter, through its fixed-point gains and a
    lost sample after them, equal the Kalman equations written out per channel."""
    from formation_ctrl.leader_motion import process_noise, transition
    rng = np.random.default_rng(4)
    t = np.arange(400) * DT
    t = np.delete(t, 300)                                     # a lost sample: h = 2 dt once
    truth = circle(t, r=0.05, psi0=0.2)
    meas = truth + rng.standard_normal(truth.shape) * [0.01, 0.01, 0.002]
    est = LeaderMotionEstimator(1, adaptive_noise=False)
    for k in range(len(t)):
        est.update(t[k], meas[k:k + 1])
    for col, order, std, density in ((0, 4, 0.01, 10.0), (2, 3, 0.002, 0.1)):
        z = np.zeros(order)
        z[0] = meas[0, col]
        cov = np.diag([std ** 2] + [v ** 2 for v in (50.0, 20.0, 20.0)[:order - 1]])
        for k in range(1, len(t)):
            h = t[k] - t[k - 1]
            f = transition(h, order)
            z, cov = f @ z, f @ cov @ f.T + density ** 2 * process_noise(h, order)
            gain = cov[:, 0] / (cov[0, 0] + std ** 2)
            z = z + gain * (meas[k, col] - z[0])
            cov = cov - np.outer(gain, cov[0])
        np.testing.assert_allclose(est.filter.z[0, col, :order], z, rtol=1e-7, atol=1e-9)
    assert est.filter._steady is None or est.all_ready

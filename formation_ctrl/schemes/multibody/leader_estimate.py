"""The multibody follower's estimate of the leader's eta_L', eta_L'' (and jerk) from its poses.

The constraint law needs the leader's velocity and acceleration, yaw acceleration included
(spec MULTIBODY_CONSTRAINT_FORMATION §5.4, [B-11]); the follower sees only the leader's pose
stream. :class:`LeaderEstimate` is :class:`formation_ctrl.leader_motion.LeaderMotionEstimator`
(constant-jerk Kalman filters on x, y and psi, exact over each stamp interval) for one leader,
with the pose noise estimated from the stream (``adaptive_noise``): on the noise-free poses of
the simulation the noise estimate sits at its floor (0.1 mm, 0.01 mrad), the filter's bandwidth
is then about 30 rad/s and its lag on the leader's programme (smooth, |jerk| <= 1 m/s^3) is far
below a millimetre; on noisy poses the noise estimate rises to the true noise and the bandwidth
falls to what ``estimator.snap_density`` / ``estimator.yaw_snap_density`` give at that noise
(about 13 rad/s at 1 cm / 1 mrad), as with the fixed filter.
"""

from __future__ import annotations

import numpy as np

from formation_ctrl.leader_motion import LeaderMotionEstimator

NOISE_FLOOR = (1e-6, 1e-7)     # m, rad: the bandwidth cap on noise-free poses


class LeaderEstimate:
    """One leader's (eta, eta', eta'', eta''') from its stamped poses (inertial, psi unwrapped).

    Args:
        meas_std: ``(x, y, psi)`` pose noise sigma (m, m, rad): the start of the estimate with
            ``adaptive_noise``, the assumed value without.
        snap_density: ``(x, y, psi)`` white-snap densities (m/s^4/sqrt(Hz), rad/s^4/sqrt(Hz));
            x and y share the first.
        adaptive_noise: estimate the pose noise from the stream.
    """

    def __init__(self, meas_std: tuple[float, float, float],
                 snap_density: tuple[float, float, float], adaptive_noise: bool = True,
                 noise_floor: tuple[float, float] = NOISE_FLOOR) -> None:
        self.filter = LeaderMotionEstimator(
            1, position_order=4, yaw_order=4, position_std=meas_std[0], yaw_std=meas_std[2],
            position_density=snap_density[0], yaw_density=snap_density[2],
            adaptive_noise=adaptive_noise, noise_floor=noise_floor)

    def update(self, t: float, eta: np.ndarray) -> None:
        """Feed the pose sample eta ``(3,)`` [x, y, psi] taken at time t (s)."""
        self.filter.update(t, np.asarray(eta, float)[None])

    def estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(eta, eta', eta'', eta''')`` ``(3,)`` each, inertial (psi unwrapped)."""
        m = self.filter.estimate()
        return (np.append(m.position[0], m.yaw[0]), np.append(m.velocity[0], m.yaw_rate[0]),
                np.append(m.acceleration[0], m.yaw_acceleration[0]),
                np.append(m.jerk[0], m.yaw_jerk[0]))

"""Leader-motion feed-forward, yaw-lag inverse and mid-step evaluation of law [5.18] (ROS-free).

DRAFT: math to be written out once the design is measured.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from formation_ctrl.geometry import unicycle_arc, wrap
from formation_ctrl.leader_motion import LeaderMotionEstimator, MotionEstimate


@dataclass
class LawPoint:
    """Law [5.18] and inversion [5.6] evaluated at one instant (arrays with leading B)."""

    f: np.ndarray          # (B, 2) [d, phi_L]
    gamma: np.ndarray      # (B,) LOS angle follower -> leader (rad)
    e: np.ndarray          # (B, 2) f_d - f
    delta_ff: np.ndarray   # (B, 2) leader term of the estimated leader velocity
    cbar: np.ndarray       # (B, 2) LOS-frame velocity command (unsaturated)
    speed: np.ndarray      # (B,) |cbar| (m/s)
    heading: np.ndarray    # (B,) psi_bar (rad)


def leader_term_ff(d: np.ndarray, gamma: np.ndarray, velocity: np.ndarray,
                   yaw_rate: np.ndarray) -> np.ndarray:
    """Delta ``(B, 2)`` of [5.4] from the leader's inertial velocity ``(B, 2)`` (m/s) and yaw rate
    ``(B,)``: ``[v_L . e_gamma, (v_L . e_gamma_perp) / d - r_L]`` (equals
    :func:`formation_ctrl.geometry.leader_term` with the body velocity)."""
    c, s = np.cos(gamma), np.sin(gamma)
    vx, vy = velocity[:, 0], velocity[:, 1]
    out = np.empty((len(d), 2))
    out[:, 0] = vx * c + vy * s
    out[:, 1] = (-vx * s + vy * c) / d - yaw_rate
    return out


def evaluate_law(leader_xy: np.ndarray, leader_psi: np.ndarray, leader_vel: np.ndarray,
                 leader_rate: np.ndarray, own_xy: np.ndarray, f_d: np.ndarray,
                 fd_dot: np.ndarray, k_n: np.ndarray, delta_nn: np.ndarray,
                 d_min: float) -> LawPoint:
    """Law [5.18] with ``Delta_hat = Delta(v_L_hat, r_L_hat) + Delta_NN`` and inversion [5.6]
    at the given (predicted) leader and own positions."""
    dx = leader_xy[:, 0] - own_xy[:, 0]
    dy = leader_xy[:, 1] - own_xy[:, 1]
    d = np.hypot(dx, dy)
    gamma = np.arctan2(dy, dx)
    phi = wrap(gamma - leader_psi)
    f = np.stack([d, phi], axis=1)
    e = np.stack([f_d[:, 0] - d, wrap(f_d[:, 1] - phi)], axis=1)
    dff = leader_term_ff(np.maximum(d, d_min), gamma, leader_vel, leader_rate)
    cbar = -(fd_dot + k_n[:, None] * e - dff - delta_nn)
    cbar[:, 1] *= np.maximum(d, d_min)
    speed = np.hypot(cbar[:, 0], cbar[:, 1])
    heading = wrap(np.arctan2(cbar[:, 1], cbar[:, 0]) + gamma)
    return LawPoint(f, gamma, e, dff, cbar, speed, heading)


class PrecisionLayer:
    """Leader-motion estimate and the predictive evaluation of the law for a batch."""

    def __init__(self, batch: int, p: Mapping[str, Any]) -> None:
        self.estimator = LeaderMotionEstimator(
            batch, position_order=p["estimator.position_order"],
            yaw_order=p["estimator.yaw_order"], position_std=p["estimator.position_noise"],
            yaw_std=p["estimator.yaw_noise"], position_density=p["estimator.position_density"],
            yaw_density=p["estimator.yaw_density"], adaptive_noise=p["estimator.adaptive_noise"])
        self.load(p)
        self.rate_ff = np.zeros(batch)
        self.motion: MotionEstimate | None = None

    def load(self, p: Mapping[str, Any]) -> None:
        self.ff_leader = p["feedforward.leader"]
        self.mid_step = p["feedforward.mid_step"]
        self.heading_rate = p["feedforward.heading_rate"]

    def observe(self, t: float, leader: np.ndarray) -> np.ndarray:
        """Feed the measured leader ``(B, 3)``; returns the filtered leader ``(B, 3)``."""
        self.estimator.update(t, leader)
        self.motion = self.estimator.estimate()
        return self.motion.planar()

    def command(self, now: LawPoint, own: np.ndarray, heading: np.ndarray, f_d: np.ndarray,
                fd_dot: np.ndarray, k_n: np.ndarray, delta_nn: np.ndarray, d_min: float,
                dt: float, td: float, r_max: float) -> tuple[np.ndarray, np.ndarray]:
        """``(u_raw, r_raw)``: speed aimed at mid-step, yaw rate with the lag inverse."""
        if not (self.mid_step or self.heading_rate):
            return now.speed, wrap(now.heading - heading) / td
        tau = 0.5 * dt
        lead = self.estimator.estimate(tau)
        r_lag = wrap(now.heading - heading) / td
        r0 = np.clip(r_lag + self.rate_ff, -r_max, r_max)
        own_h = unicycle_arc(np.stack([own[:, 0], own[:, 1], heading], 1), now.speed, r0, tau)
        fd_h = f_d + tau * fd_dot
        fd_h[:, 1] = wrap(fd_h[:, 1])
        half = evaluate_law(lead.position, lead.yaw, lead.velocity, lead.yaw_rate,
                            own_h[:, :2], fd_h, fd_dot, k_n, delta_nn, d_min)
        u_raw = half.speed if self.mid_step else now.speed
        self.rate_ff = (2.0 * wrap(half.heading - now.heading) / dt if self.heading_rate
                        else np.zeros_like(r_lag))
        return u_raw, r_lag + self.rate_ff

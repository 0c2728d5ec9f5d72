"""Tracks of the neighbours a follower's range sensor detects (map frame): unlabelled
detections associated greedily to the predicted tracks and filtered by a constant-velocity
alpha-beta filter (the decisions: :mod:`formation_ctrl.safety`). ROS-free.
"""

from __future__ import annotations

import numpy as np


class NeighborTracker:
    """Tracks of the detected neighbours of N vehicles, map frame (see module docstring).

    Arrays have shape ``(N, T, ...)`` with T track slots (grown as needed): ``pos`` (m),
    ``vel`` (m/s), ``alive``, ``has_vel``, ``seen`` (time of the last detection, s).
    """

    def __init__(self, n: int, alpha: float, beta: float, gate: float, max_speed: float,
                 timeout: float) -> None:
        self.n = n
        self.alpha, self.beta, self.gate = alpha, beta, gate
        self.max_speed, self.timeout = max_speed, timeout
        self.t: float | None = None
        self.pos = np.zeros((n, 0, 2))
        self.vel = np.zeros((n, 0, 2))
        self.alive = np.zeros((n, 0), bool)
        self.has_vel = np.zeros((n, 0), bool)
        self.seen = np.zeros((n, 0))

    def _grow(self, slots: int) -> None:
        extra = slots - self.pos.shape[1]
        if extra <= 0:
            return
        n = self.n
        self.pos = np.concatenate([self.pos, np.zeros((n, extra, 2))], 1)
        self.vel = np.concatenate([self.vel, np.zeros((n, extra, 2))], 1)
        self.alive = np.concatenate([self.alive, np.zeros((n, extra), bool)], 1)
        self.has_vel = np.concatenate([self.has_vel, np.zeros((n, extra), bool)], 1)
        self.seen = np.concatenate([self.seen, np.zeros((n, extra))], 1)

    def update(self, t: float, z: np.ndarray, valid: np.ndarray) -> None:
        """Predict to t (s) and correct with the detections ``z (N, K, 2)`` (map, m) where
        ``valid (N, K)``."""
        if self.t is not None and t > self.t:
            h = t - self.t
            move = (self.alive & self.has_vel)[..., None]
            self.pos = np.where(move, self.pos + self.vel * h, self.pos)
        self.t = t
        n, k = valid.shape
        self._grow(int(self.alive.sum(1).max(initial=0)) + k)
        if k == 0:
            self._expire(t)
            return
        tt = self.pos.shape[1]
        ar = np.arange(n)
        gate = self.gate + np.where(self.has_vel, 0.0, self.max_speed * (t - self.seen))
        zz = np.where(valid[..., None], z, 0.0)
        dist = np.linalg.norm(self.pos[:, :, None, :] - zz[:, None, :, :], axis=-1)
        ok = self.alive[:, :, None] & valid[:, None, :] & (dist <= gate[:, :, None])
        cost = np.where(ok, dist, np.inf)
        match = np.full((n, k), -1)
        for _ in range(min(tt, k)):
            flat = cost.reshape(n, -1)
            idx = np.argmin(flat, axis=1)
            hit = np.isfinite(flat[ar, idx])
            if not hit.any():
                break
            ti, ki, rows = idx[hit] // k, idx[hit] % k, ar[hit]
            match[rows, ki] = ti
            cost[rows, ti, :] = np.inf
            cost[rows, :, ki] = np.inf
        vi, kj = np.nonzero(match >= 0)
        ti = match[vi, kj]
        if len(vi):
            meas = z[vi, kj]
            old, hv = self.pos[vi, ti], self.has_vel[vi, ti]
            gap = np.maximum(t - self.seen[vi, ti], 1e-9)[:, None]
            res = meas - old
            self.pos[vi, ti] = np.where(hv[:, None], old + self.alpha * res, meas)
            self.vel[vi, ti] = np.where(hv[:, None], self.vel[vi, ti] + self.beta / gap * res,
                                        res / gap)
            self.has_vel[vi, ti] = True
            self.seen[vi, ti] = t
        new = valid & (match < 0)
        if new.any():
            free = np.argsort(self.alive, axis=1, kind="stable")     # free slots first
            rank = np.cumsum(new, axis=1) - 1
            vi, kj = np.nonzero(new)
            slot = free[vi, rank[vi, kj]]
            self.pos[vi, slot] = z[vi, kj]
            self.vel[vi, slot] = 0.0
            self.alive[vi, slot] = True
            self.has_vel[vi, slot] = False
            self.seen[vi, slot] = t
        self._expire(t)

    def _expire(self, t: float) -> None:
        self.alive &= (t - self.seen) <= self.timeout + 1e-9

    def reset(self) -> None:
        """Forget every track."""
        self.__init__(self.n, self.alpha, self.beta, self.gate, self.max_speed, self.timeout)

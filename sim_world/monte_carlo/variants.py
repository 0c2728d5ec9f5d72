"""Monte-Carlo variants: the per-run draws and the randomizations every scheme supports.

Run i draws its variant from ``numpy.random.default_rng([seed, i])`` in a fixed order and its
sensor noise from ``default_rng([seed, i, 1])`` (:func:`noise_generator`), so run i is the same
for every N and for the batched and the looped execution. Sensor noise and measurement delay
are applied to any scheme's controllers by :class:`MeasuredController` (the looped path); the
other draws are applied by the scheme's hooks (:mod:`sim_world.monte_carlo.hooks`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_ctrl.pose import planar
from formation_ctrl.schemes.contract import ControllerWrapper
from sim_world.monte_carlo.config import MCConfig


@dataclass
class Variants:
    """Per-run draws (leading axis = run index)."""

    seed: int
    position_offset: np.ndarray   # (N, n_f, 2) m, added to the initial x, y (leader axes)
    heading_offset: np.ndarray    # (N, n_f) rad
    acceleration_scale: np.ndarray  # (N,)
    steering_scale: np.ndarray      # (N,)
    delay: np.ndarray               # (N,) int steps
    yaw_rate_lag: np.ndarray        # (N,) s
    stiffness_scale: np.ndarray     # (N,)
    ids: np.ndarray = None          # (N,) global run indices (noise streams); default 0..N-1

    def __post_init__(self) -> None:
        if self.ids is None:
            self.ids = np.arange(len(self.delay))

    def subset(self, sel: np.ndarray) -> "Variants":
        """The variants of the runs ``sel`` (indices into this set), keeping their ids."""
        return Variants(self.seed, self.position_offset[sel], self.heading_offset[sel],
                        self.acceleration_scale[sel], self.steering_scale[sel], self.delay[sel],
                        self.yaw_rate_lag[sel], self.stiffness_scale[sel], self.ids[sel])

    @property
    def n(self) -> int:
        return len(self.delay)

    @staticmethod
    def concatenate(parts: "list[Variants]") -> "Variants":
        """The variants of consecutive chunks as one set (same seed)."""
        def cat(name: str) -> np.ndarray:
            return np.concatenate([getattr(v, name) for v in parts])
        return Variants(parts[0].seed, cat("position_offset"), cat("heading_offset"),
                        cat("acceleration_scale"), cat("steering_scale"), cat("delay"),
                        cat("yaw_rate_lag"), cat("stiffness_scale"), cat("ids"))

    @staticmethod
    def bytes_per_run(n_followers: int) -> int:
        """Bytes one run's draws take (every array, ids included)."""
        return 8 * (3 * n_followers + 6)

    def run(self, i: int) -> dict[str, Any]:
        """The draws of run i as plain Python values."""
        return {"position_offset": self.position_offset[i].tolist(),
                "heading_offset": self.heading_offset[i].tolist(),
                "acceleration_scale": float(self.acceleration_scale[i]),
                "steering_scale": float(self.steering_scale[i]), "delay": int(self.delay[i]),
                "yaw_rate_lag": float(self.yaw_rate_lag[i]),
                "stiffness_scale": float(self.stiffness_scale[i])}


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    u = rng.random()
    return lo if lo == hi else lo + (hi - lo) * u


def sample_variants(cfg: MCConfig, n_followers: int, runs: int | None = None,
                    first: int = 0) -> Variants:
    """Draw ``runs`` (default ``cfg.runs``) variants, those of runs ``first``,
    ``first + 1``, ...; run i from ``default_rng([seed, i])``.

    Every quantity is drawn for every run in a fixed order (even when its range is degenerate),
    so changing one distribution does not reshuffle the others.
    """
    n = cfg.runs if runs is None else runs
    pos = np.zeros((n, n_followers, 2))
    head = np.zeros((n, n_followers))
    acc, steer, lag, stiff = (np.ones(n), np.ones(n), np.zeros(n), np.ones(n))
    delay = np.zeros(n, dtype=int)
    for i in range(n):
        rng = np.random.default_rng([cfg.seed, first + i])
        zp = rng.standard_normal((n_followers, 2))
        zh = rng.standard_normal(n_followers)
        if cfg.position_std > 0:
            pos[i] = cfg.position_std * zp
        if cfg.heading_std > 0:
            head[i] = cfg.heading_std * zh
        acc[i] = _uniform(rng, cfg.acceleration_scale)
        steer[i] = _uniform(rng, cfg.steering_scale)
        lo, hi = cfg.delay_steps
        delay[i] = int(rng.integers(lo, hi + 1))
        lag[i] = _uniform(rng, cfg.yaw_rate_lag)
        stiff[i] = _uniform(rng, cfg.cornering_stiffness_scale)
    return Variants(cfg.seed, pos, head, acc, steer, delay, lag, stiff,
                    np.arange(first, first + n))


def noise_generator(seed: int, run: int) -> np.random.Generator:
    """The sensor-noise stream of a run (standard normals, layout (K, n_f, n_ref + 1, 3))."""
    return np.random.default_rng([seed, run, 1])


def noisy_poses(poses: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Poses ``(..., 7)`` with ``noise`` ``(..., 3)`` [dx, dy, dyaw] (m, m, rad) applied:
    position shifted in map x, y; attitude rotated by dyaw about map z (q <- q_z(dyaw) q)."""
    out = np.array(poses, dtype=float, copy=True)
    out[..., 0] += noise[..., 0]
    out[..., 1] += noise[..., 1]
    h = 0.5 * noise[..., 2]
    cz, sz = np.cos(h), np.sin(h)
    x, y, z, w = (poses[..., i] for i in range(3, 7))
    out[..., 3] = cz * x - sz * y
    out[..., 4] = cz * y + sz * x
    out[..., 5] = cz * z + sz * w
    out[..., 6] = cz * w - sz * z
    return out


class MeasuredController(ControllerWrapper):
    """Wraps a :class:`~formation_ctrl.schemes.contract.Controller`: noise and delay on the
    poses it sees (the protocol's other methods are the inner controller's).

    Args:
        inner: the controller; j: its follower index; noise: ``(K, n_f, n_ref + 1, 3)``
            scaled noise of the run (None: none); delay: steps (int);
        noisy_references: False leaves the reference poses exact (virtual references from a
            ``Setup.reference_source`` are computed and published, not sensed); the delay
            applies to them all the same.
    """

    def __init__(self, inner: Any, j: int, noise: np.ndarray | None, delay: int,
                 t_start: float, dt: float, noisy_references: bool = True) -> None:
        self.inner, self.j, self.noise, self.delay = inner, j, noise, int(delay)
        self.noisy_references = noisy_references
        self.t_start, self.dt = t_start, dt
        self._hist: list[tuple[np.ndarray, np.ndarray]] = []

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             **kw: Any) -> np.ndarray:
        refs = np.asarray(reference_poses, float).reshape(-1, 7)
        own = np.asarray(own_pose, float)
        if self.noise is not None:
            k = int(round((t - self.t_start) / self.dt))
            nz = self.noise[k, self.j]
            if self.noisy_references:
                refs = noisy_poses(refs, nz[:-1])
            own = noisy_poses(own, nz[-1])
        self._hist.append((refs, own))
        refs, own = self._hist[max(len(self._hist) - 1 - self.delay, 0)]
        if len(self._hist) > self.delay + 1:
            self._hist.pop(0)
        return self.inner.step(t, refs, own, **kw)


class BatchedMeasurement:
    """Sensor noise and delay for a batched runner: what the controllers of N runs x n_f
    followers see at step k (same draws and the same delay rule as :class:`MeasuredController`).

    Args:
        cfg: noise standard deviations; var: the runs' draws (``delay``, ``ids``);
        n_k: number of time steps; n_followers, n_observed: followers per run and poses each
        sees (its references then itself); chunk: steps of noise drawn at a time.
    """

    def __init__(self, cfg: MCConfig, var: Variants, n_k: int, n_followers: int,
                 n_observed: int, chunk: int = 100) -> None:
        self.n_k, self.shape, self.chunk = n_k, (n_followers, n_observed, 3), chunk
        self.noise_on = cfg.noise_position_std > 0 or cfg.noise_yaw_std > 0
        self.scale = np.array([cfg.noise_position_std, cfg.noise_position_std,
                               cfg.noise_yaw_std])
        self.gens = [noise_generator(cfg.seed, int(i)) for i in var.ids] if self.noise_on else []
        self.noise: np.ndarray | None = None
        self.delay = var.delay
        self.dmax = int(var.delay.max())
        self.hist = (np.empty((self.dmax + 1, var.n) + self.shape) if self.dmax > 0 else None)
        self.rows = np.arange(var.n)

    @staticmethod
    def bytes_per_run(cfg: MCConfig, n_k: int, n_followers: int, n_observed: int,
                      max_delay: int, chunk: int = 100) -> int:
        """Bytes of one run's share of the noise block (drawn and scaled: twice), its noise
        generator (about 1 kB) and the delay history; ``max_delay`` in steps."""
        block = n_followers * n_observed * 3 * 8
        noise_on = cfg.noise_position_std > 0 or cfg.noise_yaw_std > 0
        noise = (2 * min(chunk, n_k) * block + 1024) if noise_on else 0
        return noise + ((max_delay + 1) * block if max_delay > 0 else 0)

    def __call__(self, k: int, seen: np.ndarray) -> np.ndarray:
        """Measured planar poses ``(N, n_f, n_observed, 3)`` [x, y, psi] of step k from the true
        poses ``seen`` ``(N, n_f, n_observed, 7)`` (map)."""
        if self.noise_on:
            if k % self.chunk == 0:
                m = min(self.chunk, self.n_k - k)
                self.noise = np.stack([g.standard_normal((m,) + self.shape)
                                       for g in self.gens], 1) * self.scale
            meas = planar(noisy_poses(seen, self.noise[k % self.chunk]))
        else:
            meas = planar(seen)
        if self.hist is None:
            return meas
        self.hist[k % (self.dmax + 1)] = meas
        return self.hist[np.maximum(k - self.delay, 0) % (self.dmax + 1), self.rows]

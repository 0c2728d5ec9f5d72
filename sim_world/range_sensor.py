"""Simulated range sensor: each vehicle senses the relative positions of nearby vehicles (ROS-free).

Every follower gets the positions of the *other* world vehicles within ``radius`` (m, true
distance), expressed in its own **body frame** (x forward, y left, z up; m), each with additive
isotropic Gaussian noise (``noise_std`` m per axis) and dropped with probability ``dropout``.
Detections carry no identity (a real sensor does not label vehicles): each list is sorted by
measured range, nearest first. Virtual leaders are not vehicles and are never sensed.

Determinism: one ``numpy.random.Generator`` seeded with ``seed``; every call of
:meth:`RangeSensor.measure_dense` draws noise and dropout for *all* ordered pairs (fixed shape),
so the values do not depend on which followers are asked for. Worlds call the sensor once per
step and cache the result (so ``world.neighbors()`` is idempotent within a step).

Batched independent runs (Monte-Carlo): with ``block = g`` the vehicles ``[k g, (k + 1) g)`` form
independent worlds that do not see each other (cost O(n g) instead of O(n^2)).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotations ``(..., 3, 3)`` (body -> map) of unit quaternions ``(..., 4)`` [x, y, z, w]."""
    x, y, z, w = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


class RangeSensor:
    """Relative-position sensor of every vehicle (see the module docstring).

    Args:
        radius: sensing radius (m, > 0), applied to the true distance.
        noise_std: standard deviation of the additive Gaussian noise per body axis (m, >= 0).
        dropout: probability that a detection within range is lost, independently (in [0, 1]).
        seed: seed of the generator (int).
        block: optional size of independent vehicle groups (batched runs), see module docstring.
    """

    def __init__(self, radius: float, noise_std: float = 0.0, dropout: float = 0.0,
                 seed: int = 0, block: int | None = None) -> None:
        if not (np.isfinite(radius) and radius > 0.0):
            raise ValueError(f"sensing.radius: expected a finite number > 0 m, got {radius!r}")
        if not (np.isfinite(noise_std) and noise_std >= 0.0):
            raise ValueError(f"sensing.noise_std: expected a finite number >= 0 m, "
                             f"got {noise_std!r}")
        if not (0.0 <= dropout <= 1.0):
            raise ValueError(f"sensing.dropout: expected a probability in [0, 1], got {dropout!r}")
        if block is not None and block < 1:
            raise ValueError(f"sensing block: expected a group size >= 1, got {block!r}")
        self.radius, self.noise_std, self.dropout = float(radius), float(noise_std), float(dropout)
        self.seed, self.block = int(seed), block
        self.rng = np.random.default_rng(self.seed)

    def measure_dense(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detections of every vehicle in padded form.

        Args:
            poses: ``(n, 7)`` poses in map (n a multiple of ``block`` when set).

        Returns:
            ``(rel, valid)``: ``rel (n, K, 3)`` body-frame relative positions (m), sorted by
            measured range with invalid slots last (filled with NaN), and ``valid (n, K)``;
            K = g - 1 (g = block or n).
        """
        p = np.asarray(poses, float)
        n = len(p)
        g = self.block or n
        if n % g:
            raise ValueError(f"range sensor: {n} vehicles are not a multiple of block {g}")
        k = g - 1
        if k == 0:
            return np.zeros((n, 0, 3)), np.zeros((n, 0), bool)
        grp = p.reshape(n // g, g, 7)
        pos, rot = grp[..., 0:3], quat_to_matrix(grp[..., 3:7])             # (G,g,3), (G,g,3,3)
        others = (np.arange(g)[:, None] + 1 + np.arange(k)[None, :]) % g    # (g, k): j != i
        diff = pos[:, others] - pos[:, :, None, :]                          # (G, g, k, 3) map
        rel = np.einsum("Gixy,Gikx->Giky", rot, diff)                       # R_i^T diff
        in_range = np.linalg.norm(diff, axis=-1) <= self.radius
        noise = self.rng.standard_normal(rel.shape) * self.noise_std
        kept = self.rng.random(in_range.shape) >= self.dropout
        rel = rel + noise
        valid = in_range & kept
        rng_meas = np.where(valid, np.linalg.norm(rel, axis=-1), np.inf)
        order = np.argsort(rng_meas, axis=-1, kind="stable")
        rel = np.take_along_axis(rel, order[..., None], axis=-2)
        valid = np.take_along_axis(valid, order, axis=-1)
        rel = np.where(valid[..., None], rel, np.nan)
        return rel.reshape(n, k, 3), valid.reshape(n, k)

    def measure(self, poses: np.ndarray, follower_indices: Any) -> list[np.ndarray]:
        """Per follower (in the order of ``follower_indices``) an ``(m_i, 3)`` array of the
        body-frame relative positions (m) of the other vehicles it detects, nearest first."""
        rel, valid = self.measure_dense(poses)
        return [rel[i][valid[i]] for i in np.asarray(follower_indices, int)]


def sensor_from_config(cfg: Mapping[str, Any] | None, block: int | None = None
                       ) -> RangeSensor | None:
    """A :class:`RangeSensor` from a scenario ``sensing`` section (``radius`` (m), ``noise_std``
    (m), ``dropout``, ``seed``); None (no section) -> None (no sensor).

    Raises:
        ValueError: naming the offending ``sensing.*`` field.
    """
    if cfg is None:
        return None
    if not isinstance(cfg, Mapping):
        raise ValueError("'sensing': expected a mapping {radius, noise_std, dropout, seed}")
    unknown = sorted(set(cfg) - {"radius", "noise_std", "dropout", "seed"})
    if unknown:
        raise ValueError(f"'sensing': unknown field(s) {', '.join(unknown)}; "
                         "known: radius, noise_std, dropout, seed")
    vals = {}
    for key, default in (("radius", None), ("noise_std", 0.0), ("dropout", 0.0), ("seed", 0)):
        v = cfg.get(key, default)
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"'sensing.{key}': expected a number, got {v!r}")
        vals[key] = v
    if not float(vals["seed"]).is_integer():
        raise ValueError(f"'sensing.seed': expected an integer, got {vals['seed']!r}")
    return RangeSensor(float(vals["radius"]), float(vals["noise_std"]), float(vals["dropout"]),
                       int(vals["seed"]), block)

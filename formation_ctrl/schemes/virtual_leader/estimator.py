"""Derivative estimation of the virtual leaders from the pose stream (spec VIRTUAL_LEADER; the
follower's decision (a) in :mod:`formation_ctrl.schemes.virtual_leader.controller`)."""

from __future__ import annotations

import numpy as np


class PolyDerivativeEstimator:
    """Fixed-lag polynomial fit of the last ``window`` samples; value and two derivatives.

    Samples ``(t_j, x_j)`` with x ``(k,)``; least-squares polynomial of degree
    ``min(order, n - 1)`` in the true sample times, evaluated at the newest sample. With
    ``window = order + 1`` it interpolates (the newest value is returned exactly). Fit weights
    are cached per pattern of sample spacing, so a uniform stream costs one matrix product.
    """

    def __init__(self, order: int = 3, window: int = 4) -> None:
        if order < 0 or window < order + 1:
            raise ValueError("PolyDerivativeEstimator: need 0 <= order < window")
        self.order, self.window = order, window
        self._t: list[float] = []
        self._x: list[np.ndarray] = []
        self._cache: dict[tuple, np.ndarray] = {}

    def reset(self) -> None:
        """Forget all samples."""
        self._t.clear()
        self._x.clear()

    def push(self, t: float, x: np.ndarray) -> None:
        """Add a sample; a repeated or older time replaces nothing and is ignored."""
        if self._t and t <= self._t[-1]:
            return
        self._t.append(float(t))
        self._x.append(np.asarray(x, float).copy())
        if len(self._t) > self.window:
            del self._t[0], self._x[0]

    def estimate(self, ahead: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, x', x'')`` of the fit at ``ahead`` s after the newest sample (units/s, /s^2)."""
        n = len(self._t)
        if n == 0:
            raise ValueError("PolyDerivativeEstimator: no samples")
        t = np.asarray(self._t)
        scale = (t[-1] - t[0]) / (n - 1) if n > 1 else 1.0
        tau = (t - t[-1]) / scale
        tau0 = ahead / scale
        key = tuple(np.round(tau, 9)) + (round(tau0, 9),)
        w = self._cache.get(key)
        if w is None:
            deg = min(self.order, n - 1)
            coef = np.linalg.pinv(np.vander(tau, deg + 1, increasing=True))  # (deg+1, n)
            j = np.arange(deg + 1, dtype=float)
            rows = np.stack([tau0 ** j,
                             j * tau0 ** np.maximum(j - 1, 0) / scale,
                             j * (j - 1) * tau0 ** np.maximum(j - 2, 0) / scale ** 2])
            w = rows @ coef                                                   # (3, n)
            if len(self._cache) < 64:
                self._cache[key] = w
        return tuple(w @ np.asarray(self._x))  # type: ignore[return-value]

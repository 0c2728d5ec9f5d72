"""The control barrier function constraints of the safety filter and the QP that applies them
(closed form for one active constraint, Clarabel for several, an exact-penalty QP when the
limits make it infeasible; the formulas: :mod:`formation_ctrl.safety`). ROS-free.
"""

from __future__ import annotations

import time

import numpy as np

_TOL = 1e-9


def cbf_rows(p: np.ndarray, v: np.ndarray, psi: np.ndarray, u: np.ndarray, d_s: float,
             gamma: float, share: float = 0.5, neighbor_acceleration: float = 0.0
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constraint rows ``L mu >= b`` of the exponential CBF (module docstring), vectorized.

    Args:
        p, v: ``(N, T, 2)`` relative position ``p_i - p_j`` (m) and velocity ``v_i - v_j``
            (m/s), map frame.
        psi, u: ``(N,)`` own heading (rad) and forward speed (m/s).
        d_s: safety distance (m); gamma: CBF pole (1/s).

    Returns:
        ``(L (N, T, 2), b (N, T), h (N, T))`` with h = |p|^2 - d_s^2 (m^2).
    """
    tv = np.stack([np.cos(psi), np.sin(psi)], -1)[:, None, :]
    nv = np.stack([-np.sin(psi), np.cos(psi)], -1)[:, None, :]
    h = np.sum(p * p, -1) - d_s * d_s
    hd = 2.0 * np.sum(p * v, -1)
    req = -2.0 * np.sum(v * v, -1) - 2.0 * gamma * hd - gamma * gamma * h
    b = share * req + 2.0 * np.linalg.norm(p, axis=-1) * neighbor_acceleration
    L = 2.0 * np.stack([np.sum(p * tv, -1), u[:, None] * np.sum(p * nv, -1)], -1)
    return L, b, h


def single_constraint(mu_nom: np.ndarray, w: np.ndarray, L: np.ndarray, b: np.ndarray,
                      lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form minimiser of ``(mu - mu_nom)^T diag(w) (mu - mu_nom)`` subject to one
    constraint ``L mu >= b`` and the box ``lo <= mu <= hi``, vectorized over leading axes.

    ``mu_nom`` must lie in the box. If the constraint holds at mu_nom, mu_nom. Otherwise the
    optimum is on the line ``L mu = b``: the W-projection ``mu0`` if it is inside the box, else
    the point of the line's segment inside the box nearest to mu0 (along the line the cost is a
    convex quadratic with its minimum at mu0, since ``mu0 - mu_nom`` is W-orthogonal to it).

    Args:
        mu_nom, w, L, lo, hi: ``(..., 2)``; b: ``(...)``. lo/hi may be +-inf.

    Returns:
        ``(mu (..., 2), feasible (...))``; where infeasible mu is NaN.
    """
    winv = 1.0 / w
    gap = b - np.sum(L * mu_nom, -1)
    den = np.sum(L * L * winv, -1)
    degenerate = den <= 1e-300
    lam = np.where(gap > 0.0, gap / np.where(degenerate, 1.0, den), 0.0)
    mu0 = mu_nom + lam[..., None] * winv * L
    d = np.stack([-L[..., 1], L[..., 0]], -1)                          # along the line
    with np.errstate(divide="ignore", invalid="ignore"):
        s1, s2 = (lo - mu0) / d, (hi - mu0) / d
        s_lo = np.where(d == 0.0, -np.inf, np.minimum(s1, s2)).max(-1)
        s_hi = np.where(d == 0.0, np.inf, np.maximum(s1, s2)).min(-1)
    inside_fixed = np.all((d != 0.0) | ((mu0 >= lo) & (mu0 <= hi)), -1)
    s = np.clip(0.0, s_lo, s_hi)
    mu = mu0 + np.where(np.isfinite(s), s, 0.0)[..., None] * d
    feasible = (gap <= 0.0) | (~degenerate & inside_fixed & (s_lo <= s_hi + 1e-12))
    mu = np.where((gap <= 0.0)[..., None], mu_nom, mu)
    return np.where(feasible[..., None], mu, np.nan), feasible


class ClarabelQP:
    """The per-vehicle CBF-QP, solved by Clarabel (interior point).

    First the hard QP ``min (mu - mu_nom)^T W (mu - mu_nom)`` s.t. ``L_j mu >= b_j`` and the
    finite bounds of the box. If it is infeasible (the input limits cannot satisfy every
    constraint), the soft QP with one exact-penalty slack per constraint: cost ``+ penalty
    sum s_j`` (+ 1e-9 s^2), ``Lhat_j mu + s_j >= bhat_j``, ``s >= 0``, rows normalised to unit
    W^-1 norm (s in units of W-weighted acceleration): the least-violating command.
    """

    def __init__(self, penalty: float = 1e6) -> None:
        import clarabel  # noqa: F401  (fail early if the solver is missing)
        import scipy.sparse  # noqa: F401
        self.penalty = penalty
        self.solves = 0
        self.seconds = 0.0
        self.failures = 0
        self.infeasible = 0

    @staticmethod
    def _run(w_diag: np.ndarray, q: np.ndarray, rows: list[np.ndarray], rhs: list[float]
             ) -> tuple[str, np.ndarray]:
        import clarabel
        import scipy.sparse as sp
        nx = len(q)
        P = sp.diags(w_diag).tocsc()
        A = sp.csc_matrix(np.array(rows).reshape(-1, nx))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
        sol = clarabel.DefaultSolver(P, q, A, np.array(rhs, float),
                                     [clarabel.NonnegativeConeT(len(rhs))], settings).solve()
        return str(sol.status), np.array(sol.x)

    @staticmethod
    def _box_rows(nx: int, lo: np.ndarray, hi: np.ndarray) -> tuple[list, list]:
        rows, rhs = [], []
        for c in range(2):
            for sign, bound in ((1.0, hi[c]), (-1.0, -lo[c])):
                if np.isfinite(bound):
                    row = np.zeros(nx)
                    row[c] = sign
                    rows.append(row)
                    rhs.append(bound)
        return rows, rhs

    def solve(self, mu_nom: np.ndarray, w: np.ndarray, L: np.ndarray, b: np.ndarray,
              lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Minimiser ``(2,)`` of one vehicle: L ``(m, 2)``, b ``(m,)``, the rest ``(2,)``."""
        t0 = time.perf_counter()
        norm = np.sqrt(np.sum(L * L / w, -1))
        keep = norm > 1e-12
        Lh, bh = L[keep] / norm[keep, None], b[keep] / norm[keep]
        m = len(bh)
        rows = [np.concatenate([-Lh[j]]) for j in range(m)]          # -(L mu) <= -b
        box_rows, box_rhs = self._box_rows(2, lo, hi)
        status, x = self._run(w, -w * mu_nom, rows + box_rows, list(-bh) + box_rhs)
        if status not in ("Solved", "AlmostSolved"):
            self.infeasible += 1
            nx = 2 + m
            rows = []
            for j in range(m):                   # -(L mu) - s_j <= -b ;  -s_j <= 0
                row = np.zeros(nx)
                row[0:2], row[2 + j] = -Lh[j], -1.0
                rows.append(row)
            for j in range(m):
                row = np.zeros(nx)
                row[2 + j] = -1.0
                rows.append(row)
            box_rows, box_rhs = self._box_rows(nx, lo, hi)
            status, x = self._run(np.concatenate([w, np.full(m, 1e-9)]),
                                  np.concatenate([-w * mu_nom, np.full(m, self.penalty)]),
                                  rows + box_rows, list(-bh) + [0.0] * m + box_rhs)
        self.solves += 1
        self.seconds += time.perf_counter() - t0
        if status not in ("Solved", "AlmostSolved") or not np.all(np.isfinite(x[:2])):
            self.failures += 1
            return np.clip(mu_nom, lo, hi)
        return np.clip(x[:2], lo, hi)


def solve_filter(mu_nom: np.ndarray, w: np.ndarray, L: np.ndarray, b: np.ndarray,
                 use: np.ndarray, lo: np.ndarray, hi: np.ndarray, qp: ClarabelQP,
                 solver: str = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The CBF-QP of N vehicles: closed form where one active constraint suffices, else QP.

    Args:
        mu_nom, w, lo, hi: ``(N, 2)``; L ``(N, T, 2)``, b ``(N, T)``, use ``(N, T)`` (which
            rows exist); solver: ``auto`` or ``qp``.

    Returns:
        ``(mu (N, 2), active (N,), by_qp (N,))``.
    """
    mu_nom = np.clip(mu_nom, lo, hi)
    lhs = np.sum(L * mu_nom[:, None, :], -1)
    tol = _TOL * (1.0 + np.abs(b))
    viol = use & (lhs < b - tol)
    active = viol.any(-1)
    mu = mu_nom.copy()
    by_qp = np.zeros(len(mu), bool)
    if not active.any():
        return mu, active, by_qp
    idx = np.nonzero(active)[0]
    if solver == "auto":
        cand, feas = single_constraint(mu_nom[idx, None], w[idx, None], L[idx], b[idx],
                                       lo[idx, None], hi[idx, None])            # (n, T, 2)
        ok_all = np.all(~use[idx, None, :] | (
            np.einsum("nkc,njc->nkj", np.nan_to_num(cand), L[idx])
            >= b[idx, None, :] - _TOL * (1.0 + np.abs(b[idx, None, :]))), -1)
        good = viol[idx] & feas & ok_all                                        # (n, T)
        found = good.any(-1)
        pick = np.argmax(good, -1)
        mu[idx[found]] = cand[found, pick[found]]
        rest = idx[~found]
    else:
        rest = idx
    for i in rest:
        rows = use[i]
        mu[i] = qp.solve(mu_nom[i], w[i], L[i, rows], b[i, rows], lo[i], hi[i])
        by_qp[i] = True
    return mu, active, by_qp

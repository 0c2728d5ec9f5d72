"""Decentralized collision-avoidance safety filter (control barrier functions), ROS-free.

Each follower runs its own filter on its own range-sensor detections (relative positions of the
nearby vehicles in its body frame, see ``sim_world.range_sensor``) and its own pose; it never
uses another follower's topics. The filter minimally modifies the nominal formation command
``mu_nom = [a, r]`` (forward acceleration m/s^2, yaw rate rad/s) of the speed-state unicycle
(``x' = u cos psi``, ``y' = u sin psi``, ``psi' = r``, ``u' = a``).

Barrier (per detected neighbour j, inertial frame): ``p = p_i - p_j``, ``v = v_i - v_j``,

    h = |p|^2 - d_s^2,   h' = 2 p.v,   h'' = 2|v|^2 + 2 p.(acc_i - acc_j),
    acc_i = a t + u r n   (t = [cos psi, sin psi], n = S t: body x and y axes in map).

h has relative degree 2 in mu, so the filter uses the exponential (high-order) CBF with both
poles at ``-gamma``: ``h'' + 2 gamma h' + gamma^2 h >= 0``, which keeps h >= 0 (continuous time,
exact inputs) if it starts with ``h >= 0`` and ``h' + gamma h >= 0``.

Unknown neighbour motion (decisions):

* Neighbour *velocity*: estimated, not assumed. Detections are unlabelled, so each follower
  keeps tracks (:class:`NeighborTracker`): detections are moved to the map frame with its own
  pose, associated greedily to the predicted tracks (nearest first, gated), and filtered by a
  constant-velocity alpha-beta filter; the first velocity of a track is the difference of its
  first two detections. A track not seen for ``tracker.timeout`` is dropped (dropout gaps are
  bridged by prediction). A track seen once (no velocity yet) is treated as a stationary
  obstacle for that step. Bounding the velocity instead (|v_j| <= V) would make the filter
  active whenever ``gamma^2 h < 4 gamma |p| V``, i.e. everywhere in the hexagon for V = 10 m/s.
* Neighbour *acceleration*: the constraint is split reciprocally (Wang, Ames, Egerstedt 2017):
  with ``R = -2|v|^2 - 2 gamma h' - gamma^2 h`` vehicle i enforces
  ``2 p.acc_i >= share * R + 2 |p| neighbor_acceleration``. If every vehicle runs the filter
  with share = 1/2 the two halves add up to the full constraint, so no acceleration of the other
  vehicle is needed; ``neighbor_acceleration`` (m/s^2, default 0) is a bounded-disturbance
  margin for a neighbour that does not (fully) do its part, share = 1 makes a vehicle take all
  of the responsibility.

QP (per vehicle, variables mu = [a, r]):

    min (mu - mu_nom)^T W (mu - mu_nom),  W = diag(1, max(|u|, weight_speed)^2)
    s.t. L_j mu >= b_j (each neighbour j),  |a| <= a_max,  |r| <= r_max.

W measures the change of the inertial acceleration (the lateral acceleration is u r), so the
filter is the acceleration-space projection. The nominal is first clipped into the box.
Solution: closed form when a single constraint is active (projection onto the half-plane, or
onto the segment of its line inside the box; a single-constraint optimum that satisfies all
other constraints is the global optimum), otherwise the Clarabel interior-point solver on the QP;
if that is infeasible (input limits), the QP with one exact-penalty slack per neighbour
(``penalty`` per unit of normalised violation) gives the least-violating command.

Only the 2-D speed-state unicycle is supported. The input box is ``safety.max_acceleration``/
``safety.max_yaw_rate`` where > 0, else the nominal controller's ``limits.acceleration``/
``limits.yaw_rate`` where > 0, else unbounded.
"""

from __future__ import annotations

import math
import time
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from formation_ctrl.params import ParameterError, ParamSpec, validate_params

SAFETY_PARAMETERS: list[ParamSpec] = [
    ParamSpec("safety.enabled", False, "collision-avoidance safety filter (CBF-QP) on/off; needs "
              "the neighbours' relative positions (range sensor)", runtime=True),
    ParamSpec("safety.distance", 2.5, "d_s: minimum allowed distance to any detected vehicle (m): "
              "2 m plus a 0.5 m margin for noise and sampling", min=0.0, max=1e3, runtime=True),
    ParamSpec("safety.gamma", 4.0, "pole of the exponential CBF h'' + 2 g h' + g^2 h >= 0 (1/s); "
              "larger: acts later and harder", min=1e-3, max=1e3, runtime=True),
    ParamSpec("safety.share", 0.5, "share of each pairwise constraint this vehicle enforces "
              "(0.5: reciprocal, every vehicle filters; 1: all of it)", min=1e-3, max=1.0, runtime=True),
    ParamSpec("safety.neighbor_acceleration", 0.0, "bound on the neighbours' acceleration not "
              "covered by their own share (m/s^2): robust margin 2|p| * value", min=0.0, max=1e4,
              runtime=True),
    ParamSpec("safety.max_acceleration", 0.0, "|a| limit of the filtered command (m/s^2); 0: "
              "limits.acceleration of the nominal controller (0 there too: none)", min=0.0,
              max=1e6, runtime=True),
    ParamSpec("safety.max_yaw_rate", 0.0, "|r| limit of the filtered command (rad/s); 0: "
              "limits.yaw_rate of the nominal controller (0 there too: none)", min=0.0, max=1e6,
              runtime=True),
    ParamSpec("safety.weight_speed", 1.0, "QP metric W = diag(1, max(|u|, this)^2) (m/s): the "
              "yaw-rate change is weighted as lateral acceleration", min=1e-3, max=1e3, runtime=True),
    ParamSpec("safety.penalty", 1e6, "exact-penalty weight of a constraint violation (when the "
              "limits make the QP infeasible)", min=1.0, max=1e12, runtime=True),
    ParamSpec("safety.solver", "auto", "auto: closed form for one active constraint, Clarabel QP "
              "for several; qp: always Clarabel", choices=("auto", "qp"), runtime=True),
    ParamSpec("safety.tracker.alpha", 0.5, "alpha-beta neighbour tracker: position gain",
              min=1e-3, max=1.0, runtime=True),
    ParamSpec("safety.tracker.beta", 0.15, "alpha-beta neighbour tracker: velocity gain",
              min=1e-4, max=2.0, runtime=True),
    ParamSpec("safety.tracker.gate", 1.0, "association gate around a predicted track (m)",
              min=1e-3, max=1e3, runtime=True),
    ParamSpec("safety.tracker.max_speed", 20.0, "speed assumed for the gate of a track without "
              "velocity (m/s)", min=0.0, max=1e3, runtime=True),
    ParamSpec("safety.tracker.timeout", 0.3, "a track not detected for this long is dropped (s)",
              min=0.0, max=1e3, runtime=True),
]
SAFETY_NAMES = frozenset(s.name for s in SAFETY_PARAMETERS)
_TOL = 1e-9


def safety_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """The validated ``safety.*`` subset of a flat parameter dict (defaults filled in)."""
    return validate_params(SAFETY_PARAMETERS, {k: v for k, v in params.items()
                                               if k in SAFETY_NAMES})


# --------------------------------------------------------------------------------------------
# Neighbour tracking
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# CBF constraints and the QP
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# The filter and the controller wrapper
# --------------------------------------------------------------------------------------------

def _box(sp_: Mapping[str, Any], nominal: Mapping[str, Any]) -> tuple[float, float]:
    def pick(own: float, nom: float) -> float:
        return own if own > 0.0 else (nom if nom > 0.0 else math.inf)
    return (pick(sp_["safety.max_acceleration"], float(nominal.get("limits.acceleration", 0.0))),
            pick(sp_["safety.max_yaw_rate"], float(nominal.get("limits.yaw_rate", 0.0))))


class SafetyFilter:
    """CBF safety filter of N speed-state unicycles (module docstring), explicit state.

    Args:
        n: number of vehicles; params: ``safety.*`` values (validated); limits: ``(a_max,
            r_max)`` (inf = none).
    """

    def __init__(self, n: int, params: Mapping[str, Any], limits: tuple[float, float]) -> None:
        self.n = n
        self.p = dict(params)
        self.limits = limits
        self.tracker = self._tracker()
        self.qp = ClarabelQP(self.p["safety.penalty"])
        self.seconds = 0.0
        self.steps = 0

    def _tracker(self) -> NeighborTracker:
        p = self.p
        return NeighborTracker(self.n, p["safety.tracker.alpha"], p["safety.tracker.beta"],
                               p["safety.tracker.gate"], p["safety.tracker.max_speed"],
                               p["safety.tracker.timeout"])

    def set_params(self, params: Mapping[str, Any], limits: tuple[float, float]) -> None:
        """Apply new validated ``safety.*`` values (the tracks are kept)."""
        self.p = dict(params)
        self.limits = limits
        tr = self.tracker
        tr.alpha, tr.beta = self.p["safety.tracker.alpha"], self.p["safety.tracker.beta"]
        tr.gate, tr.max_speed = self.p["safety.tracker.gate"], self.p["safety.tracker.max_speed"]
        tr.timeout = self.p["safety.tracker.timeout"]
        self.qp.penalty = self.p["safety.penalty"]

    def filter(self, t: float, pos: np.ndarray, psi: np.ndarray, u: np.ndarray,
               mu_nom: np.ndarray, rel: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
        """Filtered inputs of N vehicles at time t (s).

        Args:
            pos: ``(N, 2)`` own positions (m, map); psi, u: ``(N,)`` heading (rad), speed (m/s).
            mu_nom: ``(N, 2)`` nominal [a (m/s^2), r (rad/s)].
            rel, valid: ``(N, K, 3)`` body-frame detections (m) and ``(N, K)`` validity.

        Returns:
            dict ``mu (N, 2)``, ``active (N,)``, ``correction (N,)`` (|mu - mu_nom|, command
            units), ``by_qp (N,)``, ``min_h (N,)`` (smallest barrier value, m^2; inf if none).
        """
        t0 = time.perf_counter()
        p = self.p
        c, s = np.cos(psi), np.sin(psi)
        rel2 = np.nan_to_num(rel[..., 0:2])
        z = pos[:, None, :] + np.stack([c[:, None] * rel2[..., 0] - s[:, None] * rel2[..., 1],
                                        s[:, None] * rel2[..., 0] + c[:, None] * rel2[..., 1]],
                                       -1)
        self.tracker.update(float(t), z, valid)
        tr = self.tracker
        own_v = u[:, None] * np.stack([c, s], -1)
        dp = pos[:, None, :] - tr.pos
        dv = own_v[:, None, :] - np.where(tr.has_vel[..., None], tr.vel, 0.0)
        L, b, h = cbf_rows(dp, dv, psi, u, p["safety.distance"], p["safety.gamma"],
                           p["safety.share"], p["safety.neighbor_acceleration"])
        use = tr.alive
        a_max, r_max = self.limits
        lo = np.tile([-a_max, -r_max], (self.n, 1))
        w = np.stack([np.ones(self.n), np.maximum(np.abs(u), p["safety.weight_speed"]) ** 2], -1)
        mu, active, by_qp = solve_filter(mu_nom, w, L, b, use, lo, -lo, self.qp,
                                         p["safety.solver"])
        self.seconds += time.perf_counter() - t0
        self.steps += 1
        return {"mu": mu, "active": active, "correction": np.linalg.norm(mu - mu_nom, axis=-1),
                "by_qp": by_qp, "min_h": np.where(use, h, np.inf).min(-1, initial=np.inf)}


def _planar_pose(own: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = own[:, 3:7]
    psi = np.arctan2(2.0 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]),
                     1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2))
    return own[:, 0:2], psi


def _dense(neighbors: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Neighbours as ``(rel (n, K, 3), valid (n, K))`` from an ``(m, 3)`` array (n = 1), a list
    of n such arrays, or an already dense pair; None: no detections."""
    if neighbors is None:
        return np.zeros((n, 0, 3)), np.zeros((n, 0), bool)
    if isinstance(neighbors, tuple):
        rel, valid = neighbors
        return np.asarray(rel, float), np.asarray(valid, bool)
    if isinstance(neighbors, np.ndarray) and n == 1 and neighbors.ndim == 2:
        neighbors = [neighbors]
    arrs = [np.asarray(a, float).reshape(-1, np.asarray(a).shape[-1] if np.size(a) else 3)
            for a in neighbors]
    if len(arrs) != n:
        raise ValueError(f"neighbors: expected {n} arrays, got {len(arrs)}")
    k = max((len(a) for a in arrs), default=0)
    rel = np.full((n, k, 3), np.nan)
    valid = np.zeros((n, k), bool)
    for i, a in enumerate(arrs):
        m = len(a)
        rel[i, :m, :a.shape[1]] = a
        if a.shape[1] == 2:
            rel[i, :m, 2] = 0.0
        valid[i, :m] = np.all(np.isfinite(a), -1)
    return rel, valid


class SpeedStateController(Protocol):
    """What the filter needs of the controller it wraps (one vehicle or a batch of ``n``): its
    dead-reckoned speed ``u`` ``(n,)`` (m/s), its step ``dt`` (s), its dimension ``dim`` (2 or
    3), ``single`` (one vehicle: arrays without the batch axis), and ``override_command(a, r,
    mask)`` to follow the command actually applied; besides the Controller / BatchController
    methods. The two-virtual-leader controller is one."""

    u: np.ndarray
    dt: float
    dim: int
    n: int
    single: bool

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             **inputs: Any) -> np.ndarray: ...

    def override_command(self, a: np.ndarray, r: np.ndarray,
                         mask: np.ndarray | None = None) -> None: ...


class SafeController:
    """A speed-state unicycle controller (or a batch) followed by the CBF safety filter.

    Implements the Controller (and, wrapping a batch, the BatchController) protocol: ``step(t,
    reference_poses, own_pose, neighbors=...)`` where neighbors is the ``(m, 3)`` array of this
    follower's detections (body frame, m) or, for a batch of N, a list of N such arrays or a
    dense ``(rel (N, K, 3), valid (N, K))`` pair; the scheme declares the input
    (``InputNeeds(neighbors=True)`` when ``safety.enabled``). The inner controller is a
    :class:`SpeedStateController`.

    Status: the inner status with the applied command in ``commanded_*`` and ``safety_active``,
    ``safety_correction`` (``|[da, dr]|``, m/s^2 and rad/s). ``safety.*`` parameters can change
    at runtime (``safety.enabled`` false: the nominal command passes through unchanged).

    Raises:
        ParameterError: invalid ``safety.*`` values, or an inner controller that is not 2-D.
    """

    def __init__(self, inner: SpeedStateController, params: Mapping[str, Any]) -> None:
        if inner.dim != 2:
            raise ParameterError("parameter 'safety.enabled': the safety filter supports the 2-D "
                                 "unicycle model only")
        self.inner = inner
        self.n = int(inner.n)
        self.single = bool(inner.single)
        self.sp = safety_params(params)
        self._nominal = dict(params)
        self.filter = SafetyFilter(self.n, self.sp, _box(self.sp, self._nominal))
        self._last: dict[str, np.ndarray] = {}

    # -- protocol -----------------------------------------------------------------------------
    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             neighbors: Any = None, **kw: Any) -> np.ndarray:
        """Nominal command of the inner controller, filtered (see the class docstring)."""
        own = np.atleast_2d(np.asarray(own_pose, float))
        u0 = np.array(self.inner.u, float).reshape(-1)
        cmd = np.array(self.inner.step(t, reference_poses, own_pose, **kw), float)
        cmd2 = np.atleast_2d(cmd).copy()
        n = self.n
        zero = np.zeros(n)
        self._last = {"active": np.zeros(n, bool), "correction": zero, "by_qp": np.zeros(n, bool)}
        if not self.sp["safety.enabled"]:
            return cmd
        dt = float(self.inner.dt)
        mu_nom = np.stack([(cmd2[:, 0] - u0) / dt, cmd2[:, 5]], -1)
        ok = np.all(np.isfinite(own), -1) & np.all(np.isfinite(mu_nom), -1)
        if not ok.all():            # rejected input: keep the hold command, no filtering
            return cmd
        pos, psi = _planar_pose(own)
        rel, valid = _dense(neighbors, n)
        out = self.filter.filter(float(t), pos, psi, u0, mu_nom, rel, valid)
        mu = out["mu"]
        self._last = out
        changed = np.any(mu != mu_nom, -1)      # CBF correction or the filter's input box
        if not changed.any():
            return cmd
        cmd2[changed, 0] = u0[changed] + mu[changed, 0] * dt
        cmd2[changed, 5] = mu[changed, 1]
        self.inner.override_command(mu[:, 0], mu[:, 1], changed)
        return cmd2[0] if self.single else cmd2

    def _safety_fields(self, i: int) -> dict[str, Any]:
        last = self._last
        if not last:
            return {"safety_active": False, "safety_correction": 0.0}
        return {"safety_active": bool(last["active"][i]),
                "safety_correction": float(last["correction"][i])}

    def status(self) -> dict[str, Any]:
        """FollowerStatus fields of the (first) vehicle, with safety_active/safety_correction."""
        return dict(self.inner.status(), **self._safety_fields(0))

    def statuses(self) -> list[dict[str, Any]]:
        """FollowerStatus fields of every vehicle of a batch."""
        return [dict(st, **self._safety_fields(i)) for i, st in enumerate(self.inner.statuses())]

    def status_arrays(self) -> dict[str, np.ndarray]:
        """Vectorized status (``status.*`` ``(N, ...)``) for the offline batched path."""
        out = dict(self.inner.status_arrays())
        last = self._last or {"active": np.zeros(self.n, bool), "correction": np.zeros(self.n)}
        out["status.safety_active"] = np.array(last["active"], bool)
        out["status.safety_correction"] = np.array(last["correction"], float)
        return out

    # -- parameters ---------------------------------------------------------------------------
    @property
    def params(self) -> dict[str, Any] | list[dict[str, Any]]:
        """Current parameters (the inner ones with the current ``safety.*`` values)."""
        inner = self.inner.params
        if isinstance(inner, list):
            return [dict(p, **self.sp) for p in inner]
        return dict(inner, **self.sp)

    def update_params(self, changed: Mapping[str, Any], **kw: Any) -> None:
        """Runtime change of ``safety.*`` and/or inner parameters; all validated first, nothing
        changes on any error.

        Raises:
            ParameterError: unknown, non-runtime or invalid parameter.
        """
        mine = {k: v for k, v in changed.items() if k in SAFETY_NAMES}
        rest = {k: v for k, v in changed.items() if k not in SAFETY_NAMES}
        new_sp = validate_params(SAFETY_PARAMETERS, dict(self.sp, **mine))
        if rest:
            self.inner.update_params(rest, **kw)
        self._nominal.update(rest)
        self.sp = new_sp
        self.filter.set_params(new_sp, _box(new_sp, self._nominal))

    def learned_state(self, index: int = 0) -> dict[str, np.ndarray]:
        """The inner controller's learned state (the filter learns nothing)."""
        return self.inner.learned_state(index)

    def restore_learned_state(self, state: Mapping[str, np.ndarray], index: int = 0) -> None:
        """Restore the inner controller's learned state."""
        self.inner.restore_learned_state(state, index)

    # -- diagnostics --------------------------------------------------------------------------
    def activity(self) -> tuple[np.ndarray, np.ndarray]:
        """``(safety_active (N,), safety_correction (N,))`` of the last step."""
        last = self._last or {"active": np.zeros(self.n, bool), "correction": np.zeros(self.n)}
        return np.array(last["active"], bool), np.array(last["correction"], float)

    def timing(self) -> dict[str, float]:
        """Filter wall time per step (s), QP solves and their mean time (s)."""
        f = self.filter
        return {"filter_s_per_step": f.seconds / max(f.steps, 1), "qp_solves": f.qp.solves,
                "qp_s_per_solve": f.qp.seconds / max(f.qp.solves, 1),
                "qp_failures": f.qp.failures}


def wrap_safety(inner: Any, params: Mapping[str, Any] | Sequence[Mapping[str, Any]]) -> Any:
    """``SafeController(inner, params)`` if ``safety.enabled`` is present and true, else inner.

    For a batch (a list of parameter dicts) the ``safety.*`` values must be equal for all.

    Raises:
        ParameterError: differing ``safety.*`` values in a batch, or invalid ones.
    """
    plist = [params] if isinstance(params, Mapping) else list(params)
    if not plist or not plist[0].get("safety.enabled", False):
        return inner
    first = safety_params(plist[0])
    for p in plist[1:]:
        if safety_params(p) != first:
            raise ParameterError("parameters 'safety.*': must be equal for a batch")
    return SafeController(inner, plist[0])

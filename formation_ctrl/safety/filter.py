"""The safety filter of a follower and the controller wrapper: :class:`SafetyFilter` (tracks,
constraints, QP per step), :class:`SafeController` (a speed-state controller followed by the
filter) and :func:`wrap_safety`; the ``safety.*`` parameters (:data:`SAFETY_PARAMETERS`). The
decisions: :mod:`formation_ctrl.safety`. ROS-free.
"""

from __future__ import annotations

import math
import time
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from formation_ctrl.params import ParameterError, ParamSpec, validate_params
from formation_ctrl.safety.qp import ClarabelQP, cbf_rows, solve_filter
from formation_ctrl.safety.tracker import NeighborTracker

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

    def update_params(self, changed: Mapping[str, Any], index: int = 0) -> None: ...

    def learned_state(self, index: int = 0) -> dict[str, np.ndarray]: ...

    def restore_learned_state(self, state: Mapping[str, np.ndarray], index: int = 0) -> None: ...

    def resync(self, index: int = 0) -> None: ...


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

    def update_params(self, changed: Mapping[str, Any], index: int = 0) -> None:
        """Runtime change of ``safety.*`` and/or inner parameters (of vehicle ``index`` of a
        batch; the ``safety.*`` ones are the filter's, for every vehicle); all validated first,
        nothing changes on any error.

        Raises:
            ParameterError: unknown, non-runtime or invalid parameter.
        """
        mine = {k: v for k, v in changed.items() if k in SAFETY_NAMES}
        rest = {k: v for k, v in changed.items() if k not in SAFETY_NAMES}
        new_sp = validate_params(SAFETY_PARAMETERS, dict(self.sp, **mine))
        if rest:
            self.inner.update_params(rest, index)
        self._nominal.update(rest)
        self.sp = new_sp
        self.filter.set_params(new_sp, _box(new_sp, self._nominal))

    def learned_state(self, index: int = 0) -> dict[str, np.ndarray]:
        """The inner controller's learned state (the filter learns nothing)."""
        return self.inner.learned_state(index)

    def restore_learned_state(self, state: Mapping[str, np.ndarray], index: int = 0) -> None:
        """Restore the inner controller's learned state."""
        self.inner.restore_learned_state(state, index)

    def resync(self, index: int = 0) -> None:
        """The inner controller's resync (the filter keeps no state that assumes commands act)."""
        self.inner.resync(index)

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

"""Offline (ROS-free) simulation of a scenario :class:`~sim_world.scheme.Setup`.

The reference loop is exactly the lockstep DDS order: at step k, ``poses = world.poses()``,
every controller steps on (t_k, reference poses, own pose) in follower order, then
``world.step(commands)``. Step k = n_steps is recorded too (poses and the command that would be
applied), so series cover t_start ... t_start + n_steps dt inclusive.

Controllers with ``needs_neighbors = True`` (the collision-avoidance filter,
:mod:`formation_ctrl.safety`) get the keyword ``neighbors = world.neighbors()[j]``: the ``(m, 3)``
body-frame relative positions follower j's range sensor reports at step k (over DDS the world
publishes the same on ``/<f>/neighbors``).

Comparison baselines that need ground truth (a controller with ``needs_leader_twist = True``,
e.g. nn_adaptive's ``true_delta``) get the first reference vehicle's true body twist as the
keyword ``leader_twist``; normal controllers never see it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_ctrl.pose import planar
from sim_world.scheme import Setup


_NUM = (bool, int, float, np.floating, np.integer, np.bool_)


def _schema(value: Any, path: tuple = ()) -> list[tuple]:
    """Paths (key tuples) of the numeric leaves / numeric lists of a status dict."""
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _schema(v, path + (k,))]
    if isinstance(value, _NUM):
        return [path]
    if isinstance(value, (list, tuple, np.ndarray)) and all(isinstance(v, _NUM) for v in value):
        return [path]
    return []


def _stack_status(rows: list[list[dict[str, Any]]]) -> dict[str, np.ndarray]:
    """``status.<field>[.<sub>]`` arrays ``(K, n_followers, ...)`` of the numeric status fields
    (schema of the first status; fields missing or ragged later are left out)."""
    out = {}
    for path in _schema(rows[0][0]):
        try:
            if len(path) == 1:
                key = path[0]
                data = [[st[key] for st in row] for row in rows]
            else:
                data = []
                for row in rows:
                    vals = []
                    for st in row:
                        v = st
                        for key in path:
                            v = v[key]
                        vals.append(v)
                    data.append(vals)
            out["status." + ".".join(path)] = np.array(data)
        except (KeyError, TypeError, ValueError):
            continue
    return out


def run_offline(setup: Setup, fast: bool = False) -> dict[str, Any]:
    """Run a setup and return numpy time series.

    With ``fast=True`` and a scheme that offers ``setup.extra["make_batch_controller"]`` (one
    object stepping all followers at once: ``step(t, refs (n_ref, 7), own (n_f, 7)[,
    leader_twist]) -> (n_f, 6)`` and ``status_arrays() -> {"status.*": (n_f, ...)}``), the
    followers are stepped together (same numbers, ~3x faster); otherwise the reference loop.

    Returns:
        dict with ``t`` ``(K,)`` (s), ``poses`` ``(K, n_vehicles, 7)``, ``planar``
        ``(K, n_vehicles, 3)`` [x, y, psi], ``twists`` ``(K, n_vehicles, 6)`` (true body
        twists), ``commands`` ``(K, n_followers, 6)``, ``reference_poses`` ``(K, n_ref, 7)``,
        ``leader_velocity`` ``(K, 3)`` [u, v, r] of the first reference when it is a world
        vehicle (else NaN), ``status.*`` ``(K, n_followers, ...)`` and the name lists
        ``vehicle_names``, ``follower_names``, ``reference_names``. K = n_steps + 1.
    """
    if fast and "make_batch_controller" in setup.extra:
        return _run_batched(setup)
    world = setup.make_world()
    names = list(setup.world_vehicles)
    fidx = [names.index(n) for n in setup.follower_names]
    src = setup.reference_source
    ridx = [names.index(n) for n in setup.reference_names] if src is None else []
    ctrls = [setup.make_controller(n) for n in setup.follower_names]
    truth = [bool(getattr(c, "needs_leader_twist", False)) for c in ctrls]
    sensing = [bool(getattr(c, "needs_neighbors", False)) for c in ctrls]
    n_k, nv, nf = setup.n_steps + 1, len(names), len(fidx)
    t = np.empty(n_k)
    poses = np.empty((n_k, nv, 7))
    twists = np.empty((n_k, nv, 6))
    cmds = np.zeros((n_k, nf, 6))
    n_ref = len(setup.reference_names)
    refs_log = np.empty((n_k, n_ref, 7))
    rows: list[list[dict[str, Any]]] = []
    for k in range(n_k):
        tk = setup.time(k)
        p = world.poses()
        tw = world.twists()
        refs = p[ridx] if src is None else np.asarray(src.poses(tk), dtype=float)
        row = []
        nbrs = world.neighbors() if any(sensing) else None
        for j, c in enumerate(ctrls):
            kw: dict[str, Any] = {"neighbors": nbrs[j]} if sensing[j] else {}
            if truth[j] and ridx:
                kw["leader_twist"] = tw[ridx[0]]
            cmds[k, j] = c.step(tk, refs, p[fidx[j]], **kw)
            row.append(c.status())
        rows.append(row)
        t[k], poses[k], twists[k], refs_log[k] = tk, p, tw, refs
        if k < setup.n_steps:
            world.step(cmds[k])
    out = _series(setup, t, poses, twists, cmds, refs_log, ridx)
    out.update(_stack_status(rows))
    return out


def _series(setup: Setup, t: np.ndarray, poses: np.ndarray, twists: np.ndarray,
            cmds: np.ndarray, refs_log: np.ndarray, ridx: list[int]) -> dict[str, Any]:
    names = list(setup.world_vehicles)
    out: dict[str, Any] = {
        "t": t, "poses": poses, "planar": planar(poses), "twists": twists, "commands": cmds,
        "reference_poses": refs_log,
        "vehicle_names": names, "follower_names": list(setup.follower_names),
        "reference_names": list(setup.reference_names),
    }
    if ridx:
        out["leader_velocity"] = twists[:, ridx[0]][:, [0, 1, 5]]
    else:
        out["leader_velocity"] = np.full((len(t), 3), np.nan)
    return out


def _run_batched(setup: Setup) -> dict[str, Any]:
    """Fast path: one batch controller for all followers (same loop order otherwise)."""
    world = setup.make_world()
    names = list(setup.world_vehicles)
    fidx = [names.index(n) for n in setup.follower_names]
    src = setup.reference_source
    ridx = [names.index(n) for n in setup.reference_names] if src is None else []
    ctrl = setup.extra["make_batch_controller"]()
    truth = bool(getattr(ctrl, "needs_leader_twist", False)) and bool(ridx)
    sensing = bool(getattr(ctrl, "needs_neighbors", False))
    n_k, nv, nf = setup.n_steps + 1, len(names), len(fidx)
    t = np.empty(n_k)
    poses = np.empty((n_k, nv, 7))
    twists = np.empty((n_k, nv, 6))
    cmds = np.zeros((n_k, nf, 6))
    refs_log = np.empty((n_k, len(setup.reference_names), 7))
    status: dict[str, list] = {}
    for k in range(n_k):
        tk = setup.time(k)
        p = world.poses()
        tw = world.twists()
        refs = p[ridx] if src is None else np.asarray(src.poses(tk), dtype=float)
        kw: dict[str, Any] = {"neighbors": world.neighbors()} if sensing else {}
        if truth:
            kw["leader_twist"] = tw[ridx[0]]
        cmds[k] = ctrl.step(tk, refs, p[fidx], **kw)
        for key, val in ctrl.status_arrays().items():
            status.setdefault(key, []).append(val)
        t[k], poses[k], twists[k], refs_log[k] = tk, p, tw, refs
        if k < setup.n_steps:
            world.step(cmds[k])
    out = _series(setup, t, poses, twists, cmds, refs_log, ridx)
    out.update({key: np.array(vals) for key, vals in status.items()})
    return out

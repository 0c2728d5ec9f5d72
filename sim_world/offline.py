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


def _layout(setup: Setup) -> tuple[list[str], list[int], Any, list[int]]:
    """(world vehicle names, follower rows, reference source or None, reference rows)."""
    names = list(setup.world_vehicles)
    fidx = [names.index(n) for n in setup.follower_names]
    src = setup.reference_source
    ridx = [names.index(n) for n in setup.reference_names] if src is None else []
    return names, fidx, src, ridx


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
    names, fidx, src, ridx = _layout(setup)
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
    names, fidx, src, ridx = _layout(setup)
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



def run_over_link(setup: Setup, down_steps: int, up_steps: int, loss: float = 0.0,
                  seed: int = 0, compensate: bool = True, own_over_link: bool = True,
                  max_prediction: float = 0.5) -> dict[str, Any]:
    """Offline run with every follower behind its own delayed, lossy link (reference loop).

    Step-exact, deterministic model of what the network-namespace runs do over DDS
    (:mod:`support.netns`): the poses of world step k reach a follower at step
    ``k + down_steps``, a command sent at step k reaches the world at ``k + up_steps`` (the world
    then holds it, like the real-time world), and each message (the follower's own pose, each of
    its reference poses, its command) is lost with probability ``loss``. A follower steps when its
    own pose arrives. ``own_over_link=False``: only the reference poses cross the link (a vehicle
    that localises itself on board and drives its own actuators).

    The follower does what :class:`~formation_ctrl.nodes.follower_node.FollowerNode` does in
    real time: it extrapolates the references (:class:`~formation_ctrl.prediction.
    ReferencePredictor`) and, with ``compensate`` (delay compensation, the node's default), also
    predicts its own pose (:class:`~formation_ctrl.prediction.OwnMotionPredictor`), both to the
    step its command will act on; without, the references go to its own pose's stamp only.

    Returns the series of :func:`run_offline` (``status.*`` from each follower's newest step).
    """
    from formation_ctrl.prediction import OwnMotionPredictor, ReferencePredictor

    rng = np.random.default_rng(seed)
    world = setup.make_world()
    names, fidx, src, ridx = _layout(setup)
    ctrls = [setup.make_controller(n) for n in setup.follower_names]
    n_k, nv, nf, n_ref = setup.n_steps + 1, len(names), len(fidx), len(setup.reference_names)
    up = up_steps if own_over_link else 0
    dt_ns = round(setup.dt * 1e9)
    ref_pred = [[ReferencePredictor(max_prediction) for _ in range(n_ref)] for _ in range(nf)]
    own_pred = [OwnMotionPredictor(setup.dt) for _ in range(nf)]
    t, poses = np.empty(n_k), np.empty((n_k, nv, 7))
    twists, cmds = np.empty((n_k, nv, 6)), np.zeros((n_k, nf, 6))
    refs_log = np.empty((n_k, n_ref, 7))
    in_flight: dict[int, list[tuple[int, np.ndarray]]] = {}    # arrival step -> (follower, cmd)
    applied = np.zeros((nf, 6))
    status: list[dict[str, Any] | None] = [None] * nf
    rows: list[list[dict[str, Any] | None]] = []
    for k in range(n_k):
        p, tw = world.poses(), world.twists()
        refs = p[ridx] if src is None else np.asarray(src.poses(setup.time(k)), dtype=float)
        t[k], poses[k], twists[k], refs_log[k] = setup.time(k), p, tw, refs
        s = k - down_steps                                       # step of the poses arriving now
        for j, c in enumerate(ctrls):
            if s >= 0:
                for r in range(n_ref):
                    if rng.random() >= loss:
                        ref_pred[j][r].add(s * dt_ns, refs_log[s, r])
            s_own = s if own_over_link else k
            if s_own < 0 or (own_over_link and rng.random() < loss) or any(
                    not rp.samples for rp in ref_pred[j]):
                continue                                         # own pose lost: no step
            target = k + up if compensate else s_own
            own = own_pred[j].predict(poses[s_own, fidx[j]], s_own, target)
            ref = np.stack([rp.predict(target * dt_ns) for rp in ref_pred[j]])
            cmd = c.step(setup.time(target), ref, own)
            status[j] = c.status()
            own_pred[j].record(k + up, cmd)
            if not own_over_link or rng.random() >= loss:
                in_flight.setdefault(k + up, []).append((j, cmd))
        for j, cmd in in_flight.pop(k, []):
            applied[j] = cmd
        cmds[k] = applied
        rows.append(list(status))
        if k < setup.n_steps:
            world.step(applied)
    out = _series(setup, t, poses, twists, cmds, refs_log, ridx)
    first = next((i for i, row in enumerate(rows) if all(st is not None for st in row)), None)
    if first is not None:             # before every follower stepped: its first status, repeated
        out.update(_stack_status([[st if st is not None else rows[first][j]
                                   for j, st in enumerate(row)] for row in rows]))
    return out

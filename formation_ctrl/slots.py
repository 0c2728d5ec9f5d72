"""The slot of a follower for every kind of formation specification (ROS-free): the one formation
geometry of the controllers, the evaluation and the markers.

A follower's specification (``msg_defs/FormationSpec``) has a kind, spelled once: the constants
of ``FormationSpec.msg`` (:data:`SPEC_KINDS`; :data:`DISTANCE_BEARING`, :data:`VIRTUAL_LEADER`,
:data:`BODY_OFFSET`; lower-case names, :func:`kind_name`, in a scheme's declaration and in
reports). The slot (desired position) of each kind:

* DISTANCE_BEARING (seed 000 §5.2): ``p_des = p_L - d [cos(psi_L + phi), sin(psi_L + phi)]``,
  d the follower->leader distance (m), phi the bearing of that line of sight from the leader's
  heading (rad; 0 straight behind, > 0 behind-right); planar.
* VIRTUAL_LEADER (seed 001): ``r_des = r_1v + R_IB b``, ``b = d [cos a cos t, cos a sin t,
  sin a]`` (d from VL1, angle t from the VL1->VL2 direction, elevation a), R_IB the level frame of
  the baseline (:func:`formation_ctrl.geometry.level_frame`); 3-D.
* BODY_OFFSET (seed 000 §5.3): ``p_des = p_L + R(psi_L) l``, l the offset in the leader's body
  frame; planar.
* PATH_OFFSET: the slot on the leader's travelled path, ``l = [-s, y]``: s (m) behind the
  leader along its path, y (m) left of the path (:mod:`formation_ctrl.leader_path`; a convoy's
  slot); planar; on a straight path the BODY_OFFSET slot of the same offset.

Two forms: the single-instant functions a controller calls (with the exact time derivatives its
feed-forward needs), and :func:`formation_geometry`, the slot and errors of one follower over a
time series (evaluation, markers). The kinds are a registry (:class:`SlotKind`,
:func:`register`): :func:`formation_geometry` dispatches each row to its kind's geometry. A new
kind is a constant in ``FormationSpec.msg`` and one :func:`register` call here with its geometry
over a follower's series; the rows come in time order, so a kind whose slot depends on the
reference's history (a slot along the leader's travelled path) reads that history along them.

Frames and units: inertial ``map`` frame, x east, y north, z up (m); planar states
``[x, y, psi]`` (m, m, rad); every function broadcasts over leading batch axes unless it says
otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from formation_ctrl.geometry import MIN_BASELINE, DegenerateBaselineError, cross2, level_frame, rot90, wrap
from formation_ctrl.interfaces import SPEC_KINDS
from formation_ctrl.leader_path import path_slot_series
from formation_ctrl.pose import planar

DISTANCE_BEARING = SPEC_KINDS["DISTANCE_BEARING"]
VIRTUAL_LEADER = SPEC_KINDS["VIRTUAL_LEADER"]
BODY_OFFSET = SPEC_KINDS["BODY_OFFSET"]
PATH_OFFSET = SPEC_KINDS["PATH_OFFSET"]


def kind_name(kind: int) -> str:
    """Lower-case name of a FormationSpec kind (``"distance_bearing"``); ``str(kind)`` if unknown."""
    for name, value in SPEC_KINDS.items():
        if value == kind:
            return name.lower()
    return str(kind)


def kind_value(name: str) -> int:
    """FormationSpec kind of a name (any case).

    Raises:
        ValueError: not a constant of FormationSpec.msg.
    """
    try:
        return SPEC_KINDS[str(name).upper()]
    except KeyError:
        raise ValueError(f"spec kind {name!r} is not one of "
                         f"{', '.join(k.lower() for k in SPEC_KINDS)}") from None


# --------------------------------------------------------------------------------------------
# DISTANCE_BEARING


def distance_bearing_of(leader: np.ndarray, follower: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Measured distance-bearing specification [5.2]–[5.3] of followers relative to a leader.

    Args:
        leader: ``(..., 3)`` leader planar state [x_L, y_L, psi_L] (m, m, rad), inertial.
        follower: ``(..., 3)`` follower planar state [x_i, y_i, psi_i] (only x, y are needed
            for d, phi_L, gamma; psi_i for phi_i), inertial.

    Returns:
        ``(d, phi_L, gamma, phi_i)``, each ``(...)``: distance d_iL (m), bearing
        phi_iL = wrap(gamma - psi_L), line-of-sight angle gamma = atan2(dy, dx) from follower
        to leader (inertial), and phi_i = wrap(gamma - psi_i) (rad).
    """
    leader = np.asarray(leader, dtype=float)
    follower = np.asarray(follower, dtype=float)
    dx = leader[..., 0] - follower[..., 0]
    dy = leader[..., 1] - follower[..., 1]
    d = np.hypot(dx, dy)
    gamma = np.arctan2(dy, dx)
    phi_l = wrap(gamma - leader[..., 2])
    phi_i = wrap(gamma - follower[..., 2])
    return d, phi_l, gamma, phi_i


def distance_bearing_slot(leader: np.ndarray, distance: np.ndarray | float,
                          bearing: np.ndarray | float) -> np.ndarray:
    """Slot ``(..., 2)`` (m, inertial) of the specification [d, phi]:
    ``p_des = p_L - d [cos(psi_L + phi), sin(psi_L + phi)]`` (the inverse of
    :func:`distance_bearing_of`)."""
    leader = np.asarray(leader, dtype=float)
    ang = leader[..., 2] + np.asarray(bearing, dtype=float)
    d = np.asarray(distance, dtype=float)
    return np.stack([leader[..., 0] - d * np.cos(ang), leader[..., 1] - d * np.sin(ang)], axis=-1)


def leader_term(d: np.ndarray, phi_l: np.ndarray, nu_l: np.ndarray) -> np.ndarray:
    """The leader's part Delta ``(..., 2)`` of the rate of a distance-bearing specification,
    ``f_dot = B c + Delta`` [5.4] (m/s, rad/s):
    ``Delta = [u_L cos phi_L + v_L sin phi_L, (-u_L sin phi_L + v_L cos phi_L)/d - r_L]``.

    Args:
        d, phi_l: distance (m) and bearing (rad), ``(...)``.
        nu_l: ``(..., 3)`` leader body velocity [u_L, v_L, r_L] (m/s, m/s, rad/s).
    """
    nu_l = np.asarray(nu_l, dtype=float)
    ul, vl, rl = nu_l[..., 0], nu_l[..., 1], nu_l[..., 2]
    c, s = np.cos(phi_l), np.sin(phi_l)
    return np.stack([ul * c + vl * s, (-ul * s + vl * c) / d - rl], axis=-1)


# --------------------------------------------------------------------------------------------
# BODY_OFFSET


def body_offset_slot(leader: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Slot ``(..., 2)`` (m, inertial) of an offset ``(..., 2)`` in the leader's body frame:
    ``p_L + R(psi_L) l``."""
    leader = np.asarray(leader, dtype=float)
    o = np.asarray(offset, dtype=float)
    c, s = np.cos(leader[..., 2]), np.sin(leader[..., 2])
    return np.stack([leader[..., 0] + (c * o[..., 0] - s * o[..., 1]),
                     leader[..., 1] + (s * o[..., 0] + c * o[..., 1])], axis=-1)


_S2 = np.array([[0.0, -1.0], [1.0, 0.0]])


def body_offset_slot_rates(leader: np.ndarray, leader_dot: np.ndarray, leader_ddot: np.ndarray,
                           l: np.ndarray, l_dot: np.ndarray, l_ddot: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(h, h', h'')`` ``(2,)`` each: the body-offset slot ``h = p_L + R2(psi_L) l`` of one
    follower and its exact time derivatives (spec MULTIBODY_CONSTRAINT_FORMATION §5.4).

    Args:
        leader, leader_dot, leader_ddot: ``(3,)`` eta_L, eta_L', eta_L'' (inertial; m, rad, /s, /s^2).
        l, l_dot, l_ddot: ``(2,)`` offset in the leader frame and its derivatives (m, m/s, m/s^2).
    """
    c, s = math.cos(leader[2]), math.sin(leader[2])
    rl = np.array([[c, -s], [s, c]])
    w, wd = leader_dot[2], leader_ddot[2]
    h = leader[:2] + rl @ l
    hd = leader_dot[:2] + rl @ (w * _S2 @ l + l_dot)
    hdd = leader_ddot[:2] + rl @ ((wd * _S2 - w * w * np.eye(2)) @ l + 2.0 * w * _S2 @ l_dot
                                  + l_ddot)
    return h, hd, hdd


# --------------------------------------------------------------------------------------------
# VIRTUAL_LEADER


def virtual_leader_offsets(distance: np.ndarray, bearing: np.ndarray,
                           elevation: np.ndarray | float = 0.0) -> np.ndarray:
    """Slot coordinates ``b_i`` ``(N, 3)`` in the level frame B (m) from d (m), theta and alpha
    (rad)."""
    d, th, al = np.broadcast_arrays(np.asarray(distance, float), np.asarray(bearing, float),
                                    np.asarray(elevation, float))
    return np.stack([d * np.cos(al) * np.cos(th), d * np.cos(al) * np.sin(th),
                     d * np.sin(al)], axis=-1)


def virtual_leader_slot(r1: np.ndarray, baseline: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Slots ``(N, 3)`` (m, map) ``r_1v + R_IB b_i`` of the offsets ``b`` ``(N, 3)``, for VL1 at
    ``r1 (3,)`` and the baseline ``p = r_2v - r_1v`` ``(3,)`` (2-D: z = 0)."""
    return r1 + np.asarray(offsets, float) @ level_frame(baseline).T


def virtual_leader_spec_of(r1: np.ndarray, p: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Measured [distance (m), bearing (rad), elevation (rad)] ``(N, 3)`` of positions ``(N, 3)``:
    the coordinates of ``pos - r1`` in the level frame of p (2-D: give z = 0)."""
    b = (np.asarray(pos, float) - r1) @ level_frame(p)
    return np.stack([np.linalg.norm(b, axis=-1), np.arctan2(b[:, 1], b[:, 0]),
                     np.arctan2(b[:, 2], np.hypot(b[:, 0], b[:, 1]))], axis=-1)


def angle_rates(p: np.ndarray, pd: np.ndarray, pdd: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle of a planar vector and its exact first two time derivatives (spec
    VIRTUAL_LEADER_FORMATION §4.1).

    Args:
        p, pd, pdd: ``(..., 2)`` vector and its first and second derivatives.

    Returns:
        ``(phi, omega, omega_dot)`` (rad, rad/s, rad/s^2), ``phi = atan2(p_y, p_x)``.

    Raises:
        DegenerateBaselineError: if ``|p| < MIN_BASELINE``.
    """
    if np.ndim(p) == 1:      # one vector: the same formulas in math (no per-call overhead)
        return _angle_rates_one(*map(float, (p[0], p[1], pd[0], pd[1], pdd[0], pdd[1])))
    n2 = np.sum(p * p, axis=-1)
    if np.any(n2 < MIN_BASELINE ** 2):
        raise DegenerateBaselineError(
            "VL1 and VL2 coincide (|p| < 1e-6 m): the baseline frame B is undefined")
    c1 = cross2(p, pd)
    omega = c1 / n2
    omega_dot = cross2(p, pdd) / n2 - 2.0 * np.sum(p * pd, axis=-1) * c1 / n2 ** 2
    return np.arctan2(p[..., 1], p[..., 0]), omega, omega_dot


def _angle_rates_one(px: float, py: float, pdx: float, pdy: float, pddx: float, pddy: float
                     ) -> tuple[float, float, float]:
    """:func:`angle_rates` of one planar vector (its components as floats)."""
    n2 = px * px + py * py
    if n2 < MIN_BASELINE ** 2:
        raise DegenerateBaselineError(
            "VL1 and VL2 coincide (|p| < 1e-6 m): the baseline frame B is undefined")
    c1 = px * pdy - py * pdx
    # numpy's power and arctan2 (not math's: they round differently), so both paths agree
    omega_dot = (px * pddy - py * pddx) / n2 - 2.0 * (px * pdx + py * pdy) * c1 / np.float64(n2) ** 2
    return float(np.arctan2(py, px)), c1 / n2, float(omega_dot)


def virtual_leader_slot_rates_planar(r1: np.ndarray, v1: np.ndarray, a1: np.ndarray,
                                     p: np.ndarray, pd: np.ndarray, pdd: np.ndarray,
                                     distance: np.ndarray, bearing: np.ndarray
                                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slots and their exact derivatives, 2-D (spec VIRTUAL_LEADER_FORMATION §4.1).

    ``r^d = r_1v + d R(theta) q``, ``r^d' = r_1v' + d R(theta) omega S q``,
    ``r^d'' = r_1v'' + d R(theta)(omega' S q - omega^2 q)`` with ``q = p/|p|``.

    Args:
        r1, v1, a1: ``(2,)`` (or ``(N, 2)``) VL1 position (m), velocity (m/s), acceleration (m/s^2).
        p, pd, pdd: baseline ``p = r_2v - r_1v`` and its derivatives, same shapes.
        distance, bearing: ``(N,)`` d_i (m) and theta_i (rad, CCW from VL1->VL2).

    Returns:
        ``(rd, vd, ad)`` each ``(N, 2)``, inertial frame.
    """
    phi, om, omd = angle_rates(p, pd, pdd)
    ang = np.asarray(phi)[..., None] + np.asarray(bearing, float)    # (N,) absolute angle
    d = np.asarray(distance, float)
    c = np.stack([np.cos(ang), np.sin(ang)], axis=-1) * d[..., None]  # d R(theta) q
    sc = rot90(c)
    om, omd = np.asarray(om)[..., None], np.asarray(omd)[..., None]
    rd = r1 + c
    vd = v1 + om * sc
    ad = a1 + omd * sc - om ** 2 * c
    return rd, vd, ad


def virtual_leader_slot_rates(r1: np.ndarray, v1: np.ndarray, a1: np.ndarray, p: np.ndarray,
                              pd: np.ndarray, pdd: np.ndarray, offsets: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slots and their exact derivatives in 3-D with the level frame (spec
    VIRTUAL_LEADER_FORMATION §4.2).

    ``R_IB = Rz(phi) Ry'(gamma)``, phi the azimuth and gamma the elevation of p; then
    ``r^d = r_1v + Rz(phi) c(gamma)`` with ``c = [cg bx - sg bz, by, sg bx + cg bz]`` and
    ``(Rz c)'' = Rz(S3^2 c phi'^2 + 2 S3 c_g phi' gamma' + c_gg gamma'^2 + S3 c phi'' + c_g gamma'')``.
    Exact for any non-vertical baseline (also when VL2 is not level with VL1).

    Args:
        r1, v1, a1, p, pd, pdd: ``(3,)`` VL1 state and baseline p = r_2v - r_1v with derivatives.
        offsets: ``(N, 3)`` slot coordinates b_i in B (m), see :func:`virtual_leader_offsets`.

    Returns:
        ``(rd, vd, ad)`` each ``(N, 3)``.
    """
    ph, phd, phdd = p[:2], pd[:2], pdd[:2]
    phi, phid, phidd = angle_rates(ph, phd, phdd)
    h = math.sqrt(float(ph @ ph))
    hd = float(ph @ phd) / h
    hdd = (float(phd @ phd) - hd * hd) / h + float(ph @ phdd) / h
    gvec = np.array([h, p[2]])
    _, gamd, gamdd = angle_rates(gvec, np.array([hd, pd[2]]), np.array([hdd, pdd[2]]))
    gam = math.atan2(p[2], h)
    cg, sg = math.cos(gam), math.sin(gam)
    b = np.asarray(offsets, float)
    n = len(b)
    c = np.empty((n, 3))
    c[:, 0] = cg * b[:, 0] - sg * b[:, 2]
    c[:, 1] = b[:, 1]
    c[:, 2] = sg * b[:, 0] + cg * b[:, 2]
    cx, cy, cz = c[:, 0], c[:, 1], c[:, 2]
    # the columns of dc/dgamma, d2c/dgamma2, S3 c, S3 c_g and S3^2 c, signed zeros included
    f1 = np.empty((n, 3))                              # S3 c phi' + c_g gamma'
    f1[:, 0] = -cy * phid + -cz * gamd
    f1[:, 1] = cx * phid + 0.0 * gamd
    f1[:, 2] = 0.0 * phid + cx * gamd
    f2 = np.empty((n, 3))
    f2[:, 0] = (-cx * phid ** 2 + 2.0 * -0.0 * phid * gamd + -cx * gamd ** 2
                + -cy * phidd + -cz * gamdd)
    f2[:, 1] = (-cy * phid ** 2 + 2.0 * -cz * phid * gamd + -0.0 * gamd ** 2
                + cx * phidd + 0.0 * gamdd)
    f2[:, 2] = (0.0 * phid ** 2 + 2.0 * 0.0 * phid * gamd + -cz * gamd ** 2
                + 0.0 * phidd + cx * gamdd)
    rz = np.array([[math.cos(phi), -math.sin(phi), 0.0], [math.sin(phi), math.cos(phi), 0.0],
                   [0.0, 0.0, 1.0]])
    return r1 + c @ rz.T, v1 + f1 @ rz.T, a1 + f2 @ rz.T


# --------------------------------------------------------------------------------------------
# the kinds over a follower's time series


@dataclass
class KindGeometry:
    """Slot and measured specification of the rows of one kind (m rows).

    ``p_des`` ``(m, 3)`` slot (m, map); ``axes`` ``(m, 3, 3)``: the error axes as rows
    (longitudinal, lateral, vertical; map; the leader's axes, for PATH_OFFSET the path's at the
    slot); ``vertical``: the error has a vertical component (else it is planar: z of slot and
    vehicle ignored); ``d``, ``phi`` the measured and ``d_c``,
    ``phi_c`` the commanded distance (m) and bearing (rad) of the kind.
    """

    p_des: np.ndarray
    axes: np.ndarray
    vertical: bool
    d: np.ndarray
    phi: np.ndarray
    d_c: np.ndarray
    phi_c: np.ndarray


KindFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], KindGeometry]
"""``(spec (m, 7), reference poses (m, n_ref, 7), own poses (m, 7)) -> KindGeometry``, rows in
time order."""


@dataclass(frozen=True)
class SlotKind:
    """One kind of specification: its FormationSpec constant and its geometry."""

    name: str                 # lower-case FormationSpec constant
    value: int                # FormationSpec.kind
    geometry: KindFunction


KINDS: dict[int, SlotKind] = {}


def register(name: str, geometry: KindFunction) -> SlotKind:
    """Register the geometry of the FormationSpec kind ``name`` (a constant of the .msg).

    Raises:
        ValueError: ``name`` is not a FormationSpec constant, or is registered already.
    """
    value = kind_value(name)
    if value in KINDS:
        raise ValueError(f"spec kind {name!r} is registered already")
    KINDS[value] = SlotKind(name.lower(), value, geometry)
    return KINDS[value]


def _leader_axes(psi: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)`` error axes of a planar kind: the leader's heading, its left, up."""
    c, s = np.cos(psi), np.sin(psi)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, s, zero], -1), np.stack([-s, c, zero], -1),
                     np.stack([zero, zero, one], -1)], axis=-2)


def _planar(p_des: np.ndarray) -> np.ndarray:
    return np.concatenate([p_des, np.zeros((len(p_des), 1))], axis=-1)


def _distance_bearing_geometry(spec: np.ndarray, refs: np.ndarray, own: np.ndarray
                               ) -> KindGeometry:
    lead, p = planar(refs[:, 0]), planar(own)
    d, phi, _, _ = distance_bearing_of(lead, p)
    d_c, phi_c = spec[:, 1].copy(), spec[:, 2].copy()
    ang = lead[:, 2] + phi_c
    p_des = lead[:, :2] - d_c[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return KindGeometry(_planar(p_des), _leader_axes(lead[:, 2]), False, d, phi, d_c, phi_c)


def _body_offset_geometry(spec: np.ndarray, refs: np.ndarray, own: np.ndarray) -> KindGeometry:
    lead, p = planar(refs[:, 0]), planar(own)
    d, phi, _, _ = distance_bearing_of(lead, p)
    o = spec[:, 4:6]
    p_des = body_offset_slot(lead, o)
    return KindGeometry(_planar(p_des), _leader_axes(lead[:, 2]), False, d, phi,
                        np.hypot(o[:, 0], o[:, 1]), np.arctan2(-o[:, 1], -o[:, 0]))


def _path_offset_geometry(spec: np.ndarray, refs: np.ndarray, own: np.ndarray) -> KindGeometry:
    lead, p = planar(refs[:, 0]), planar(own)
    d, phi, _, _ = distance_bearing_of(lead, p)
    o = spec[:, 4:6]
    p_des, tangent = path_slot_series(lead, o)
    axes = _leader_axes(np.arctan2(tangent[:, 1], tangent[:, 0]))    # the path's axes
    return KindGeometry(_planar(p_des), axes, False, d, phi, np.hypot(o[:, 0], o[:, 1]),
                        np.arctan2(-o[:, 1], -o[:, 0]))


def _level_axes(p: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)`` level frames of VL baselines ``p`` ``(m, 3)`` as rows x_B, y_B, z_B (the
    controller's :func:`formation_ctrl.geometry.level_frame`); NaN where a recorded baseline is
    degenerate (the evaluation reports what it cannot place, it does not stop)."""
    rot = np.full((len(p), 3, 3), np.nan)
    for i, q in enumerate(np.asarray(p, float)):
        try:
            rot[i] = level_frame(q)
        except DegenerateBaselineError:
            pass
    return np.swapaxes(rot, 1, 2)


def _virtual_leader_geometry(spec: np.ndarray, refs: np.ndarray, own: np.ndarray
                             ) -> KindGeometry:
    if refs.shape[1] < 2:        # no VL2 recorded: placed like a distance-bearing slot
        return _distance_bearing_geometry(spec, refs, own)
    axes = _level_axes(refs[:, 1, :3] - refs[:, 0, :3])
    x_b, y_b, z_b = axes[:, 0], axes[:, 1], axes[:, 2]
    d_c, phi_c, el = spec[:, 1].copy(), spec[:, 2].copy(), spec[:, 3]
    b = d_c[:, None] * np.stack([np.cos(el) * np.cos(phi_c), np.cos(el) * np.sin(phi_c),
                                 np.sin(el)], axis=-1)
    r_des = refs[:, 0, :3] + b[:, :1] * x_b + b[:, 1:2] * y_b + b[:, 2:3] * z_b
    rel = own[:, :3] - refs[:, 0, :3]
    d = np.linalg.norm(rel, axis=-1)
    phi = np.arctan2(np.sum(rel * y_b, -1), np.sum(rel * x_b, -1))
    return KindGeometry(r_des, axes, True, d, phi, d_c, phi_c)


register("DISTANCE_BEARING", _distance_bearing_geometry)
register("VIRTUAL_LEADER", _virtual_leader_geometry)
register("BODY_OFFSET", _body_offset_geometry)
register("PATH_OFFSET", _path_offset_geometry)


def formation_geometry(kind: np.ndarray, spec: np.ndarray, refs: np.ndarray, own: np.ndarray
                       ) -> dict[str, np.ndarray]:
    """Slot, measured specification and errors of one follower over time.

    Position error ``e = p_des - p`` (m) in the kind's axes: longitudinal and lateral along and
    across the leader's heading (planar kinds, z ignored) or the level frame of the VL baseline
    (VIRTUAL_LEADER, with a vertical component); "|e|" its norm. Distance/bearing errors
    ``d_c - d`` (m) and ``wrap(phi_c - phi)`` (rad). A kind no geometry is registered for is
    placed as DISTANCE_BEARING.

    Args:
        kind: ``(n,)`` FormationSpec kind per step.
        spec: ``(n, 7)`` commanded spec [kind, d (m), phi (rad), elevation (rad), ox, oy, oz (m)].
        refs: ``(n, n_ref, 7)`` reference poses (leader, or vl1 and vl2), map.
        own: ``(n, 7)`` follower poses, map.

    Returns:
        dict of ``(n,)`` arrays: ``d``, ``phi`` (measured), ``d_c``, ``phi_c``, ``e_d`` (m),
        ``e_phi`` (rad), ``e_long``, ``e_lat``, ``e_vert``, ``e_norm`` (m) and ``(n, 2)``
        ``p_des``.
    """
    n = len(own)
    kind = np.asarray(kind)
    out = {key: np.empty(n) for key in ("d", "phi", "d_c", "phi_c")}
    p_des, axes = np.empty((n, 3)), np.empty((n, 3, 3))
    vertical = np.zeros(n, bool)
    unknown = ~np.isin(kind, list(KINDS))
    for value, slot_kind in KINDS.items():
        rows = (kind == value) | (unknown if value == DISTANCE_BEARING else False)
        if not np.any(rows):
            continue
        g = slot_kind.geometry(spec[rows], refs[rows], own[rows])
        p_des[rows], axes[rows], vertical[rows] = g.p_des, g.axes, g.vertical
        for key in out:
            out[key][rows] = getattr(g, key)
    err = np.zeros((n, 3))
    err[:, :2] = p_des[:, :2] - own[:, :2]
    err[vertical, 2] = p_des[vertical, 2] - own[vertical, 2]
    e_long = np.sum(err * axes[:, 0], -1)
    e_lat = np.sum(err * axes[:, 1], -1)
    e_vert = np.where(vertical, np.sum(err * axes[:, 2], -1), 0.0)
    return {"d": out["d"], "phi": out["phi"], "d_c": out["d_c"], "phi_c": out["phi_c"],
            "e_d": out["d_c"] - out["d"], "e_phi": wrap(out["phi_c"] - out["phi"]),
            "e_long": e_long, "e_lat": e_lat, "e_vert": e_vert,
            "e_norm": np.sqrt(e_long ** 2 + e_lat ** 2 + e_vert ** 2), "p_des": p_des[:, :2]}

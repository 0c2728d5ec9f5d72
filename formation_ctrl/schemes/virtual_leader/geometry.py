"""Geometry of the two-virtual-leader constraints (seed 001; spec VIRTUAL_LEADER_FORMATION §4).

Slot offsets ``b_i`` in the level frame B of the VL baseline, the desired slot positions with
their exact first two time derivatives (2-D and 3-D), the realised distance/bearing/elevation of
a vehicle and the angle rates of a planar baseline. The level frame itself and the degenerate-
baseline error are the package's (:mod:`formation_ctrl.geometry`).

Frames and units: inertial ``map`` frame, x east, y north, z **up** (m); angles CCW (rad).
"""

from __future__ import annotations

import math

import numpy as np

from formation_ctrl.geometry import MIN_BASELINE, DegenerateBaselineError, level_frame


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar cross product ``a_x b_y - a_y b_x`` over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def rot90(a: np.ndarray) -> np.ndarray:
    """``S a``: planar vectors ``(..., 2)`` turned CCW by 90 deg."""
    return np.stack([-a[..., 1], a[..., 0]], axis=-1)


def angle_rates(p: np.ndarray, pd: np.ndarray, pdd: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle of a planar vector and its exact first two time derivatives (spec §4.1).

    Args:
        p, pd, pdd: ``(..., 2)`` vector and its first and second derivatives.

    Returns:
        ``(phi, omega, omega_dot)`` (rad, rad/s, rad/s^2), ``phi = atan2(p_y, p_x)``.

    Raises:
        DegenerateBaselineError: if ``|p| < MIN_BASELINE``.
    """
    n2 = np.sum(p * p, axis=-1)
    if np.any(n2 < MIN_BASELINE ** 2):
        raise DegenerateBaselineError(
            "VL1 and VL2 coincide (|p| < 1e-6 m): the baseline frame B is undefined")
    c1 = cross2(p, pd)
    omega = c1 / n2
    omega_dot = cross2(p, pdd) / n2 - 2.0 * np.sum(p * pd, axis=-1) * c1 / n2 ** 2
    return np.arctan2(p[..., 1], p[..., 0]), omega, omega_dot


def slot_offsets(distance: np.ndarray, bearing: np.ndarray,
                 elevation: np.ndarray | float = 0.0) -> np.ndarray:
    """Slot coordinates ``b_i`` ``(N, 3)`` in frame B (m) from d (m), theta and alpha (rad)."""
    d, th, al = np.broadcast_arrays(np.asarray(distance, float), np.asarray(bearing, float),
                                    np.asarray(elevation, float))
    return np.stack([d * np.cos(al) * np.cos(th), d * np.cos(al) * np.sin(th),
                     d * np.sin(al)], axis=-1)


def desired_planar(r1: np.ndarray, v1: np.ndarray, a1: np.ndarray, p: np.ndarray,
                   pd: np.ndarray, pdd: np.ndarray, distance: np.ndarray, bearing: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired positions of the slots and their exact derivatives, 2-D (spec §4.1).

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


def desired_spatial(r1: np.ndarray, v1: np.ndarray, a1: np.ndarray, p: np.ndarray,
                    pd: np.ndarray, pdd: np.ndarray, offsets: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired positions and exact derivatives in 3-D with the level frame (spec §4.2).

    ``R_IB = Rz(phi) Ry'(gamma)``, phi the azimuth and gamma the elevation of p; then
    ``r^d = r_1v + Rz(phi) c(gamma)`` with ``c = [cg bx - sg bz, by, sg bx + cg bz]`` and
    ``(Rz c)'' = Rz(S3^2 c phi'^2 + 2 S3 c_g phi' gamma' + c_gg gamma'^2 + S3 c phi'' + c_g gamma'')``.
    Exact for any non-vertical baseline (also when VL2 is not level with VL1).

    Args:
        r1, v1, a1, p, pd, pdd: ``(3,)`` VL1 state and baseline p = r_2v - r_1v with derivatives.
        offsets: ``(N, 3)`` slot coordinates b_i in B (m), see :func:`slot_offsets`.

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
    c = np.stack([cg * b[:, 0] - sg * b[:, 2], b[:, 1], sg * b[:, 0] + cg * b[:, 2]], axis=-1)
    cgv = np.stack([-c[:, 2], np.zeros(len(c)), c[:, 0]], axis=-1)          # dc/dgamma
    cgg = -np.stack([c[:, 0], np.zeros(len(c)), c[:, 2]], axis=-1)          # d2c/dgamma2
    s3c = np.stack([-c[:, 1], c[:, 0], np.zeros(len(c))], axis=-1)          # S3 c
    s3cg = np.stack([-cgv[:, 1], cgv[:, 0], np.zeros(len(c))], axis=-1)     # S3 c_g
    s3s3c = np.stack([-c[:, 0], -c[:, 1], np.zeros(len(c))], axis=-1)       # S3^2 c
    rz = np.array([[math.cos(phi), -math.sin(phi), 0.0], [math.sin(phi), math.cos(phi), 0.0],
                   [0.0, 0.0, 1.0]])
    f1 = s3c * phid + cgv * gamd
    f2 = (s3s3c * phid ** 2 + 2.0 * s3cg * phid * gamd + cgg * gamd ** 2 + s3c * phidd
          + cgv * gamdd)
    return r1 + c @ rz.T, v1 + f1 @ rz.T, a1 + f2 @ rz.T


def measured_spec(r1: np.ndarray, p: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Realised [distance (m), bearing (rad), elevation (rad)] ``(N, 3)`` of positions ``(N, 3)``.

    Coordinates of ``pos - r1`` in the level frame of p (2-D: give z = 0).
    """
    b = (np.asarray(pos, float) - r1) @ level_frame(p)
    return np.stack([np.linalg.norm(b, axis=-1), np.arctan2(b[:, 1], b[:, 0]),
                     np.arctan2(b[:, 2], np.hypot(b[:, 0], b[:, 1]))], axis=-1)

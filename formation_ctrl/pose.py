"""Pose and twist array conventions shared by the world, the controllers and the nodes.

A *pose* is a float array ``(7,)`` ``[x, y, z, qx, qy, qz, qw]`` in the inertial ``map`` frame
(m; unit quaternion, body→map, x forward, y left, z up), exactly the fields of
``geometry_msgs/Pose``. A *twist* is ``(6,)`` ``[vx, vy, vz, wx, wy, wz]`` in the body frame
(m/s, rad/s), the fields of ``geometry_msgs/Twist``. Batches carry a leading axis.

Planar schemes use ``planar(pose) -> [x, y, psi]`` and ``from_planar``; the yaw goes through the
quaternion exactly as it does on the wire, so an offline run and a DDS run see the same bits.
"""

from __future__ import annotations

import math

import numpy as np

POSE_SIZE = 7
TWIST_SIZE = 6


def yaw_to_quat(psi: np.ndarray | float) -> np.ndarray:
    """Quaternion ``(..., 4)`` [qx, qy, qz, qw] of a pure yaw rotation psi (rad)."""
    half = 0.5 * np.asarray(psi, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def euler_to_quat(roll: np.ndarray | float, pitch: np.ndarray | float,
                  yaw: np.ndarray | float) -> np.ndarray:
    """Quaternion ``(..., 4)`` of the ZYX (yaw, pitch, roll) Euler angles (rad)."""
    if np.ndim(roll) == 0 and np.ndim(pitch) == 0 and np.ndim(yaw) == 0:
        cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
        cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
        cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
        return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                         cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])
    cr, sr = np.cos(0.5 * np.asarray(roll, float)), np.sin(0.5 * np.asarray(roll, float))
    cp, sp = np.cos(0.5 * np.asarray(pitch, float)), np.sin(0.5 * np.asarray(pitch, float))
    cy, sy = np.cos(0.5 * np.asarray(yaw, float)), np.sin(0.5 * np.asarray(yaw, float))
    return np.stack([sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy,
                     cr * cp * cy + sr * sp * sy], axis=-1)


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles ``(..., 3)`` [roll, pitch, yaw] (rad) of quaternions ``(..., 4)``.

    The quaternion is normalised first; pitch is clipped to [-pi/2, pi/2].
    """
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:          # one quaternion: the same formulas in math (no per-call overhead)
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        x, y, z, w = q[0] / n, q[1] / n, q[2] / n, q[3] / n
        return np.array([math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
                         math.asin(min(1.0, max(-1.0, 2.0 * (w * y - z * x)))),
                         math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_to_yaw(q: np.ndarray) -> np.ndarray:
    """Yaw (rad) of quaternions ``(..., 4)``; exact inverse of ``yaw_to_quat`` for pure yaw."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), (w * w + x * x) - (y * y + z * z))


def from_planar(xy_psi: np.ndarray) -> np.ndarray:
    """Poses ``(..., 7)`` from planar states ``(..., 3)`` [x, y, psi] (m, m, rad), z = 0."""
    xy_psi = np.asarray(xy_psi, dtype=float)
    out = np.zeros(xy_psi.shape[:-1] + (POSE_SIZE,))
    out[..., 0:2] = xy_psi[..., 0:2]
    out[..., 3:7] = yaw_to_quat(xy_psi[..., 2])
    return out


def planar(pose: np.ndarray) -> np.ndarray:
    """Planar states ``(..., 3)`` [x, y, psi] of poses ``(..., 7)``."""
    pose = np.asarray(pose, dtype=float)
    return np.concatenate([pose[..., 0:2], quat_to_yaw(pose[..., 3:7])[..., None]], axis=-1)


def planar_twist(u: np.ndarray | float, v: np.ndarray | float,
                 r: np.ndarray | float) -> np.ndarray:
    """Body twists ``(..., 6)`` from surge u, sway v (m/s) and yaw rate r (rad/s)."""
    u, v, r = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (u, v, r)))
    out = np.zeros(u.shape + (TWIST_SIZE,))
    out[..., 0], out[..., 1], out[..., 5] = u, v, r
    return out

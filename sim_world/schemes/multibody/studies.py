"""Studies of ``multibody``: the spec §9 figures of an offline run (MULTIBODY_CONSTRAINT_FORMATION;
``scripts/robustness_multibody.py``, the README's multibody tables). Times in s (NaN = never),
distances in m, angles in rad.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from formation_ctrl.evaluation.metrics import settle_time_below
from formation_ctrl.geometry import wrap
from formation_ctrl.slots import body_offset_slot
from sim_world.setup import Setup


def formation_errors(setup: Setup, planar_poses: np.ndarray) -> np.ndarray:
    """Distance (m) ``(K, n_followers)`` of each P_i from its commanded slot (spec §9 metric).

    Args:
        planar_poses: ``(K, n_vehicles, 3)`` [x, y, psi] in the order of ``setup.world_vehicles``.
    """
    ell = setup.extra["lookahead"]
    lead = planar_poses[:, 0]
    out = []
    for j, name in enumerate(setup.follower_names):
        slot = body_offset_slot(lead, setup.extra["offsets"][name])
        f = planar_poses[:, j + 1]
        pt = f[:, :2] + ell * np.stack([np.cos(f[:, 2]), np.sin(f[:, 2])], axis=-1)
        out.append(np.linalg.norm(pt - slot, axis=-1))
    return np.stack(out, axis=-1)


def spec_figures(setup: Setup, run: dict[str, Any], steady_from: float = 10.0
                 ) -> dict[str, float]:
    """Spec §9 figures of a run (``sim_world.offline.run_offline`` output), over t >= 0.

    Keys: peak_error, t_01 (s, error < 0.1 m from then on; NaN = never), t_001, steady_max,
    steady_rms, error_end, ax_min/ax_max (m/s^2; car a_x or X/m), delta_min/delta_max (all, rad),
    delta_min_steady/delta_max_steady, delta_rate_max (rad/s; includes the engagement at t = 0),
    delta_rate_max_engaged (t >= 0.1 s), slip_max (rad, max |front/rear slip angle| of the
    followers; command delta used as the wheel angle), heading_offset_steady (rad, max
    |psi_i - psi_L| for t >= steady_from), lat_acc_max (m/s^2, |v' + u r|),
    lateral_force_per_mass_max |Y/m| and yaw_moment_per_inertia_max |N/I_z| (fully actuated),
    saturated (any limit active at any step).
    """
    t = run["t"]
    sel = t >= -1e-9
    err = formation_errors(setup, run["planar"])[sel]
    tt = t[sel]
    worst = err.max(axis=1)
    steady = tt >= steady_from - 1e-9
    cmd = run["commands"][sel]
    fully = setup.extra["fully_actuated"]
    ax = cmd[:, :, 0] / (setup.extra["nominal"].m if fully else 1.0)
    delta = np.zeros_like(ax) if fully else cmd[:, :, 1]
    engaged = tt >= 0.1 - 1e-9
    tw = run["twists"][sel]
    u, v, r = tw[:, 1:, 0], tw[:, 1:, 1], tw[:, 1:, 5]
    nom = setup.extra["nominal"]
    us = np.maximum(u, 1.0)
    slip_f = delta - np.arctan2(v + nom.lf * r, us)
    slip_r = -np.arctan2(v - nom.lr * r, us)
    heading = run["planar"][sel][:, 1:, 2] - run["planar"][sel][:, :1, 2]
    heading = wrap(heading)
    # body-frame lateral acceleration a_y = v' + u r of the followers (central differences)
    lat = np.gradient(v, tt, axis=0) + u * r
    sat = np.zeros(1, bool)
    for key in ("status.steering_saturated", "status.speed_saturated"):
        if key in run:
            sat = sat | np.any(run[key][sel])
    return {
        "peak_error": float(worst.max()),
        "t_01": settle_time_below(tt, worst, 0.1, -math.inf),
        "t_001": settle_time_below(tt, worst, 0.01, -math.inf),
        "steady_max": float(err[steady].max()), "steady_rms": float(np.sqrt(np.mean(err[steady] ** 2))),
        "error_end": float(worst[-1]),
        "ax_min": float(ax.min()), "ax_max": float(ax.max()),
        "delta_min": float(delta.min()), "delta_max": float(delta.max()),
        "delta_min_steady": float(delta[steady].min()), "delta_max_steady": float(delta[steady].max()),
        "delta_rate_max": float(np.abs(np.diff(delta, axis=0)).max() / setup.dt),
        "delta_rate_max_engaged": float(np.abs(np.diff(delta[engaged], axis=0)).max() / setup.dt),
        "slip_max": float(max(np.abs(slip_f).max(), np.abs(slip_r).max())),
        "heading_offset_steady": float(np.abs(heading[steady]).max()),
        "lat_acc_max": float(np.abs(lat).max()),
        "lateral_force_per_mass_max": float(np.abs(cmd[:, :, 1]).max() / nom.m) if fully else 0.0,
        "yaw_moment_per_inertia_max": float(np.abs(cmd[:, :, 5]).max() / nom.iz) if fully else 0.0,
        "saturated": bool(sat.any()),
    }

"""Studies of ``nn_leader_follower``: the spec §15 table row of an offline run
(NN_ADAPTIVE_LEADER_FOLLOWER).

Combines the generic metrics of :mod:`formation_ctrl.evaluation.metrics` for a
:func:`sim_world.offline.run_offline` result of this scheme (its status arrays: commanded and
measured specification, commanded speed, leader-term estimate, adaptive gain, heading flips).
Times in s (NaN = never), distances in m, angles in rad.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.evaluation.metrics import (
    first_time_below,
    position_error_leader_axes,
    rms_over,
    settle_time_below,
    spec_errors,
    window_max,
    window_min,
    worst_norm,
)
from formation_ctrl.slots import leader_term


def _stack2(run: Mapping[str, Any], a: str, b: str) -> np.ndarray:
    return np.stack([np.asarray(run[a], float), np.asarray(run[b], float)], axis=-1)


def spec_row(run: Mapping[str, Any], t_ss: float = 15.0, t_post: float = 21.0,
             thresholds: Sequence[float] = (0.1, 0.01), t_rms: float = 5.0,
             t_speed: float = 2.0) -> dict[str, float]:
    """The spec §15 table row of an offline run of the ``nn_leader_follower`` scheme.

    Keys: ``first<thr`` / ``settle<thr`` (s, from t >= 0), ``max_ss`` and ``max_post`` (worst
    follower |e_p| for t > t_ss, t > t_post, m), ``max_ss_lon`` / ``max_ss_lat`` (m),
    ``ss_distance`` (m), ``ss_bearing`` (rad), ``speed_min`` / ``speed_max`` (commanded, t >
    t_speed, m/s), ``rms_delta1`` (m/s), ``rms_delta2`` (rad/s) over t > t_rms,
    ``max_gain`` (k_N), ``flip_steps``.
    """
    t = np.asarray(run["t"])
    names = list(run["vehicle_names"])
    li = names.index(run["reference_names"][0])
    fi = [names.index(n) for n in run["follower_names"]]
    pl = np.asarray(run["planar"])
    leader, fol = pl[:, li], pl[:, fi]
    f_c = _stack2(run, "status.commanded.distance", "status.commanded.bearing")
    f = _stack2(run, "status.measured.distance", "status.measured.bearing")
    e_p = position_error_leader_axes(leader, fol, f_c)
    worst = worst_norm(e_p)
    out: dict[str, float] = {}
    for thr in thresholds:
        out[f"first<{thr:g}"] = first_time_below(t, worst, thr)
        out[f"settle<{thr:g}"] = settle_time_below(t, worst, thr)
    out["max_ss"] = window_max(t, worst, t_ss)
    out["max_post"] = window_max(t, worst, t_post)
    out["max_ss_lon"] = window_max(t, np.abs(e_p[..., 0]), t_ss)
    out["max_ss_lat"] = window_max(t, np.abs(e_p[..., 1]), t_ss)
    ed, eb = spec_errors(f, f_c)
    out["ss_distance"] = window_max(t, ed, t_ss)
    out["ss_bearing"] = window_max(t, eb, t_ss)
    u = np.asarray(run["status.commanded_speed"], float)
    out["speed_min"] = window_min(t, u, t_speed)
    out["speed_max"] = window_max(t, u, t_speed)
    delta = leader_term(f[..., 0], f[..., 1], np.asarray(run["leader_velocity"])[:, None, :])
    dhat = np.asarray(run["status.leader_term_estimate"], float)
    rms = rms_over(t, dhat - delta, t_rms)
    out["rms_delta1"], out["rms_delta2"] = float(rms[0]), float(rms[1])
    out["max_gain"] = float(np.nanmax(run["status.adaptive_gain"]))
    out["flip_steps"] = float(np.sum(run["status.heading_flip"]))
    return out

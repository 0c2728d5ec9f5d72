"""The truth baseline of the multibody follower (``leader_feedforward`` truth modes, for
comparison only): a lockstep copy of the nominal leader, integrated from its programme as if the
leader broadcast its state. ROS-free.

The trajectory is a pure function of (programme, car model, dt, substeps, start), so followers of
one process integrate it once: trajectories are kept in a bounded cache (the most recent
:data:`CACHE_SIZE` starts; a Monte-Carlo of many variants in one process stays bounded).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

from formation_ctrl.schemes.multibody import vehicle_model
from formation_ctrl.schemes.multibody.car import DesignModel

CACHE_SIZE = 8
_TRUTH_CACHE: OrderedDict[tuple, dict[str, Any]] = OrderedDict()


def _cached_trajectory(key: tuple, t0: float, x0: np.ndarray) -> dict[str, Any]:
    """The trajectory of ``key`` (a new one from ``x0`` at ``t0``), most recent last; the
    oldest beyond :data:`CACHE_SIZE` dropped (its followers keep theirs)."""
    traj = _TRUTH_CACHE.get(key)
    if traj is None:
        traj = _TRUTH_CACHE[key] = {"t0": t0, "x": [x0], "d": []}
        while len(_TRUTH_CACHE) > CACHE_SIZE:
            _TRUTH_CACHE.popitem(last=False)
    else:
        _TRUTH_CACHE.move_to_end(key)
    return traj


class LeaderTruth:
    """Lockstep copy of the nominal leader (baseline 'truth' modes only)."""

    def __init__(self, p: dict[str, Any], model: DesignModel) -> None:
        self.prog = vehicle_model.LeaderProgramme(
            p["leader.speed_mean"], p["leader.speed_amplitude"], p["leader.speed_period"],
            tuple(p["leader.steer_t0"]), tuple(p["leader.steer_t1"]),
            tuple(p["leader.steer_amplitude"]))
        self.vp = vehicle_model.VehicleParams(m=model.m, iz=model.iz, lf=model.lf, lr=model.lr,
                                              cf=model.cf, cr=model.cr, ca=model.ca, fr=model.fr,
                                              g=model.g)
        self.dt, self.substeps = p["dt"], p["leader.substeps"]
        self.x: np.ndarray | None = None
        self.t = 0.0

    def derivatives(self, t: float, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True (eta', eta'') at t; starts from the first pose with v = r = 0, u = u_L(t).

        The trajectory is shared with the other followers of this process (module docstring).
        """
        if self.x is None:
            x0 = vehicle_model.initial_state(eta[0], eta[1], eta[2], self.prog.speed(t))
            key = (self.prog, self.vp, self.dt, self.substeps, t, tuple(x0))
            self._traj = _cached_trajectory(key, t, x0)
            self.x = x0
        traj = self._traj
        k = int(round((t - traj["t0"]) / self.dt))
        fn = self.prog.input_fn(self.vp)
        while len(traj["x"]) <= k:
            i = len(traj["x"]) - 1
            traj["x"].append(vehicle_model.rk4_step(traj["x"][i], traj["t0"] + i * self.dt,
                                                    self.dt, fn, self.vp, self.substeps))
        while len(traj["d"]) <= k:
            i = len(traj["d"])
            traj["d"].append(vehicle_model.leader_derivatives(
                traj["x"][i], traj["t0"] + i * self.dt, self.prog, self.vp))
        return traj["d"][k]

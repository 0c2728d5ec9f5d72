"""Synthetic formation bag data with known errors, for tests and benchmarks (no simulator).

:func:`synthetic_run` returns a ``(setup, result)`` pair that
:func:`formation_ctrl.bag.write_offline_bag` writes like an offline-simulation result. Tests
import it as ``from support.synthetic import synthetic_run`` (``test/`` is on ``sys.path``);
scripts add the repository's ``test`` directory to ``sys.path`` first.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from formation_ctrl import pose as posemod


class _SyntheticSetup:
    """The parts of :class:`~sim_world.setup.Setup` that ``bag.write_offline_bag`` uses."""

    spec_kind = "distance_bearing"
    command_kind = "twist"
    preset = "synthetic"
    runtime_params: dict[str, Any] = {}     # no vehicle class: the runtime's defaults

    def __init__(self, dt: float, t_start: float, n_steps: int, followers: list[str],
                 specs: list[tuple[float, float]]) -> None:
        self.dt, self.t_start, self.n_steps = dt, t_start, n_steps
        self.world_vehicles = ["leader", *followers]
        self.follower_names = list(followers)
        self.reference_names = ["leader"]
        self.reference_source = None
        self.specs = dict(zip(followers, specs))
        self.scenario = {"name": "synthetic", "scheme": "nn_leader_follower",
                         "description": "synthetic run: exact slots plus decaying lateral errors",
                         "dt": dt, "t_start": t_start, "t_end": t_start + n_steps * dt}

    def time(self, k: int) -> float:
        return self.t_start + k * self.dt

    def controller_params(self, name: str) -> dict[str, Any]:
        d, phi = self.specs[name]
        return {"vehicle": name, "dt": self.dt, "spec.reference": "leader",
                "spec.distance": d, "spec.bearing": phi}


def synthetic_run(duration: float = 25.0, dt: float = 0.01, n_followers: int = 3,
                  error0: float = 0.5, tau: float = 1.0, t_start: float = 0.0
                  ) -> tuple[_SyntheticSetup, dict[str, Any]]:
    """A leader–follower run with known errors, for tests and benchmarks.

    The leader drives at 10 m/s with yaw rate ``0.1 sin(0.2 t)`` rad/s; follower i sits in its
    V-shape slot (d = 10 m behind, then 15.75 m at ∓0.32 rad) displaced so that its position
    error in leader axes is exactly ``e_long = 0``, ``e_lat = (-1)^i error0 exp(-t / tau)``
    (desired − actual, m). Commands equal the leader's speed and yaw rate; the status carries
    the commanded spec, that position error, and a leader-term estimate equal to the truth plus
    0.01.

    Returns:
        ``(setup, result)`` for :func:`formation_ctrl.bag.write_offline_bag` (steps k = 0..n_steps inclusive).
    """
    from formation_ctrl.schemes.nn_leader_follower.geometry import v_shape_specs
    from formation_ctrl.slots import distance_bearing_of as formation_spec
    from formation_ctrl.slots import distance_bearing_slot as desired_position
    from formation_ctrl.slots import leader_term

    n_steps = int(round(duration / dt))
    k = np.arange(n_steps + 1)
    t = t_start + k * dt
    r = 0.1 * np.sin(0.2 * t)
    psi = np.concatenate([[0.0], np.cumsum(r[:-1] * dt)])
    u = 10.0
    x = np.concatenate([[0.0], np.cumsum(u * np.cos(psi[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(u * np.sin(psi[:-1]) * dt)])
    lead = np.stack([x, y, psi], axis=-1)
    specs = v_shape_specs(10.0, 7.0).tolist()
    specs = (specs * ((n_followers + 2) // 3))[:n_followers]
    followers = [f"f{i + 1}" for i in range(n_followers)]
    setup = _SyntheticSetup(dt, t_start, n_steps, followers, [tuple(s) for s in specs])
    poses = np.zeros((n_steps + 1, n_followers + 1, 7))
    twists = np.zeros((n_steps + 1, n_followers + 1, 6))
    poses[:, 0] = posemod.from_planar(lead)
    twists[:, 0, 0], twists[:, 0, 5] = u, r
    commands = np.zeros((n_steps + 1, n_followers, 6))
    status = [[None] * n_followers for _ in k]
    a_all = np.zeros((n_steps + 1, n_followers))
    for i, (d, phi) in enumerate(specs):
        a = (-1) ** i * error0 * np.exp(-(t - t_start) / tau)
        a_all[:, i] = a
        p_des = desired_position(lead, d, phi)
        c, s = np.cos(psi), np.sin(psi)
        p = p_des - np.stack([-s * a, c * a], axis=-1)      # actual = p_des - R(psi) [0, a]
        pl = np.concatenate([p, psi[:, None]], axis=-1)
        poses[:, i + 1] = posemod.from_planar(pl)
        twists[:, i + 1, 0], twists[:, i + 1, 5] = u, r
        commands[:, i, 0], commands[:, i, 5] = u, r
        dm, phim, _, _ = formation_spec(lead, pl)
        truth = leader_term(dm, phim, np.stack([np.full_like(t, u), 0 * t, r], axis=-1))
        for kk in range(n_steps + 1):
            spec = {"kind": 0, "reference": "leader", "distance": d, "bearing": phi}
            status[kk][i] = {
                "vehicle": f"f{i + 1}", "controller": "synthetic", "commanded": spec,
                "desired": spec, "measured": {"kind": 0, "reference": "leader",
                                              "distance": dm[kk], "bearing": phim[kk]},
                "position_error": abs(a[kk]), "formation_error": [d - dm[kk], phi - phim[kk]],
                "leader_term_estimate": truth[kk] + 0.01,
                "leader_term_true": [math.nan, math.nan],
                "commanded_speed": u, "commanded_yaw_rate": r[kk]}
    result = {"t": t, "poses": poses, "twists": twists, "commands": commands, "status": status,
              "lateral_error": a_all}
    return setup, result

"""Scheme ``tiny``, simulator side: a scenario -> sim_world Setup.

The leader drives a straight line at ``leader.speed`` (m/s) from the origin along x; the
followers are kinematic unicycles (:class:`sim_world.vehicles.Unicycle`) in a
:class:`sim_world.vehicles.PlanarWorld`. Scenario: ``leader: {name, speed}``, ``followers:
[{name, offset: [x, y], initial: [x, y, heading]}]`` (initial in map, m and rad).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_ctrl.params import validate_params
from sim_world.setup import Setup
from sim_world.vehicles import PlanarWorld, Unicycle

from tiny_scheme import SCHEME
from tiny_scheme.controller import PARAMETERS, controller_from_params


def build_setup(scenario: dict[str, Any], preset: str | None = None) -> Setup:
    """Setup of a ``tiny`` scenario (no presets; a well-formed scenario is assumed: the example
    checks nothing, so bad input shows up as an internal error of its builder)."""
    dt, t_start, t_end = float(scenario["dt"]), float(scenario["t_start"]), float(scenario["t_end"])
    lead = scenario.get("leader", {})
    name, speed = str(lead.get("name", "leader")), float(lead.get("speed", 0.5))
    followers = scenario["followers"]
    names = [str(f["name"]) for f in followers]
    init = np.array([[float(v) for v in f["initial"]] for f in followers])

    def leader(t: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([speed * t, 0.0, 0.0]), np.array([speed, 0.0, 0.0])

    def params(f: str) -> dict[str, Any]:
        off = followers[names.index(f)]["offset"]
        return validate_params(PARAMETERS, {"vehicle": f, "dt": dt,
                                            "spec.offset": [float(off[0]), float(off[1]), 0.0]})

    vehicles = [name] + names
    return Setup(scenario=scenario, scheme=SCHEME, dt=dt, t_start=t_start,
                 n_steps=int(round((t_end - t_start) / dt)), world_vehicles=vehicles,
                 follower_names=names, reference_names=[name],
                 make_world=lambda: PlanarWorld(vehicles, {name: leader}, names, Unicycle(), init,
                                                dt, t_start),
                 make_controller=lambda f: controller_from_params(params(f)),
                 controller_params=params)

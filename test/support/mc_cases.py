"""Monte-Carlo test cases shared by the in-process and the Dask tests."""

from __future__ import annotations

from sim_world import monte_carlo as mc
from sim_world.scenario import load_scenario


def short_v_shape(t_end: float) -> dict:
    """The V-shape scenario ending at ``t_end`` (s)."""
    sc = load_scenario("v_shape")
    sc["t_end"] = t_end
    return sc


def all_randomizations(runs: int) -> mc.MCConfig:
    """Every randomization active (mild enough to stay stable over a short run)."""
    return mc.MCConfig(runs=runs, seed=7, position_std=0.5, heading_std=0.02,
                       acceleration_scale=(0.7, 1.3), steering_scale=(0.7, 1.3),
                       noise_position_std=0.02, noise_yaw_std=0.003, delay_steps=(0, 3),
                       yaw_rate_lag=(0.0, 0.02), cornering_stiffness_scale=(0.8, 1.2))

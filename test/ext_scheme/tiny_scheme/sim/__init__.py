"""Scheme ``tiny``, simulator side: ``builder`` (scenario -> Setup) and ``scenarios/``."""

from __future__ import annotations

from sim_world.world_side import world_folder

WORLD = world_folder(__name__, "tiny")

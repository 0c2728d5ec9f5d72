"""The simulator's side of a formation scheme: :class:`WorldSide`.

A scheme is one folder on each side with the same name: ``formation_ctrl/schemes/<name>/`` (the
vehicle side, :class:`formation_ctrl.schemes.contract.Scheme`) and ``sim_world/schemes/<name>/``
whose ``__init__`` exposes ``WORLD``, a :class:`WorldSide` (usually :func:`world_folder`): the
world builder (scenario mapping -> :class:`~sim_world.setup.Setup`), the Monte-Carlo
perturbations it supports, the scenarios it ships, the scenario sections it reads and the
``formation-bench`` tasks it runs. The
simulator's registry (:mod:`sim_world.schemes`) pairs the two by name; another installed package
provides its world side in the ``sim_world.schemes`` entry-point group.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from sim_world.bench.declaration import BenchDeclaration
from sim_world.monte_carlo.hooks import MonteCarloHooks
from sim_world.setup import Setup

WorldBuilder = Callable[[dict[str, Any], "str | None"], Setup]
"""``build_setup(scenario, preset) -> Setup``: raises ScenarioError naming the field for bad
input; any other exception is a bug of the builder."""


@dataclass(frozen=True)
class WorldSide:
    """What the simulator needs of one scheme (see the module docstring)."""

    name: str                                            # the scheme's name
    build_setup: WorldBuilder
    perturbations: MonteCarloHooks | None = None         # None: the generic randomizations only
    scenario_dir: Path | None = None                     # scenarios shipped with the scheme
    scenario_sections: tuple[str, ...] | None = None     # top-level scenario keys it reads
    #   (besides name, scheme, description, dt, t_start, t_end, thresholds); None: not declared,
    #   unknown keys are then not refused
    bench: BenchDeclaration | None = None                # formation-bench tasks; None: each
    #   shipped scenario is a task of its own name (sim_world.bench.declaration)


def world_folder(package: str, name: str | None = None, **declared: Any) -> WorldSide:
    """The :class:`WorldSide` of a folder laid out by the convention: ``builder.py`` defines
    ``build_setup``; an optional ``perturbations.py`` defines ``HOOKS`` (the Monte-Carlo
    randomizations it applies); an optional ``scenarios/`` folder holds its scenarios.
    ``declared`` gives (or overrides) any other field (``scenario_sections``, ...).

    Args:
        package: the folder's package name (``__name__`` in its ``__init__``).
        name: the scheme's name (default: the folder's).
    """
    builder = importlib.import_module(f"{package}.builder")
    folder = Path(sys.modules[package].__file__).parent
    hooks = (importlib.import_module(f"{package}.perturbations").HOOKS
             if importlib.util.find_spec(f"{package}.perturbations") else None)
    fields: dict[str, Any] = {
        "build_setup": builder.build_setup, "perturbations": hooks,
        "scenario_dir": folder / "scenarios" if (folder / "scenarios").is_dir() else None}
    return WorldSide(name=name or package.rpartition(".")[2], **{**fields, **declared})

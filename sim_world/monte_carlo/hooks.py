"""What a scheme adds to the Monte-Carlo evaluation: :class:`MonteCarloHooks`.

A scheme's world side declares its hooks (``WorldSide.perturbations``, by convention the
``HOOKS`` of ``sim_world/schemes/<name>/perturbations.py``). Without hooks a scheme runs with
the generic randomizations only (:data:`GENERIC`: sensor noise and measurement delay, applied to
any controller). A randomization the user sets explicitly that the scheme does not apply is an
error naming it (:func:`sim_world.monte_carlo.runner.check_support`); one that is only active by
default is a note.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from sim_world.monte_carlo.config import RANDOMIZATION_FIELDS, MCConfig, yaml_path
from sim_world.monte_carlo.variants import Variants

GENERIC = frozenset({"sensor_noise", "delay"})
"""Randomization kinds every scheme supports (applied by the generic looped runner)."""
GENERIC_FIELDS = frozenset(f for kind in GENERIC for f in RANDOMIZATION_FIELDS[kind])

Progress = Callable[[float], None]
"""Called with the number of units (time steps or runs) just completed (runs can be
fractional on a cluster: a chunk's share as it advances)."""
VariantScenario = Callable[[dict, Any, Variants, int], dict]
"""``(scenario, nominal setup, variants, run i) -> scenario mapping of run i``."""
VariantSetup = Callable[[Any, Variants, int], Any]
"""``(setup of run i, variants, run i) -> setup`` (e.g. another follower vehicle model)."""
BatchMemory = Callable[[Any, MCConfig], tuple[float, float]]
"""``(setup, cfg) -> (bytes, bytes per time step)`` one run takes in a batch of the batched
runner: its state (controller rows, noise, delay history, step temporaries) and what is kept
per time step (e.g. leader samples, error series). See :mod:`sim_world.monte_carlo.memory`."""


@dataclass(frozen=True)
class MonteCarloHooks:
    """The scheme-specific decisions of a Monte-Carlo evaluation.

    Attributes:
        randomizations: what the scheme applies besides :data:`GENERIC`: kinds
            (``"initial_pose"``, ``"maneuver"``, ``"model"``) or single fields by YAML path
            (``"maneuver.steering_scale"``).
        variant_scenario: builds the scenario of run i (initial pose, maneuver, model draws).
        variant_setup: adjusts the built setup of run i (applied after ``variant_scenario``).
        batched_runner: steps all runs at once,
            ``(setup, cfg, variants, progress, record) -> dict`` like
            :func:`sim_world.monte_carlo.runner.run_batched`; None: looped only.
        can_batch: whether ``batched_runner`` applies to a setup.
        batch_memory: the memory one run takes in a batch of ``batched_runner`` (bytes, and
            bytes per time step; None: a generic estimate).
        true_error: position error from the truth poses (distance-bearing formation, see
            :func:`~sim_world.monte_carlo.metrics.run_metrics`) instead of the controllers'
            ``status.position_error``.
        notes: extra notes on how the scheme applies an active configuration.
    """

    randomizations: frozenset[str] = frozenset()
    variant_scenario: VariantScenario | None = None
    variant_setup: VariantSetup | None = None
    batched_runner: Callable[..., dict[str, Any]] | None = None
    can_batch: Callable[[Any], bool] = lambda setup: True
    batch_memory: BatchMemory | None = None
    true_error: bool = False
    notes: Callable[[MCConfig], list[str]] = lambda cfg: []

    def __post_init__(self) -> None:
        known = {k for k in RANDOMIZATION_FIELDS if k not in GENERIC}
        known |= {yaml_path(f) for k in known for f in RANDOMIZATION_FIELDS[k]}
        bad = sorted(set(self.randomizations) - known)
        if bad:
            raise ValueError(f"MonteCarloHooks.randomizations: unknown {', '.join(bad)}; "
                             f"known: {', '.join(sorted(known))}")

    def own_fields(self) -> set[str]:
        """The :class:`MCConfig` fields the scheme applies itself (``randomizations``)."""
        return {f for kind, fields in RANDOMIZATION_FIELDS.items() for f in fields
                if kind in self.randomizations or yaml_path(f) in self.randomizations}

    def supported_fields(self) -> set[str]:
        """The :class:`MCConfig` fields this scheme applies (generic ones included)."""
        return self.own_fields() | GENERIC_FIELDS

    def supported_names(self) -> list[str]:
        """What the scheme applies, sorted: a kind when all its fields, else the YAML paths."""
        fields = self.supported_fields()
        out = []
        for kind, fs in RANDOMIZATION_FIELDS.items():
            if set(fs) <= fields:
                out.append(kind)
            else:
                out += [yaml_path(f) for f in fs if f in fields]
        return sorted(out)

    def supported(self) -> frozenset[str]:
        """The randomization kinds this scheme applies, at least in part."""
        fields = self.supported_fields()
        return frozenset(k for k, fs in RANDOMIZATION_FIELDS.items() if set(fs) & fields)


NO_HOOKS = MonteCarloHooks()

"""Monte-Carlo execution: the runs of a configuration, batched or looped.

* batched (:func:`run_batched`): the scheme's hooks step all runs at once
  (``MonteCarloHooks.batched_runner``).
* looped (:func:`run_looped`, any scheme): each variant's Setup (:func:`variant_setup`) runs
  through :func:`sim_world.offline.run_offline`; sensor noise and delay wrap the controllers,
  the other randomizations come from the scheme's hooks (:func:`hooks_for`, the world side's
  perturbations).

:func:`sim_world.monte_carlo.study.monte_carlo` runs a whole configuration, in this process or
in chunks of runs on a Dask cluster (:mod:`sim_world.monte_carlo.cluster`), the chunks sized
to the memory (:mod:`sim_world.monte_carlo.memory`); same numbers.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from sim_world.monte_carlo.config import RANDOMIZATION_FIELDS, MCConfig, MCConfigError, yaml_path
from sim_world.monte_carlo.hooks import NO_HOOKS, MonteCarloHooks, Progress
from sim_world.monte_carlo.memory import MemoryEstimate, estimate_with
from sim_world.monte_carlo.metrics import run_metrics
from sim_world.monte_carlo.variants import MeasuredController, Variants, noise_generator, sample_variants
from sim_world.offline import run_offline
from sim_world.scenario import build_setup
from sim_world.schemes import SchemeError, get_world
from sim_world.setup import Setup


def hooks_for(scheme: str) -> MonteCarloHooks:
    """The Monte-Carlo hooks of a registered scheme (:data:`NO_HOOKS` when it has none).

    Raises:
        SchemeError: unknown scheme, or its ``perturbations`` are not a MonteCarloHooks.
    """
    hooks = get_world(scheme).perturbations
    if hooks is None:
        return NO_HOOKS
    if not isinstance(hooks, MonteCarloHooks):
        raise SchemeError(f"scheme {scheme!r}: perturbations {hooks!r} is not a "
                          "sim_world.monte_carlo.MonteCarloHooks")
    return hooks


def estimate_memory(setup: Setup, cfg: MCConfig, batched: bool) -> MemoryEstimate:
    """The memory ``cfg.runs`` runs of ``setup`` need (:func:`sim_world.monte_carlo.memory.
    estimate_with` the scheme's hooks)."""
    return estimate_with(hooks_for(setup.scenario["scheme"]), setup, cfg, batched)


def supported(scheme: str) -> frozenset[str]:
    """Randomization kinds available for a scheme (at least in part)."""
    return hooks_for(scheme).supported()


def check_support(scheme: str, cfg: MCConfig) -> list[str]:
    """Notes on the active randomizations a scheme does not apply, plus the scheme's notes.

    Raises:
        MCConfigError: such a randomization was set explicitly in the configuration (the
            message names its fields and what the scheme supports).
    """
    hooks = hooks_for(scheme)
    ok = hooks.supported_fields()
    active = cfg.active_fields()
    notes, asked = [], []
    for kind, fields in RANDOMIZATION_FIELDS.items():
        missing = [f for f in fields if f in active and f not in ok]
        asked += [yaml_path(f) for f in missing if f in cfg.explicit]
        if missing and not set(fields) & ok:
            notes.append(f"{kind} randomization not supported for scheme {scheme}: not applied")
        elif missing:
            notes += [f"{yaml_path(f)} randomization not supported for scheme {scheme}: "
                      f"not applied" for f in missing]
    if asked:
        names = ", ".join(repr(a) for a in asked)
        raise MCConfigError(f"randomization {names} is not supported for scheme '{scheme}'; "
                            f"supported: {', '.join(hooks.supported_names())}")
    return notes + list(hooks.notes(cfg))


# --------------------------------------------------------------------------------------------
# batched execution
# --------------------------------------------------------------------------------------------

def can_batch(setup: Setup) -> bool:
    """True when :func:`run_batched` applies (the scheme's hooks have a batched runner that
    accepts this setup)."""
    hooks = hooks_for(setup.scenario["scheme"])
    return hooks.batched_runner is not None and hooks.can_batch(setup)


def run_batched(setup: Setup, cfg: MCConfig, var: Variants | None = None,
                progress: Progress | None = None, record: bool = False) -> dict[str, Any]:
    """All variants stepped together by the scheme's batched runner.

    The loop order per step equals :func:`run_offline`; ``progress(1)`` after every time step.

    Returns:
        dict with ``t`` ``(K,)``, ``per_run`` (metric arrays ``(N,)``), ``worst_error``
        ``(K, N)`` (m) and, with ``record=True``, ``planar`` ``(K, N, n_vehicles, 3)`` and
        ``commands`` ``(K, N, n_f, 2)`` [u, r].

    Raises:
        ValueError: the scheme has no batched runner for this setup.
    """
    if not can_batch(setup):
        raise ValueError(f"scheme {setup.scenario['scheme']!r}: no batched Monte-Carlo runner "
                         f"for this setup (use run_looped)")
    var = var or sample_variants(cfg, len(setup.follower_names))
    runner = hooks_for(setup.scenario["scheme"]).batched_runner
    return runner(setup, cfg, var, progress, record)


# --------------------------------------------------------------------------------------------
# looped execution (any scheme)
# --------------------------------------------------------------------------------------------

def variant_setup(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, var: Variants, i: int,
                  preset: str | None = None) -> tuple[Setup, bool]:
    """The Setup of run i (for :func:`run_offline`) and whether its controllers are wrapped
    (then run it with ``fast=False``: one runtime per follower)."""
    hooks = hooks_for(scenario["scheme"])
    vs = setup
    if hooks.variant_scenario is not None and cfg.active_fields() & hooks.own_fields():
        vs = build_setup(hooks.variant_scenario(scenario, setup, var, i), preset)
    if hooks.variant_setup is not None:
        vs = hooks.variant_setup(vs, var, i)
    noise_on = cfg.noise_position_std > 0 or cfg.noise_yaw_std > 0
    delay = int(var.delay[i])
    if not noise_on and delay == 0:
        return vs, False
    nf, nr = len(vs.follower_names), len(vs.reference_names)
    noise = None
    if noise_on:
        scale = np.array([cfg.noise_position_std, cfg.noise_position_std, cfg.noise_yaw_std])
        noise = noise_generator(cfg.seed, int(var.ids[i])).standard_normal((vs.n_steps + 1, nf, nr + 1, 3))
        noise *= scale
    base = vs.make_controller
    index = {nm: j for j, nm in enumerate(vs.follower_names)}
    return dataclasses.replace(vs, make_controller=lambda nm: MeasuredController(
        base(nm), index[nm], noise, delay, vs.t_start, vs.dt,
        noisy_references=vs.reference_source is None)), True


def run_looped(scenario: dict[str, Any], setup: Setup, cfg: MCConfig,
               var: Variants | None = None, preset: str | None = None,
               progress: Progress | None = None,
               keep_runs: bool = False) -> dict[str, Any]:
    """Run every variant with :func:`run_offline` one by one (any scheme).

    Args:
        scenario: the scenario mapping ``setup`` was built from (with any overrides applied).
        keep_runs: also return the :func:`run_offline` results (memory!).

    Returns:
        dict with ``per_run`` (metric arrays ``(N,)``) and, optionally, ``runs``.
    """
    var = var or sample_variants(cfg, len(setup.follower_names))
    true_error = hooks_for(scenario["scheme"]).true_error
    rows, runs = [], []
    for i in range(var.n):
        vs, wrapped = variant_setup(scenario, setup, cfg, var, i, preset)
        run = run_offline(vs, fast=not wrapped)
        rows.append(run_metrics(run, cfg, true_error))
        if keep_runs:
            runs.append(run)
        if progress is not None:
            progress(1)
    per_run = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    out: dict[str, Any] = {"per_run": per_run}
    if keep_runs:
        out["runs"] = runs
    return out

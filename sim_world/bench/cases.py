"""One benchmark run: a case's task by one scheme and preset, for one seed, offline.

The disturbances go through the simulator's own mechanisms (:mod:`sim_world.bench.suite` names
their fields):

* ``none``: :func:`sim_world.offline.run_offline` (the batched path where the scheme has one).
* ``pose_noise`` / ``delay``: the Monte-Carlo measurement (:func:`sim_world.monte_carlo.runner.
  variant_setup`: noise on every pose a follower sees, the poses ``steps`` steps old).
* ``link``: :func:`sim_world.offline.run_over_link` (delayed, lossy link of every follower,
  delay compensation on, as the node runs).
* ``leader_lost``: ``run_over_link`` with an :class:`~sim_world.offline.Outage` of the
  reference poses of every follower for ``duration`` s.
* ``follower_restart``: that follower's process gone for ``duration`` s (an outage of all its
  streams) and its controller new afterwards (nothing learned kept).
* ``slot_change``: at ``t`` the follower's slot is scaled by ``scale`` through a runtime
  parameter update (``spec.distance`` / ``spec.offset``, checked as the node checks it).
* ``late_join``: the follower's process starts at ``t`` (an outage from the start).

Seed i is run i of the Monte-Carlo draws of the suite's ``randomize`` settings (the initial
poses where the scheme's hooks apply them) and of the noise. A leader recording is synthesized
(:func:`sim_world.leader_recordings.make_recording`) into a cache directory and replayed as the
scenario's ``leader.recording``.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from formation_ctrl.params import check_update
from formation_ctrl.schemes.contract import ControllerWrapper
from formation_ctrl.vehicle_class import load_vehicle_class
from sim_world.bench.suite import Case
from sim_world.leader_recordings import make_recording, write_recording
from sim_world.monte_carlo.config import config_from_dict, zero_config
from sim_world.monte_carlo.runner import variant_setup
from sim_world.monte_carlo.variants import sample_variants
from sim_world.offline import Outage, run_offline, run_over_link
from sim_world.recorded_leader import recording_overrides
from sim_world.scenario import build_setup, load_scenario
from sim_world.schemes import get_world
from sim_world.setup import Setup

RECORDING_CACHE = Path(tempfile.gettempdir()) / "formation_bench_recordings"


@dataclasses.dataclass
class Run:
    """A finished run: its setup, the offline series and the CPU time it took (s)."""

    setup: Setup
    series: dict[str, Any]
    cpu_s: float
    notes: list[str]


class SlotChange(ControllerWrapper):
    """Wraps a follower's controller: at scenario time ``t`` (s) its slot is scaled by
    ``scale`` through :meth:`update_params` (only runtime parameters, as the node allows)."""

    def __init__(self, inner: Any, params: Mapping[str, Any], scheme: Any, t: float,
                 scale: float) -> None:
        self.inner, self.t = inner, t
        self.changed = {k: (np.asarray(params[k], float) * scale).tolist()
                        if isinstance(params[k], (list, tuple)) else float(params[k]) * scale
                        for k in ("spec.distance", "spec.offset") if k in params}
        check_update(scheme.parameters, dict(params), self.changed)
        self.done = False

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             **kw: Any) -> np.ndarray:
        if not self.done and t >= self.t - 1e-9:
            self.inner.update_params(dict(self.changed))
            self.done = True
        return self.inner.step(t, reference_poses, own_pose, **kw)


class Restarted(SlotChange):
    """Wraps a follower's controller: from scenario time ``t`` (s) on, a new one (the process
    restarted: nothing learned kept)."""

    def __init__(self, make: Any, t: float) -> None:
        self.inner, self.make, self.t, self.done = make(), make, t, False

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             **kw: Any) -> np.ndarray:
        if not self.done and t >= self.t - 1e-9:
            self.inner, self.done = self.make(), True
        return self.inner.step(t, reference_poses, own_pose, **kw)


def recording_bag(spec: Mapping[str, Any], cache: Path = RECORDING_CACHE) -> Path:
    """The bag of a synthetic leader recording (made once per spec into ``cache``)."""
    gaps = tuple((float(a), float(b)) for a, b in spec.get("gaps") or ())
    key = "_".join(str(spec.get(k)) for k in ("vehicle_class", "regime", "rate", "seed",
                                             "duration")) + "".join(f"_g{a}-{b}" for a, b in gaps)
    path = cache / key.replace("/", "-")
    if not (path / "metadata.yaml").is_file():
        cls = load_vehicle_class(spec["vehicle_class"])
        rec = make_recording(cls, spec["regime"], spec.get("rate"), int(spec.get("seed") or 0),
                             gaps=gaps, duration=spec.get("duration"))
        cache.mkdir(parents=True, exist_ok=True)
        tmp = cache / f".{key}.{os.getpid()}"
        write_recording(rec, tmp)
        try:
            os.rename(tmp, path)
        except OSError:                                   # made meanwhile by another worker
            pass
    return path


def _follower(setup: Setup, which: int | str) -> str:
    names = list(setup.follower_names)
    if isinstance(which, str):
        if which not in names:
            raise ValueError(f"no follower {which!r}; followers: {', '.join(names)}")
        return which
    if not -len(names) <= which < len(names):
        raise ValueError(f"follower index {which} out of range ({len(names)} followers)")
    return names[which]


def case_setup(case: Case, scenario_name: str, preset: str | None
               ) -> tuple[dict[str, Any], Setup]:
    """The scenario mapping and nominal Setup of a case for one scheme's scenario."""
    scenario = load_scenario(scenario_name)
    overrides: dict[str, Any] = {}
    if case.leader_recording is not None:
        bag = recording_bag(case.leader_recording)
        overrides = recording_overrides(scenario, bag, None, t_end=case.t_end,
                                        sections=get_world(scenario["scheme"]).scenario_sections)
    if case.t_end is not None:
        overrides["t_end"] = case.t_end
    scenario = {**scenario, **overrides}
    return scenario, build_setup(scenario, preset)


def run_case(case: Case, scenario_name: str, preset: str | None, seed: int,
             randomize: Mapping[str, Any]) -> Run:
    """Run one case offline for one seed (module docstring)."""
    scenario, setup = case_setup(case, scenario_name, preset)
    d = case.disturbance
    own = case.randomize if case.randomize is not None else randomize
    mc: dict[str, Any] = {**own, "runs": seed + 1, "seed": 0}
    if case.kind == "pose_noise":
        mc["sensor_noise"] = {"position_std": d["position_std"], "yaw_std": d["yaw_std"]}
    if case.kind == "delay":
        mc["delay"] = {"steps": [d["steps"], d["steps"]]}
    cfg = dataclasses.replace(config_from_dict(mc, "suite randomize", zero_config()),
                              explicit=frozenset())
    var = sample_variants(cfg, len(setup.follower_names))
    setup, wrapped = variant_setup(scenario, setup, cfg, var, seed, preset)
    notes: list[str] = []
    outages: list[Outage] = []
    if case.kind in ("follower_restart", "slot_change", "late_join"):
        name = _follower(setup, d["follower"])
        base = setup.make_controller
        if case.kind == "slot_change":
            params = setup.controller_params(name)
            make = lambda f: SlotChange(base(f), params, setup.scheme, d["t"], d["scale"]) \
                if f == name else base(f)                                  # noqa: E731
        elif case.kind == "follower_restart":
            make = lambda f: Restarted(lambda: base(f), d["t"] + d["duration"]) \
                if f == name else base(f)                                  # noqa: E731
            outages.append(Outage(d["t"], d["duration"], "all", (name,)))
        else:
            make = base
            outages.append(Outage(setup.t_start, d["t"] - setup.t_start, "all", (name,)))
        setup = dataclasses.replace(setup, make_controller=make)
        wrapped = True
    if case.kind == "leader_lost":
        outages.append(Outage(d["t"], d["duration"], "references"))
    cpu = time.process_time()
    if case.kind == "link":
        series = run_over_link(setup, d["down_steps"], d["up_steps"], d["loss"], seed=seed)
    elif outages:
        series = run_over_link(setup, 0, 0, outages=outages, seed=seed)
    else:
        series = run_offline(setup, fast=not wrapped)
    return Run(setup, series, time.process_time() - cpu, notes)

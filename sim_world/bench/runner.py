"""The plan of a suite and its runs: which scheme runs which case, in this process or on Dask.

* :func:`plan`: every registered scheme with a world side (this package's and the entry points')
  runs every case whose task it declares, under a disturbance it declares
  (:meth:`~sim_world.bench.declaration.BenchDeclaration.refusal`), one column (*entrant*) per
  preset; a case no scheme runs stays in the report with that reason.
* :func:`run_one`: one (cell, seed) run and its metrics; whatever fails (a scheme that raises,
  a scenario it cannot build) is the run's ``error``, one line, never raised.
* :func:`execute`: the runs in this process (``workers=0``) or as tasks on the Dask cluster of
  ``formation-mc`` (:mod:`sim_world.monte_carlo.cluster`: a loopback ``LocalCluster`` or a
  scheduler's address), gathered as they complete.
* :func:`aggregate`: per cell, each metric's mean and spread (max - min) over the seeds;
  passed when every seed passed its gates.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass
from typing import Any, Callable

from sim_world.bench.cases import run_case
from sim_world.bench.cell_metrics import run_metrics
from sim_world.bench.declaration import declaration_of
from sim_world.bench.suite import Case, Suite, auto_cases
from sim_world.schemes import SchemeError, worlds

SUMMARY_METRICS = ("iae", "rms", "p95", "max", "settle_0.1", "settle_0.01", "min_separation",
                   "separation_violations", "effort", "limit_violations", "trips", "missed",
                   "cpu_us")


@dataclass(frozen=True)
class Cell:
    """One scheme/preset on one case."""

    case: Case
    scheme: str
    preset: str | None
    scenario: str

    @property
    def entrant(self) -> str:
        """The column: ``scheme`` or ``scheme:preset``."""
        return self.scheme if self.preset is None else f"{self.scheme}:{self.preset}"


@dataclass
class Plan:
    """The cells of a suite and the cases no scheme runs (case name -> reasons)."""

    cells: list[Cell]
    unrun: dict[str, list[str]]


def plan(suite: Suite, only: list[str] | None = None) -> Plan:
    """The cells of ``suite`` for every simulated scheme (``only``: these schemes).

    Raises:
        SchemeError: a name of ``only`` is not a simulated scheme, or the registry is broken.
    """
    known = worlds()
    if only:
        bad = [s for s in only if s not in known]
        if bad:
            raise SchemeError(f"unknown scheme {', '.join(map(repr, bad))}; simulated schemes: "
                              f"{', '.join(known)}")
    decls = {n: declaration_of(w.bench, w.scenario_dir) for n, w in known.items()
             if not only or n in only}
    tasks: dict[str, list[str]] = {}
    for n, d in decls.items():
        for t in d.tasks:
            tasks.setdefault(t, []).append(n)
    auto_cases(suite, tasks)
    cells, unrun = [], {}
    for case in suite.cases():
        reasons = []
        before = len(cells)
        for n, d in decls.items():
            why = d.refusal(case.task, case.kind, case.leader_recording is not None)
            if why is not None:
                if case.task in d.tasks:
                    reasons.append(f"{n}: {why}")
                continue
            task = d.tasks[case.task]
            cells += [Cell(case, n, p, task.scenario) for p in task.presets]
        if len(cells) == before:
            unrun[case.name] = reasons or [f"no scheme declares task {case.task!r}"]
    return Plan(cells, unrun)


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or "(no message)"
    return f"{type(err).__name__}: {text}"


def run_one(cell: Cell, seed: int, randomize: dict[str, Any]) -> dict[str, Any]:
    """The metrics of one seed of a cell, or ``{"error": one line}``."""
    try:
        run = run_case(cell.case, cell.scenario, cell.preset, seed, randomize)
        out = run_metrics(cell.case, run.setup, run.series, run.cpu_s, cell.preset)
        out["notes"] = run.notes
    except Exception as err:          # a scheme's bug is the cell's failure, not the bench's
        return {"seed": seed, "error": _one_line(err)}
    out["seed"] = seed
    return out


Progress = Callable[[int, int, str], None]
"""Called with (runs done, runs in all, the label of the run just done)."""


def execute(cells: list[Cell], seeds: int, randomize: dict[str, Any], client: Any = None,
            progress: Progress | None = None) -> dict[tuple[int, int], dict[str, Any]]:
    """Every (cell index, seed) run: in this process (``client`` None) or as Dask tasks of
    ``client`` (gathered with ``distributed.as_completed``)."""
    jobs = [(i, s) for i in range(len(cells)) for s in range(seeds)]
    out: dict[tuple[int, int], dict[str, Any]] = {}

    def done(key: tuple[int, int], result: dict[str, Any]) -> None:
        out[key] = result
        if progress is not None:
            progress(len(out), len(jobs), f"{cells[key[0]].case.name} {cells[key[0]].entrant}")

    if client is None:
        for i, s in jobs:
            done((i, s), run_one(cells[i], s, randomize))
        return out
    from distributed import as_completed

    futures = {client.submit(run_one, cells[i], s, randomize, pure=False,
                             key=f"bench-{i}-{s}-{time.monotonic_ns()}"): (i, s)
               for i, s in jobs}
    for fut in as_completed(futures, loop=client.loop):
        try:
            result = fut.result()
        except Exception as err:
            result = {"seed": futures[fut][1], "error": _one_line(err)}
        done(futures[fut], result)
    return out


def _stats(values: list[Any]) -> dict[str, Any]:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if len(vals) < len(values) or not vals:
        return {"mean": None, "min": None, "max": None, "spread": None, "n": len(vals)}
    return {"mean": statistics.fmean(vals), "min": min(vals), "max": max(vals),
            "spread": max(vals) - min(vals), "n": len(vals)}


def aggregate(cell: Cell, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """A cell's report entry from its runs (module docstring)."""
    errors = [r for r in runs if "error" in r]
    base = {"case": cell.case.name, "section": cell.case.section, "entrant": cell.entrant,
            "scheme": cell.scheme, "preset": cell.preset, "scenario": cell.scenario}
    if errors:
        return {**base, "passed": False, "error": f"seed {errors[0]['seed']}: "
                f"{errors[0]['error']}", "runs": [{k: v for k, v in r.items() if k != "series"}
                                                 for r in runs]}
    gates: dict[str, dict[str, Any]] = {}
    for r in runs:
        for c in r["checks"]:
            g = gates.setdefault(c["name"], {"op": c["op"], "limit": c["limit"], "values": [],
                                             "passed": True})
            g["values"].append(c["value"])
            g["passed"] = g["passed"] and c["passed"]
    for g in gates.values():
        g.update(_stats(g.pop("values")))
    return {**base, "passed": all(r["passed"] for r in runs), "error": None,
            "window": runs[0]["window"],
            "metrics": {m: _stats([r[m] for r in runs]) for m in SUMMARY_METRICS},
            "gates": gates,
            "runs": [{k: v for k, v in r.items() if k not in ("series", "checks")}
                     for r in runs],
            "series": runs[0]["series"]}

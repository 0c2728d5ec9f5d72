"""``formation-bench``: every registered scheme on every case of a suite it declares, one report.

Runs offline, each (cell, seed) a task on the Dask cluster of ``formation-mc`` (a loopback
``LocalCluster`` of one worker per core by default, ``--scheduler`` for a running one,
``--workers 0`` in this process); writes ``report.json``, ``report.md``, ``case_*.png`` and
``summary.png`` into ``--out``. Exit 0 when the report is written (failed gates and failed
cells are results, in the report), 1 on a gate regression against ``--compare OLD.json``,
2 for bad input (one line), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from sim_world.cli.exits import CommandError, run_command

PROG = "formation-bench"



def build_parser() -> argparse.ArgumentParser:
    """The command line (``--help``)."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--suite", default="standard",
                   help="shipped suite name (standard, quick) or a suite YAML file")
    p.add_argument("--case", action="append", default=[], metavar="NAME",
                   help="run only this case or section (repeatable)")
    p.add_argument("--scheme", action="append", default=[], metavar="NAME",
                   help="run only this scheme (repeatable)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per cell (default: the suite's)")
    p.add_argument("--out", default=None,
                   help="report directory (default results/bench_<suite>_<time>)")
    p.add_argument("--workers", type=int, default=None,
                   help="local Dask workers (default one per core; 0: in this process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler (tcp://host:8786) instead of a local cluster")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S")
    p.add_argument("--compare", default=None, metavar="OLD.json",
                   help="compare with an earlier report.json; exit 1 on a gate regression")
    p.add_argument("--dds", action="store_true",
                   help="confirm every undisturbed cell once over DDS in lockstep")
    p.add_argument("--list", action="store_true", help="print the plan (cells) and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _versions() -> dict[str, Any]:
    import numpy

    import formation_ctrl

    root = Path(formation_ctrl.__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", ""
    return {"formation_ctrl": formation_ctrl.__version__,
            "commit": (commit + ("+dirty" if dirty else "")) or None,
            "python": platform.python_version(), "numpy": numpy.__version__}


def _client(args: argparse.Namespace) -> Any:
    from sim_world.monte_carlo import cluster

    try:
        if args.scheduler:
            return cluster.connect(args.scheduler, args.connect_timeout)
        workers = (os.cpu_count() or 1) if args.workers is None else args.workers
        if workers <= 0:
            return None
        return cluster.local_cluster(workers)
    except cluster.ClusterError as err:
        raise CommandError(f"{'--scheduler: ' if args.scheduler else ''}{err}") from None


def _where(args: argparse.Namespace, client: Any) -> str:
    if client is None:
        return "this process"
    if args.scheduler:
        return f"the Dask scheduler {args.scheduler}"
    return f"a local Dask cluster of {len(client.scheduler_info()['workers'])} worker(s)"


def _progress(args: argparse.Namespace) -> tuple[Any, Any]:
    if args.quiet:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=0, unit="run", file=sys.stderr, dynamic_ncols=True)

    def update(done: int, total: int, label: str) -> None:
        bar.total = total
        bar.n = done
        bar.set_postfix_str(label[:40])
        bar.refresh()

    return bar, update


def _report(args: argparse.Namespace, suite: Any, plan: Any, results: dict, seeds: int,
            wall: float, where: str, argv: list[str]) -> dict[str, Any]:
    from sim_world.bench.runner import aggregate
    from sim_world.schemes import worlds

    cells = [aggregate(c, [results[(i, s)] for s in range(seeds)])
             for i, c in enumerate(plan.cells)]
    n = len(plan.cells) * seeds
    return {
        "suite": {"name": suite.name, "version": suite.version, "path": str(suite.path),
                  "description": suite.description, "randomize": suite.randomize},
        "command": " ".join([PROG] + [shlex.quote(a) for a in argv]),
        "versions": _versions(), "seeds": seeds,
        "schemes": {n_: str(w.scenario_dir) if w.scenario_dir else None
                    for n_, w in worlds().items()},
        "sections": [{"name": s.name, "description": s.description} for s in suite.sections],
        "cases": [c.as_dict() for c in suite.cases()],
        "unrun": plan.unrun, "cells": cells,
        "timing": {"wall_s": wall, "runs": n, "runs_per_s": n / wall if wall > 0 else 0.0,
                   "where": where},
    }


def _run(args: argparse.Namespace, argv: list[str]) -> int:
    from sim_world.bench import runner
    from sim_world.bench.suite import SuiteError, load_suite, select_cases
    from sim_world.schemes import SchemeError

    try:
        suite = load_suite(args.suite)
        plan = runner.plan(suite, args.scheme or None)
        if args.case:
            select_cases(suite, args.case)
            plan = runner.Plan([c for c in plan.cells if c.case in suite.cases()],
                               {k: v for k, v in plan.unrun.items()
                                if k in {c.name for c in suite.cases()}})
        old = json.loads(Path(args.compare).read_text()) if args.compare else None
    except (SuiteError, SchemeError) as err:
        raise CommandError(str(err)) from None
    except (OSError, ValueError) as err:
        raise CommandError(f"--compare {args.compare}: cannot read it: {err}") from None
    if args.seeds is not None and not 1 <= args.seeds <= 1000:
        raise CommandError(f"--seeds {args.seeds}: expected 1..1000")
    seeds = args.seeds or suite.seeds
    if args.list:
        for c in plan.cells:
            print(f"{c.case.section:14s} {c.case.name:32s} {c.entrant:34s} {c.scenario}")
        for name, why in plan.unrun.items():
            print(f"{'':14s} {name:32s} not run: {'; '.join(why)}")
        return 0
    out = Path(args.out) if args.out else Path("results") / \
        f"bench_{suite.name}_{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CommandError(f"--out {out}: {err.strerror}") from None
    for name, why in plan.unrun.items():
        print(f"{PROG}: case {name}: not run: {'; '.join(why)}", file=sys.stderr)
    t0 = time.perf_counter()
    client = _client(args) if plan.cells else None
    where = _where(args, client)
    print(f"{PROG}: suite {suite.name}: {len(plan.cells)} cell(s) x {seeds} seed(s) on {where}",
          file=sys.stderr, flush=True)
    bar, update = _progress(args)
    try:
        results = runner.execute(plan.cells, seeds, suite.randomize, client, update)
    except KeyboardInterrupt:
        from sim_world.monte_carlo import cluster

        if client is not None and not args.scheduler:
            cluster.abort_local_workers(client)
            os._exit(130)
        raise
    finally:
        if bar is not None:
            bar.close()
    if client is not None:
        from sim_world.monte_carlo import cluster

        cluster.close_client(client)
    report = _report(args, suite, plan, results, seeds, time.perf_counter() - t0, where, argv)
    if args.dds:
        from sim_world.bench.dds import confirm, confirmable

        report["dds"] = [confirm(c, out / "dds_bags") for c in plan.cells if confirmable(c)]
    return _write(report, out, old)


def _write(report: dict[str, Any], out: Path, old: Any) -> int:
    from sim_world.bench.compare import compare
    from sim_world.bench.figures import case_figures, summary_figure
    from sim_world.bench.report import markdown, write_atomic, write_json

    write_json(report, out / "report.json")
    write_atomic(out / "report.md", markdown(report))
    case_figures(report, out)
    summary_figure(report, out)
    cells = report["cells"]
    t = report["timing"]
    print(f"{PROG}: {sum(c['passed'] for c in cells)} of {len(cells)} cell(s) passed their "
          f"gates, {sum(bool(c.get('error')) for c in cells)} failed to run; {t['runs']} runs "
          f"in {t['wall_s']:.1f} s ({t['runs_per_s']:.2f} runs/s)")
    for d in report.get("dds") or []:
        print(f"{PROG}: DDS lockstep {d['case']} {d['entrant']}: {d['result']}")
    print(f"report: {out / 'report.md'}")
    if old is None:
        return 0
    lines, regressions = compare(old, report)
    for line in lines + regressions:
        print(line)
    if not lines and not regressions:
        print(f"{PROG}: no change beyond the seed spread")
    return 1 if regressions else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point (module docstring for the exit codes)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    return run_command(PROG, lambda: _run(args, argv))


if __name__ == "__main__":
    sys.exit(main())

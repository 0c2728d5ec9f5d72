"""``formation-mc SCENARIO``: Monte-Carlo evaluation of a scenario over N randomized variants.

Runs offline (ROS-free, :mod:`sim_world.monte_carlo`): scenarios of a scheme whose Monte-Carlo
hooks have a batched runner are stepped many runs at once; other schemes, or ``--loop``, run the
variants one by one through the offline simulator. The runs go in a few large chunks to a Dask
cluster: a LocalCluster of ``--workers`` processes on 127.0.0.1 (default one per core), or an
existing scheduler (``--scheduler tcp://host:8786``); ``--workers 0`` runs everything in this
process (no Dask). Same numbers for the same seed either way. Which randomizations a scheme
applies is the scheme's (``--help`` lists them); one set in the configuration that the scheme
does not apply is an error. The memory the runs need is estimated before anything starts
(:mod:`sim_world.monte_carlo.memory`): the chunks are sized to fit the workers'
memory (``--worker-memory``), so any number of runs whose per-run results fit here runs chunk by
chunk; one whose results do not fit is refused with the estimate. Prints a table of the
distributions (median, p95, worst), writes ``report.json`` with every figure and per-run value
(up to :data:`PER_RUN_JSON_LIMIT` runs; beyond, the per-run values go to ``per_run.npz``) and
PNG histograms to ``--out``. Exit code 0 = ran, 2 = bad input, runs that do not fit, a failed
chunk or an unusable cluster (one-line reason on stderr), 130 = interrupted (Ctrl-C, at any
moment: the local workers are stopped at once and the process ends within a second).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from sim_world.cli.exits import CommandError, run_command

PER_RUN_JSON_LIMIT = 10_000
"""Runs up to which report.json holds the per-run values (beyond: per_run.npz)."""
JSON_BYTES_PER_RUN = 4400
"""Bytes the per-run values of one run take while report.json is written (measured 4.2 kB)."""

EPILOG = """configuration file (YAML; every field optional, defaults shown by --show-config):
  runs, seed, initial_pose: {position_std, heading_std}, maneuver: {acceleration_scale,
  steering_scale}, sensor_noise: {position_std, yaw_std}, delay: {steps}, model:
  {yaw_rate_lag, cornering_stiffness_scale}, metrics: {settle_threshold, t_steady, fail_error}
  ranges are [lo, hi] (uniform; a single number = fixed), stds are Gaussian.
  -n / --seed override the file.

examples:
  formation-mc v_shape -n 1000
  formation-mc v_shape -n 200 --config mc.yaml --out results/mc_v
  formation-mc v_shape -n 4 --t-end 3 --no-plots --workers 0   (in this process, no Dask)
  formation-mc v_shape -n 10000 --scheduler tcp://10.0.0.5:8786  (an existing Dask cluster)
  formation-mc v_shape -n 1000000 --t-end 5 --worker-memory 2GiB  (chunks of at most 1.2 GiB)
  formation-mc hexagon -n 20            (a scheme without a batched runner: looped)
"""



def _support_table() -> str:
    """One line per simulated scheme: the randomizations it applies, batched or looped."""
    from sim_world.monte_carlo.runner import hooks_for
    from sim_world.schemes import simulated_scheme_names

    lines = ["schemes (randomizations applied; execution):"]
    for name in simulated_scheme_names():
        try:
            hooks = hooks_for(name)
        except Exception as err:  # a broken third-party scheme must not break --help
            lines.append(f"  {name}: hooks unavailable ({type(err).__name__}: {err})")
            continue
        mode = "batched" if hooks.batched_runner is not None else "looped"
        lines.append(f"  {name}: {', '.join(hooks.supported_names())}; {mode}")
    return "\n".join(lines) + "\n"


class _Parser(argparse.ArgumentParser):
    """Appends the schemes' Monte-Carlo support to --help (loaded only then)."""

    def format_help(self) -> str:
        return super().format_help() + "\n" + _support_table()


def build_parser() -> argparse.ArgumentParser:
    """The argument parser."""
    p = _Parser(
        prog="formation-mc", description=__doc__.split("\n\n")[0].split(": ", 1)[1],
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="shipped scenario name (e.g. v_shape) or a .yaml path")
    p.add_argument("-n", "--runs", type=int, metavar="N", help="number of runs "
                   "(default: the config's runs, 1000 without a config)")
    p.add_argument("--seed", type=int, metavar="S", help="random seed (default config's, 0)")
    p.add_argument("--preset", metavar="P", help="controller preset of the scheme")
    p.add_argument("--config", metavar="FILE.yaml", help="randomization/metric configuration")
    p.add_argument("--out", metavar="DIR", help="output directory (default "
                   "results/mc_<scenario>_<YYYYmmdd-HHMMSS>/)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG histograms")
    p.add_argument("--loop", action="store_true", help="run the variants one by one through "
                   "run_offline even when the batched path is available")
    p.add_argument("--t-end", type=float, metavar="T", help="override the scenario's t_end (s)")
    p.add_argument("--workers", type=int, metavar="W",
                   help="worker processes of the local Dask cluster (127.0.0.1), each running "
                   "its chunk of runs; 0 = everything in this process, no Dask "
                   f"(default: one per core, {os.cpu_count() or 1} here)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster instead (e.g. tcp://host:8786; its "
                   "workers need this package installed)")
    p.add_argument("--chunks", type=int, metavar="C", help="chunks the runs are split into on "
                   "the cluster "
                   "(default: one per worker thread, more when a chunk would not fit a "
                   "worker's memory; fewer, larger chunks batch better)")
    p.add_argument("--worker-memory", metavar="SIZE", help="memory of each local worker (e.g. "
                   "2GiB, 500MB; Dask's limit), or the one a chunk is sized for on --scheduler's "
                   "workers or in this process (--workers 0); a chunk takes at most 60 %% of it "
                   "less what the worker holds already (default: the memory available now "
                   "shared among the local workers, the scheduler's workers' own limits, the "
                   "available memory)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to reach --scheduler and find a worker (default 10)")
    p.add_argument("--show-config", action="store_true",
                   help="print the effective configuration as YAML and exit")
    return p


def format_table(result: dict[str, Any], elapsed: float) -> str:
    """The distributions as a text table plus failures, notes and timing."""
    from sim_world.monte_carlo import METRICS

    d = result["distributions"]
    lines = [f"{'metric':<20}{'unit':>9}{'median':>12}{'p95':>12}{'worst':>12}{'n/a':>6}"]
    for name in METRICS:
        s = d[name]
        lines.append(f"{name:<20}{s['unit']:>9}{s['median']:>12.4g}{s['p95']:>12.4g}"
                     f"{s['worst']:>12.4g}{s['n_nan']:>6d}")
    f = result["failures"]
    lines.append(f"failures: {f['failed']}/{f['runs']} ({100 * f['rate']:.1f} %): "
                 f"non-finite {f['nonfinite']}, heading flip {f['heading_flip']}, "
                 f"steady error > limit {f['error_above_limit']}")
    lines.append("p95/worst are on the bad side (min_pair_distance: 5th percentile / min); "
                 "n/a = runs without a value (e.g. never settled)")
    for note in result["notes"]:
        lines.append(f"note: {note}")
    n = f["runs"]
    lines.append(f"{result['mode']}: {n} runs in {elapsed:.2f} s ({n / elapsed:.1f} runs/s, "
                 f"{result.get('engine', 'in process')})")
    return "\n".join(lines)


def write_histograms(per_run: dict[str, Any], out: Path, title: str) -> list[Path]:
    """One PNG histogram per metric (finite values) in ``out``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from sim_world.monte_carlo import METRIC_INFO, METRICS

    paths = []
    for name in METRICS:
        x = np.asarray(per_run[name], float)
        ok = x[np.isfinite(x)]
        fig, ax = plt.subplots(figsize=(6, 4))
        extra = ""
        if ok.size:
            # outliers (diverged runs) would squash the histogram: show the 1st..99th
            # percentile range and count the rest in the title
            lo, hi = np.percentile(ok, [1, 99]) if ok.size >= 100 else (ok.min(), ok.max())
            inside = ok[(ok >= lo) & (ok <= hi)]
            if inside.size < ok.size:
                extra = f", {ok.size - inside.size} outside [{lo:.3g}, {hi:.3g}]"
            ax.hist(inside, bins=min(50, max(5, int(np.sqrt(ok.size)))), color="tab:blue")
            ax.axvline(np.median(ok), color="k", ls="--", label="median")
            ax.legend()
        ax.set_xlabel(f"{name} ({METRIC_INFO[name][0]})")
        ax.set_ylabel("runs")
        ax.set_title(f"{title}: {name} ({ok.size} runs, {x.size - ok.size} n/a{extra})",
                     fontsize=9)
        fig.tight_layout()
        path = out / f"hist_{name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def _client(args: argparse.Namespace) -> Any:
    """The Dask client the runs go to (None: in this process)."""
    from sim_world.monte_carlo import cluster

    if args.scheduler:
        try:
            return cluster.connect(args.scheduler, args.connect_timeout)
        except cluster.ClusterError as err:
            raise CommandError(f"--scheduler: {err}") from None
    workers = (os.cpu_count() or 1) if args.workers is None else args.workers
    if workers == 0:
        return None
    print(f"formation-mc: starting a local Dask cluster of {workers} worker(s) on 127.0.0.1",
          file=sys.stderr, flush=True)
    try:
        return cluster.local_cluster(workers, args.worker_memory or "auto")
    except cluster.ClusterError as err:
        raise CommandError(str(err)) from None


def _monte_carlo(args: argparse.Namespace, scenario: dict[str, Any], setup: Any, cfg: Any,
                 client: Any) -> dict[str, Any]:
    """:func:`sim_world.monte_carlo.study.monte_carlo` with a progress bar (stderr); adds
    ``engine`` (where the runs ran) and ``workers`` (worker threads, 0 in process)."""
    from tqdm import tqdm

    from sim_world.monte_carlo import cluster, memory, study

    engine = cluster.describe_client(client) if client is not None else "in process"
    workers = sum(client.nthreads().values()) if client is not None else 0
    bar: list = []

    def on_start(mode: str, total: int, unit: str) -> None:
        bar.append(tqdm(total=total, unit=unit, desc=f"formation-mc {scenario['name']} "
                        f"({mode}, {cfg.runs} runs)", file=sys.stderr, leave=False,
                        mininterval=0.1 if sys.stderr.isatty() else 0.5,
                        bar_format="{l_bar}{bar}| {n:.0f}/{total_fmt} [{elapsed}<{remaining}, "
                        "{rate_fmt}]"))

    def on_plan(est: Any, plan: Any) -> None:
        print(f"formation-mc: {plan.runs} runs in {plan.n_chunks} chunk(s) of at most "
              f"{plan.chunk_runs}: about {size(est.chunk_bytes(plan.chunk_runs))} each (a chunk "
              f"may take {size(plan.budget)}; {est.describe()}); per-run results here about "
              f"{size(est.result_bytes)}", file=sys.stderr, flush=True)

    from sim_world.monte_carlo.cluster import chunk_failure
    from sim_world.monte_carlo.memory import size

    try:
        result = study.monte_carlo(scenario, setup, cfg, loop=args.loop, preset=args.preset,
                                progress=lambda k: bar[0].update(k), on_start=on_start,
                                client=client, chunks=args.chunks,
                                worker_memory=args.worker_memory_bytes, on_plan=on_plan)
    except (cluster.ClusterError, memory.MemoryRefused) as err:
        raise CommandError(str(err)) from None
    except MemoryError as err:
        raise CommandError(chunk_failure(0, cfg.runs, err)) from None
    finally:
        for b in bar:
            b.close()
    result["engine"], result["workers"] = engine, workers
    return result


def _run(args: argparse.Namespace) -> int:
    from formation_ctrl.schemes import SchemeError
    from sim_world import monte_carlo as mc
    from sim_world.monte_carlo import memory, runner
    from sim_world.scenario import ScenarioError, build_setup, load_source

    try:
        source = load_source(args.scenario)
        base = mc.MCConfig(runs=1000)
        cfg = mc.load_config(args.config, base) if args.config else base
        flags = {}
        if args.runs is not None:
            flags["runs"] = args.runs
        if args.seed is not None:
            flags["seed"] = args.seed
        cfg = mc.config_from_dict(flags, "command line", cfg)
        if args.workers is not None and args.workers < 0:
            raise CommandError("--workers: must be >= 0")
        if args.workers is not None and args.scheduler:
            raise CommandError("--workers and --scheduler exclude each other")
        if args.chunks is not None and args.chunks < 1:
            raise CommandError("--chunks: must be >= 1")
        args.worker_memory_bytes = _bytes(args.worker_memory)
        if args.show_config:
            import yaml
            print(yaml.safe_dump(cfg.as_dict(), sort_keys=False), end="")
            return 0
        overrides = {} if args.t_end is None else {"t_end": float(args.t_end)}
        setup = build_setup(source, args.preset, overrides)
        runner.check_support(setup.scenario["scheme"], cfg)
        est = runner.estimate_memory(setup, cfg, runner.can_batch(setup) and not args.loop)
        memory.check_results_fit(est, JSON_BYTES_PER_RUN if cfg.runs <= PER_RUN_JSON_LIMIT else 0)
    except (ScenarioError, SchemeError, mc.MCConfigError, memory.MemoryRefused, CommandError) as err:
        raise CommandError(str(err)) from None

    engine: dict[str, Any] = {"client": None}
    try:
        return _execute(args, setup, cfg, engine)
    except KeyboardInterrupt:
        _interrupted(args, engine["client"])       # Dask in use: ends the process here
        raise


def _execute(args: argparse.Namespace, setup: Any, cfg: Any, engine: dict[str, Any]) -> int:
    """The runs (``engine["client"]``: the Dask client, once there is one), the table and the
    report."""
    from sim_world.monte_carlo import cluster

    t0 = time.perf_counter()
    client = engine["client"] = _client(args)
    try:
        result = _monte_carlo(args, setup.scenario, setup, cfg, client)
    except Exception:
        if client is not None:
            cluster.close_client(client)
        raise
    if client is not None:
        cluster.close_client(client)
    elapsed = time.perf_counter() - t0
    print(format_table(result, elapsed), flush=True)

    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("results") / f"mc_{setup.scenario['name']}_{stamp}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        path = write_report(out, _report(args, setup, cfg, result, elapsed), result)
        print(f"report: {path}")
        if not args.no_plots:
            figs = write_histograms(result["per_run"], out, setup.scenario["name"])
            print(f"histograms: {out}/hist_*.png ({len(figs)} files)")
    except OSError as err:
        raise CommandError(f"{out}: cannot write: {err.strerror}") from None
    return 0


def _report(args: argparse.Namespace, setup: Any, cfg: Any, result: dict[str, Any],
            elapsed: float) -> dict[str, Any]:
    """report.json's content but the per-run values (see :func:`write_report`)."""
    est, plan = result["memory"], result["plan"]
    return {
        "scenario": setup.scenario["name"], "scheme": setup.scenario["scheme"],
        "preset": args.preset, "t_end": setup.scenario["t_end"], "mode": result["mode"],
        "runs": cfg.runs, "elapsed_s": elapsed, "runs_per_s": cfg.runs / elapsed,
        "engine": result["engine"], "workers": result["workers"],
        "chunks": plan.n_chunks, "memory": {
            "bytes_per_run": est.per_run, "state_bytes_per_run": est.state,
            "bytes_per_run_step": est.per_step, "chunk_budget_bytes": plan.budget,
            "results_bytes": est.result_bytes},
        "config": cfg.as_dict(), "notes": result["notes"],
        "distributions": result["distributions"], "failures": result["failures"]}


def write_report(out: Path, report: dict[str, Any], result: dict[str, Any]) -> Path:
    """``out/report.json`` with the per-run values and draws (``per_run``, ``variants``), or,
    beyond :data:`PER_RUN_JSON_LIMIT` runs, those in ``out/per_run.npz`` (keys
    ``per_run.<metric>``, ``variants.<draw>``) and its name in ``per_run_file``. Each file is
    written beside and renamed into place: an interrupted write leaves no partial file."""
    import dataclasses

    import numpy as np

    from formation_ctrl.plain import plain

    var = result["variants"]
    values = {"per_run": dict(result["per_run"]),
              "variants": {f.name: getattr(var, f.name) for f in dataclasses.fields(var)
                           if f.name != "seed"}}
    if var.n > PER_RUN_JSON_LIMIT:
        arrays = {f"{part}.{k}": v for part, d in values.items() for k, v in d.items()}
        with open(out / "per_run.npz.part", "wb") as f:
            np.savez(f, **arrays)
        os.replace(out / "per_run.npz.part", out / "per_run.npz")
        report = {**report, "per_run_file": "per_run.npz"}
    else:
        report = {**report, **values}
    path = out / "report.json"
    part = out / "report.json.part"
    part.write_text(json.dumps(plain(report, finite=True), indent=1))
    os.replace(part, path)
    return path


def _bytes(text: str | None) -> float | None:
    """``--worker-memory``: ``2GiB``, ``500MB``, ``1e9`` -> bytes (None: not given)."""
    if text is None:
        return None
    from dask.utils import parse_bytes
    try:
        value = float(parse_bytes(text))
    except (ValueError, TypeError):
        value = 0.0
    if not value > 0:
        raise CommandError(f"--worker-memory: {text!r} is not a size (e.g. 2GiB, 500MB)")
    return value


def _interrupted(args: argparse.Namespace, client: Any) -> None:
    """Ctrl-C with Dask in use: the local workers are stopped at once (SIGKILL to their
    process group) and the process ends now, exit 130, without waiting for Dask to close (it
    can take seconds; the scheduler of ``--scheduler`` drops the tasks of a client that
    leaves). In process (``--workers 0``) it returns (the interrupt propagates)."""
    from sim_world.monte_carlo import cluster

    if client is None and (args.workers == 0 or args.scheduler):
        return
    cluster.abort_local_workers(client)
    print("formation-mc: interrupted; the local workers are stopped" if not args.scheduler
          else "formation-mc: interrupted; left the cluster", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(130)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ran, 1 a scheme's world builder failed (its bug),
    2 bad input or cluster, 130 Ctrl-C)."""
    args = build_parser().parse_args(argv)
    return run_command("formation-mc", lambda: _run(args))


if __name__ == "__main__":
    sys.exit(main())

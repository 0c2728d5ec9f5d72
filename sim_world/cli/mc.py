"""``formation-mc SCENARIO``: Monte-Carlo evaluation of a scenario over N randomized variants.

Runs offline (ROS-free, :mod:`sim_world.monte_carlo`): scenarios of a scheme whose Monte-Carlo
hooks have a batched runner are stepped many runs at once; other schemes, or ``--loop``, run the
variants one by one through the offline simulator. The runs go in a few large chunks to a Dask
cluster: a LocalCluster of ``--workers`` processes on 127.0.0.1 (default one per core), or an
existing scheduler (``--scheduler tcp://host:8786``); ``--workers 0`` runs everything in this
process (no Dask). Same numbers for the same seed either way. Which randomizations a scheme
applies is the scheme's (``--help`` lists them); one set in the configuration that the scheme
does not apply is an error. Prints a table of the
distributions (median, p95, worst), writes ``report.json`` with every figure and per-run value
and PNG histograms to ``--out``. Exit code 0 = ran, 2 = bad input or unusable cluster (one-line
reason on stderr), 130 = interrupted (Ctrl-C; the cluster is closed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from formation_ctrl.plain import plain
from formation_ctrl.schemes import SchemeError
from sim_world import monte_carlo as mc
from sim_world.monte_carlo import cluster, runner, study
from sim_world.scenario import ScenarioError, WorldBuilderError, build_setup, load_scenario
from sim_world.schemes import simulated_scheme_names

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
  formation-mc hexagon -n 20            (a scheme without a batched runner: looped)
"""


class _Fail(Exception):
    """Bad input: message printed as one line, exit code 2."""


def _support_table() -> str:
    """One line per simulated scheme: the randomizations it applies, batched or looped."""
    lines = ["schemes (randomizations applied; execution):"]
    for name in simulated_scheme_names():
        try:
            hooks = runner.hooks_for(name)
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
                   "(default: one per worker thread; fewer, larger chunks batch better)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to reach --scheduler and find a worker (default 10)")
    p.add_argument("--show-config", action="store_true",
                   help="print the effective configuration as YAML and exit")
    return p


def format_table(result: dict[str, Any], elapsed: float) -> str:
    """The distributions as a text table plus failures, notes and timing."""
    d = result["distributions"]
    lines = [f"{'metric':<20}{'unit':>9}{'median':>12}{'p95':>12}{'worst':>12}{'n/a':>6}"]
    for name in mc.METRICS:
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


def write_histograms(per_run: dict[str, np.ndarray], out: Path, title: str) -> list[Path]:
    """One PNG histogram per metric (finite values) in ``out``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for name in mc.METRICS:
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
        ax.set_xlabel(f"{name} ({mc.METRIC_INFO[name][0]})")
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
    if args.scheduler:
        try:
            return cluster.connect(args.scheduler, args.connect_timeout)
        except cluster.ClusterError as err:
            raise _Fail(f"--scheduler: {err}") from None
    workers = (os.cpu_count() or 1) if args.workers is None else args.workers
    return cluster.local_cluster(workers) if workers > 0 else None


def _monte_carlo(args: argparse.Namespace, scenario: dict[str, Any], setup: Any, cfg: Any,
                 client: Any) -> dict[str, Any]:
    """:func:`sim_world.monte_carlo.study.monte_carlo` with a progress bar (stderr); adds
    ``engine`` (where the runs ran) and ``workers`` (worker threads, 0 in process)."""
    from tqdm import tqdm

    engine = cluster.describe_client(client) if client is not None else "in process"
    workers = sum(client.nthreads().values()) if client is not None else 0
    bar: list = []

    def on_start(mode: str, total: int, unit: str) -> None:
        bar.append(tqdm(total=total, unit=unit, desc=f"formation-mc {scenario['name']} "
                        f"({mode}, {cfg.runs} runs)", file=sys.stderr, leave=False,
                        mininterval=0.1 if sys.stderr.isatty() else 0.5,
                        bar_format="{l_bar}{bar}| {n:.0f}/{total_fmt} [{elapsed}<{remaining}, "
                        "{rate_fmt}]"))

    try:
        result = study.monte_carlo(scenario, setup, cfg, loop=args.loop, preset=args.preset,
                                   progress=lambda k: bar[0].update(k), on_start=on_start,
                                   client=client, chunks=args.chunks)
    except cluster.ClusterError as err:
        raise _Fail(str(err)) from None
    finally:
        for b in bar:
            b.close()
    result["engine"], result["workers"] = engine, workers
    return result


def _run(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        base = mc.MCConfig(runs=1000)
        cfg = mc.load_config(args.config, base) if args.config else base
        flags = {}
        if args.runs is not None:
            flags["runs"] = args.runs
        if args.seed is not None:
            flags["seed"] = args.seed
        cfg = mc.config_from_dict(flags, "command line", cfg)
        if args.workers is not None and args.workers < 0:
            raise _Fail("--workers: must be >= 0")
        if args.workers is not None and args.scheduler:
            raise _Fail("--workers and --scheduler exclude each other")
        if args.chunks is not None and args.chunks < 1:
            raise _Fail("--chunks: must be >= 1")
        if args.show_config:
            print(yaml.safe_dump(cfg.as_dict(), sort_keys=False), end="")
            return 0
        if args.t_end is not None:
            scenario = {**scenario, "t_end": float(args.t_end)}
        setup = build_setup(scenario, args.preset)
        runner.check_support(scenario["scheme"], cfg)
    except (ScenarioError, SchemeError, mc.MCConfigError, _Fail) as err:
        raise _Fail(str(err)) from None

    t0 = time.perf_counter()
    client = _client(args)
    try:
        result = _monte_carlo(args, scenario, setup, cfg, client)
    finally:
        if client is not None:
            cluster.close_client(client)
    elapsed = time.perf_counter() - t0
    print(format_table(result, elapsed), flush=True)

    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("results") / f"mc_{scenario['name']}_{stamp}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        var = result["variants"]
        report = {
            "scenario": scenario["name"], "scheme": scenario["scheme"], "preset": args.preset,
            "t_end": scenario["t_end"], "mode": result["mode"], "runs": cfg.runs,
            "elapsed_s": elapsed, "runs_per_s": cfg.runs / elapsed,
            "engine": result["engine"], "workers": result["workers"],
            "config": cfg.as_dict(), "notes": result["notes"],
            "distributions": result["distributions"], "failures": result["failures"],
            "per_run": {k: v for k, v in result["per_run"].items()},
            "variants": {f.name: getattr(var, f.name) for f in
                         dataclasses.fields(var) if f.name != "seed"},
        }
        path = out / "report.json"
        path.write_text(json.dumps(plain(report, finite=True), indent=1))
        print(f"report: {path}")
        if not args.no_plots:
            figs = write_histograms(result["per_run"], out, scenario["name"])
            print(f"histograms: {out}/hist_*.png ({len(figs)} files)")
    except OSError as err:
        raise _Fail(f"{out}: cannot write: {err.strerror}") from None
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ran, 1 a scheme's world builder failed (its bug),
    2 bad input or cluster, 130 Ctrl-C)."""
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except _Fail as err:
        print(f"formation-mc: error: {err}", file=sys.stderr)
        return 2
    except WorldBuilderError as err:
        print(f"formation-mc: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

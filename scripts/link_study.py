#!/usr/bin/env python3
"""Formation error over impaired links between hosts (README "Links between hosts").

Runs the world (with the recorder, the "ground station") in one network namespace and each
follower in its own (:mod:`support.netns`), adds one-way delay and loss on every follower
link (both directions: a pose reaches the follower after ``delay`` and its command returns after
another ``delay``), runs the scenario in real-time mode and evaluates the ground-truth formation
error from the bag (world-side poses, :func:`formation_ctrl.evaluation.evaluate`). Prints a
markdown table: worst follower's max and RMS position error for t >= ``--t-from``, and the ratio
to the nominal run (same QoS, all processes on loopback in the default namespace, no links).

    sudo .venv/bin/python scripts/link_study.py                       # full grid, ~15 min
    .venv/bin/python scripts/link_study.py --delays 100 --losses 20 --qos best_effort

DDS: every process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (no multicast) and, inside
the namespaces, ``ROS_STATIC_PEERS`` = the other hosts' 10.213.0.x addresses, plus a
``ROS_DOMAIN_ID`` of its own per case. ``--check-isolation`` captures with tcpdump on the host's
real interfaces during each case and fails if a single RTPS or 10.213/16 packet shows up.

The processes are started by :func:`sim_world.cli.run.run` itself (same parameters, same
recorder topics); only the process group is swapped for :class:`NetnsProcessGroup`, which runs
each child in its host's namespace with its DDS environment and the QoS choice.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
import zlib
from pathlib import Path
from typing import Callable, Sequence

ROOT = Path(__file__).resolve().parents[1]
sys.path.append(str(ROOT))   # after PYTHONPATH: a patched tree given there wins
sys.path.append(str(ROOT / "test"))   # test support: the network-namespace lab
from formation_ctrl import rosenv

rosenv.apply_defaults(domain_id=100 + os.getpid() % 100)

from sim_world.cli import processes as procs

from support.netns import LinkSpec, NetnsUnavailable, TestNetwork

WORLD_HOST = "world"
QOS_CHOICES = ("reliable", "best_effort")
SHARED_HOST_CHILDREN = ("world", "recorder", "virtual_leaders", "markers")


def placement(child: str) -> str:
    """Host of a formation-run child: world/recorder/virtual leaders on the world host, each
    follower (child name = follower name) on its own host."""
    if child in SHARED_HOST_CHILDREN:
        return WORLD_HOST
    if child.startswith("followers_"):        # several followers in one process: first's host
        return child[len("followers_"):].split("-")[0]
    return child


class NetnsProcessGroup(procs.ProcessGroup):
    """A :class:`ProcessGroup` whose children run in the namespaces of a :class:`TestNetwork`.

    Args:
        net: the network (hosts ``world`` and one per follower); ``None`` = default namespace.
        qos: ``qos_reliability`` given to the world and the followers (``None``: not passed).
        where: child name -> host (default :func:`placement`).
    """

    def __init__(self, log_dir: Path, env: dict[str, str], net: TestNetwork | None,
                 qos: str | None = None, where: Callable[[str], str] = placement) -> None:
        super().__init__(log_dir, env)
        self.net, self.qos, self.where = net, qos, where

    def start(self, name: str, argv: list[str], stdout_pipe: bool = False) -> procs.Child:
        extra = []
        if self.qos is not None and (name == "world" or placement(name) != WORLD_HOST):
            extra = ["-p", f"qos_reliability:={self.qos}"]     # argv already has --ros-args
        if self.net is None:
            return super().start(name, argv + extra, stdout_pipe)
        host = self.where(name)
        base = self.env
        self.env = self.net.dds_env(host, base)
        try:
            return super().start(name, self.net.prefix(host) + argv + extra, stdout_pipe)
        finally:
            self.env = base


def nodes_support_qos(pythonpath: str | None = None) -> bool:
    """True if the follower and world nodes that will run declare ``qos_reliability``."""
    roots = [Path(p) for p in (pythonpath or "").split(os.pathsep) if p] + [ROOT]
    for rel in ("formation_ctrl/nodes/follower_node.py", "sim_world/world_node.py"):
        src = next((r / rel for r in roots if (r / rel).exists()), None)
        if src is None or "qos_reliability" not in src.read_text():
            return False
    return True


def run_case(scenario: str, link: LinkSpec | None, qos: str | None, t_end: float,
             bag_dir: Path, name: str, impair: str = "auto", t_from: float = 10.0,
             domain_id: int | None = None, check_isolation: bool = False,
             timeout: float = 180.0, markers: bool = True) -> dict:
    """One realtime run; ``link=None`` = nominal (loopback, default namespace); ``markers``:
    with the markers node.

    Returns:
        ``{"max": m, "rms": m, "per_follower": {...}, "misses": {...}, "latency": {...},
        "code": run exit code, "emulator": counters, "leaked": packets on real interfaces}``.
    """
    from formation_ctrl.evaluation import evaluate
    from sim_world.cli import run as runmod
    from sim_world.scenario import build_setup

    setup = build_setup(scenario, None, {"t_end": t_end})
    os.environ["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None
                                      else 1 + zlib.crc32(name.encode()) % 99)
    args = runmod.parse_args([scenario, "--mode", "realtime", "--t-end", str(t_end),
                              "--bag-dir", str(bag_dir), "--name", name, "--quiet",
                              "--no-eval", "--timeout", str(timeout),
                              # each follower on its own host (a batched process would wait for
                              # all its members' poses of one stamp: 0.8^2 of the steps at 20 %)
                              "--followers-per-process", "1",
                              *([] if markers else ["--no-markers"])])
    net = None
    sniffers: list[subprocess.Popen] = []
    out = io.StringIO()
    try:
        if link is not None:
            hosts = [WORLD_HOST, *setup.follower_names]
            net = TestNetwork(hosts, {f: link for f in setup.follower_names}, impair=impair)
        if check_isolation:
            sniffers = start_sniffers(bag_dir / f"{name}_leak")
        factory = lambda d, e: NetnsProcessGroup(d, e, net, qos)  # noqa: E731
        with contextlib.redirect_stdout(out), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)     # NaN summaries of lossy runs
            try:
                code = runmod.run(args, group_factory=factory)
            except runmod.RunError as err:
                print(f"{name}: {err}", file=sys.stderr)
                code = 1
    finally:
        leaked = stop_sniffers(sniffers) if sniffers else None
        if net is not None:
            net.close()
    notes = [ln for ln in out.getvalue().splitlines() if "incomplete" in ln or "failed" in ln]
    result = {"name": name, "code": code, "leaked": leaked, "notes": notes,
              "emulator": net.emulator_stats() if net is not None else {}}
    bag = bag_dir / name
    if not bag.exists():
        return {**result, "max": math.nan, "rms": math.nan}
    ev = evaluate(bag, windows={"late": (t_from, None)})
    fol = ev.report["followers"]
    per = {f: {"max": m["windows"]["late"]["max_position_error"],
               "rms": m["windows"]["late"]["rms_position_error"]} for f, m in fol.items()}
    summary = ev.report.get("summary") or {}
    return {**result, "max": max(v["max"] for v in per.values()),
            "rms": max(v["rms"] for v in per.values()), "per_follower": per,
            "misses": summary.get("misses"), "latency": summary.get("latency")}


# --- isolation check -----------------------------------------------------------------------

LEAK_FILTER = "net 10.213.0.0/16 or (udp and udp[8:4] = 0x52545053)"   # test net or RTPS


def real_interfaces() -> list[str]:
    """Non-loopback interfaces of the default namespace (read only)."""
    names = [p.name for p in Path("/sys/class/net").iterdir()]
    return sorted(n for n in names if n != "lo")


def start_sniffers(prefix: Path) -> list[subprocess.Popen]:
    """tcpdump on every real interface of the default namespace, packets matching LEAK_FILTER."""
    if shutil.which("tcpdump") is None:
        raise NetnsUnavailable("tcpdump is not installed (apt-get install tcpdump)")
    sniffers = []
    for dev in real_interfaces():
        pcap = f"{prefix}_{dev}.pcap"
        sniffers.append(subprocess.Popen(
            ["tcpdump", "-i", dev, "-n", "-U", "-w", pcap, LEAK_FILTER],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        sniffers[-1].pcap = pcap  # type: ignore[attr-defined]
    time.sleep(0.5)
    return sniffers


def stop_sniffers(sniffers: Sequence[subprocess.Popen]) -> int:
    """Stop the captures; total number of captured (leaked) packets."""
    total = 0
    for s in sniffers:
        s.send_signal(signal.SIGINT)
        s.wait(timeout=5)
        read = subprocess.run(["tcpdump", "-n", "-r", s.pcap], capture_output=True, text=True)
        total += len([ln for ln in read.stdout.splitlines() if ln.strip()])
    return total


# --- offline model of the link (no DDS): what the controller tolerates -------------------------

def offline_link(scenario: str, delay_ms: float, loss_pct: float, t_end: float,
                 t_from: float = 10.0, stale: str = "loop", seed: int = 0,
                 preset: str | None = None, compensate: bool = True) -> dict:
    """The scenario offline with the link modelled at the step level
    (:func:`sim_world.offline.run_over_link`, ``n = round(delay / dt)`` steps each way).

    ``stale="loop"`` (what the namespace runs do): own and reference poses arrive ``n`` steps
    late and the command acts another ``n`` steps later, each message lost with ``loss_pct``.
    ``stale="leader"``: only the reference poses cross the link (a follower with its own
    localisation on board). ``compensate``: the follower's delay compensation (default on).

    Returns ``{"max", "rms"}`` of the worst follower's ground-truth |e_p| for t >= t_from (m).
    """
    import numpy as np

    from formation_ctrl.evaluation import spec_from_params
    from formation_ctrl.slots import formation_geometry
    from sim_world.offline import run_over_link
    from sim_world.scenario import build_setup

    setup = build_setup(scenario, preset, {"t_end": t_end})
    n = int(round(delay_ms * 1e-3 / setup.dt))
    run = run_over_link(setup, n, n, loss_pct / 100.0, seed=seed, compensate=compensate,
                        own_over_link=stale == "loop")
    names = list(setup.world_vehicles)
    fidx = [names.index(f) for f in setup.follower_names]
    own_log, ref_log = run["poses"][:, fidx], run["reference_poses"]
    t = np.asarray(run["t"])
    sel = t >= t_from
    worst_max, worst_rms = 0.0, 0.0
    for j, f in enumerate(setup.follower_names):
        spec = np.tile(spec_from_params(setup.controller_params(f), setup.scheme.spec_kind_index),
                       (len(t), 1))
        g = formation_geometry(spec[:, 0].astype(int), spec, np.array(ref_log),
                               np.array(own_log)[:, j])
        e = g["e_norm"][sel]
        worst_max = max(worst_max, float(np.max(e)))
        worst_rms = max(worst_rms, float(np.sqrt(np.mean(e * e))))
    return {"max": worst_max, "rms": worst_rms}


# --- the study -------------------------------------------------------------------------------

def table(rows: list[dict], nominal: dict[str, dict]) -> str:
    """Markdown table of the results (one row per delay/loss/QoS)."""
    lines = ["| one-way delay (ms) | loss (%) | QoS | max e_p (m) | RMS e_p (m) | max / nominal "
             "| RMS / nominal | pose->cmd latency median / p99 (ms) |",
             "|---:|---:|---|---:|---:|---:|---:|---:|"]
    for q, nom in nominal.items():
        lines.append(f"| nominal (loopback) | - | {q} | {nom['max']:.3f} | {nom['rms']:.3f} | 1.00 "
                     f"| 1.00 | {_latency(nom)} |")
    for r in rows:
        nom = nominal.get(r["qos"]) or next(iter(nominal.values()))
        lines.append(f"| {r['delay']:g} | {r['loss']:g} | {r['qos']} | {r['max']:.3f} | "
                     f"{r['rms']:.3f} | {r['max'] / nom['max']:.2f} | {r['rms'] / nom['rms']:.2f} "
                     f"| {_latency(r)} |")
    return "\n".join(lines)


def offline_table(scenario: str, delays: Sequence[float], losses: Sequence[float], t_end: float,
                  t_from: float) -> str:
    """Markdown table of :func:`offline_link` for both staleness models."""
    nom = offline_link(scenario, 0.0, 0.0, t_end, t_from)
    lines = [f"Offline link model ({scenario}, t >= {t_from:g} s; nominal max {nom['max']:.3f} m, "
             f"RMS {nom['rms']:.3f} m)", "",
             "| one-way delay (ms) | loss (%) | whole loop stale: max / RMS e_p (m) | ratio "
             "| leader data only stale: max / RMS e_p (m) | ratio |",
             "|---:|---:|---:|---:|---:|---:|"]
    for d in delays:
        for lp in losses:
            a = offline_link(scenario, d, lp, t_end, t_from, stale="loop")
            b = offline_link(scenario, d, lp, t_end, t_from, stale="leader")
            lines.append(f"| {d:g} | {lp:g} | {a['max']:.3f} / {a['rms']:.3f} | "
                         f"{a['max'] / nom['max']:.1f} | {b['max']:.3f} / {b['rms']:.3f} | "
                         f"{b['max'] / nom['max']:.1f} |")
    return "\n".join(lines)


def _latency(r: dict) -> str:
    lat = r.get("latency") or {}
    return f"{lat['median_ms']:.0f} / {lat['p99_ms']:.0f}" if lat else "-"


def _misses(r: dict) -> str:
    m = r.get("misses") or {}
    return str(max(m.values())) if m else "?"


def parse_list(text: str, kind=float) -> list:
    return [kind(x) for x in text.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="v_shape")
    parser.add_argument("--t-end", type=float, default=20.0, help="end time (s, default 20)")
    parser.add_argument("--t-from", type=float, default=10.0,
                        help="evaluate t >= this (s, default 10)")
    parser.add_argument("--delays", default="0,20,50,100", help="one-way delays (ms)")
    parser.add_argument("--losses", default="0,5,20", help="loss per direction (%%)")
    parser.add_argument("--qos", default="reliable,best_effort")
    parser.add_argument("--impair", default="auto", choices=("auto", "netem", "userspace"),
                        help="link impairment: kernel netem, userspace emulator, auto (default)")
    parser.add_argument("--bag-dir", default="", help="keep the bags here (default: temp dir)")
    parser.add_argument("--json", default="", help="also write the results to this file")
    parser.add_argument("--check-isolation", action="store_true",
                        help="tcpdump the real interfaces during every case; fail on any leak")
    parser.add_argument("--no-nominal", action="store_true", help="skip the loopback runs")
    parser.add_argument("--offline", action="store_true",
                        help="only the offline step-level link model (no DDS, no root): what the "
                             "controller tolerates with loop-stale and leader-only-stale data")
    parser.add_argument("--table-from", default="",
                        help="only print the table of a --json file written earlier")
    parser.add_argument("--nice", type=int, default=0,
                        help="niceness increment for this study and its children (root may give "
                             "a negative one so that real-time runs keep time on a loaded machine)")
    args = parser.parse_args(argv)
    if args.table_from:
        data = json.loads(Path(args.table_from).read_text())
        print(table(data["results"], data["nominal"]))
        return 0
    if args.nice:
        os.nice(args.nice)
    if args.offline:
        print(offline_table(args.scenario, parse_list(args.delays), parse_list(args.losses),
                            args.t_end, args.t_from))
        return 0
    qos_list = parse_list(args.qos, str)
    if any(q not in QOS_CHOICES for q in qos_list):
        parser.error(f"--qos: choose from {', '.join(QOS_CHOICES)}")
    if not nodes_support_qos(os.environ.get("PYTHONPATH")):
        if qos_list != ["reliable"]:
            print("link_study: the world/follower nodes have no 'qos_reliability' parameter yet "
                  "(apply the QoS change, or set PYTHONPATH to a patched tree); use --qos "
                  "reliable", file=sys.stderr)
            return 2
        qos_list = [None]  # type: ignore[list-item]
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # clean up on SIGTERM as on Ctrl-C
    bag_dir = Path(args.bag_dir or tempfile.mkdtemp(prefix="link_study_"))
    bag_dir.mkdir(parents=True, exist_ok=True)
    stamp = f"{os.getpid()}_{int(time.time())}"
    results: list[dict] = []
    nominal: dict[str, dict] = {}
    try:
        for q in qos_list:
            if args.no_nominal:
                break
            r = run_case(args.scenario, None, q, args.t_end, bag_dir, f"nominal_{q}_{stamp}",
                         t_from=args.t_from, check_isolation=args.check_isolation)
            nominal[str(q or "reliable")] = r
            print(f"nominal {q}: max {r['max']:.3f} m rms {r['rms']:.3f} m (code {r['code']})",
                  flush=True)
        for d in parse_list(args.delays):
            for lp in parse_list(args.losses):
                for q in qos_list:
                    name = f"d{d:g}_l{lp:g}_{q}_{stamp}"
                    r = run_case(args.scenario, LinkSpec(d, lp), q, args.t_end, bag_dir, name,
                                 impair=args.impair, t_from=args.t_from,
                                 check_isolation=args.check_isolation)
                    r.update(delay=d, loss=lp, qos=str(q or "reliable"))
                    results.append(r)
                    print(f"delay {d:g} ms loss {lp:g} % {r['qos']}: max {r['max']:.3f} m rms "
                          f"{r['rms']:.3f} m misses {_misses(r)} code {r['code']} "
                          f"emulator {r['emulator']} leaked {r['leaked']}", flush=True)
    except NetnsUnavailable as err:
        print(f"link_study: test network unavailable: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("link_study: interrupted; namespaces removed", file=sys.stderr)
    if nominal or results:
        print()
        print(table(results, nominal or {"reliable": {"max": math.nan, "rms": math.nan}}))
    if args.json:
        Path(args.json).write_text(json.dumps({"nominal": nominal, "results": results},
                                              indent=1, default=str))
    leaks = [r for r in [*nominal.values(), *results] if r.get("leaked")]
    if leaks:
        print(f"ISOLATION VIOLATED: packets on the real interfaces in {[r['name'] for r in leaks]}",
              file=sys.stderr)
        return 1
    failed = [r["name"] for r in [*nominal.values(), *results] if r.get("code") != 0]
    if failed:
        print(f"runs that failed: {failed}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Long real-time run beside a CPU hog, with follower pauses: what a vehicle's computer meets in
hours of service. Prints

* missed commands per 10 s window after the first second (the world's count: a command not in
  by the end of its step), per follower: the worst window, how many windows exceed 1 % and 5 %,
  and the windows that do;
* health-monitor trips, lost followers, the pose->command latency median / p99 / max;
* each process's RSS (MiB) shortly after the start and shortly before the end (flat = no leak),
  and its CPU (% of one core) over the run.

Default: 30 minutes of the real-time V-shape (recorded, markers on, followers as formation-run
places them), every follower process frozen for 150 ms once a minute (SIGSTOP / SIGCONT at
scenario times read from /clock), one busy process per core beside it. Targets: 0 trips, 0 lost,
<= 5 % missed in every window beside the hog (<= 1 % on a quiet machine: ``--no-hog``), RSS flat.

    .venv/bin/python scripts/bench_realtime.py [--minutes 30] [--pause 0.15] [--pause-every 60]
        [--no-hog] [--scenario v_shape] [--keep]

DDS stays on loopback in a domain of its own (formation_ctrl.rosenv); the bag goes to a temporary
directory, removed at the end unless ``--keep``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))
from formation_ctrl import rosenv

rosenv.apply_defaults()

import psutil
import yaml

NODES = ("world", "follower", "recorder", "markers", "virtual_leaders")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=30.0, help="run length (default 30)")
    p.add_argument("--scenario", default="v_shape", help="scenario (default v_shape)")
    p.add_argument("--pause", type=float, default=0.15,
                   help="length of each follower pause (s, default 0.15; 0 = none)")
    p.add_argument("--pause-every", type=float, default=60.0,
                   help="one pause of every follower process this often (s, default 60)")
    p.add_argument("--no-hog", dest="hog", action="store_false",
                   help="no CPU hog (default: one busy process per core)")
    p.add_argument("--keep", action="store_true", help="keep the bag (its path is printed)")
    args = p.parse_args(argv)
    if not args.minutes > 0 or args.pause < 0 or not args.pause_every > 0:
        p.error("--minutes and --pause-every must be > 0, --pause >= 0")
    return args


def node_processes(run: subprocess.Popen) -> dict[str, psutil.Process]:
    """The run's node processes by label (world, recorder, markers, follower f1 / f1,f2 ...)."""
    out = {}
    for child in psutil.Process(run.pid).children(recursive=True):
        try:
            argv = child.cmdline()
        except psutil.NoSuchProcess:
            continue
        name = next((os.path.basename(a) for a in argv[:2] if os.path.basename(a) in NODES), "")
        if not name:
            continue
        if name == "follower":
            label = (argv[argv.index("--vehicles") + 1] if "--vehicles" in argv else
                     next((a.split("/")[-1] for a in argv if a.startswith("__ns:=")), "?"))
            name = f"follower {label}"
        out[name] = child
    return out


class Sampler(threading.Thread):
    """RSS (MiB) of every node process at the first sample (``first_after`` s after the start)
    and the last (at most ``every`` s before the end), CPU between them."""

    def __init__(self, run: subprocess.Popen, every: float = 5.0, first_after: float = 20.0
                 ) -> None:
        super().__init__(daemon=True)
        self.proc, self.every, self.first_after = run, every, first_after
        self.first: dict[str, float] = {}
        self.last: dict[str, float] = {}
        self.cpu: dict[str, tuple[float, float, float]] = {}   # label -> (t0, cpu0, cpu now)
        self.stop = threading.Event()

    def sample(self) -> None:
        now = time.monotonic()
        for label, proc in node_processes(self.proc).items():
            try:
                with proc.oneshot():
                    rss = proc.memory_info().rss / 2**20
                    cpu = sum(proc.cpu_times()[:2])
            except psutil.NoSuchProcess:
                continue
            self.first.setdefault(label, rss)
            self.last[label] = rss
            t0, c0, _ = self.cpu.get(label, (now, cpu, cpu))
            self.cpu[label] = (t0, c0, cpu)
            self.cpu[label + "@"] = (t0, c0, now)   # when the last CPU reading was taken

    def run(self) -> None:
        if self.stop.wait(self.first_after):      # start-up (imports, discovery) done first
            return
        while self.proc.poll() is None:
            self.sample()
            if self.stop.wait(self.every):
                return


def start_hog() -> list[subprocess.Popen]:
    """One busy interpreter per core (killed by PID at the end)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
            for _ in range(os.cpu_count() or 1)]


def read_results(bag: Path) -> tuple[dict, dict[str, int]]:
    """The world's summary and each follower's trip count (its last status) from the bag."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (mcap_file,) = bag.glob("*.mcap")
    summary: dict = {}
    trips: dict[str, int] = {}
    with open(mcap_file, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        stats = reader.get_summary().statistics
        for _, channel, _, msg in reader.iter_decoded_messages(topics=["/formation/summary"]):
            summary = yaml.safe_load(msg.data)
        start = stats.message_end_time - 3 * 10**9
        topics = [c.topic for c in reader.get_summary().channels.values()
                  if c.topic.endswith("/status")]
        for _, channel, _, msg in reader.iter_decoded_messages(topics=topics, starting_at=start):
            trips[channel.topic.split("/")[1]] = int(msg.fault_trips)
    return summary, trips


def report(summary: dict, trips: dict[str, int], sampler: Sampler, pauses: list, dt: float,
           minutes: float, hog: bool) -> None:
    steps = int(summary.get("miss_window_steps") or 1)
    windows = summary.get("misses_per_window") or {}
    beside = "beside a CPU hog (one busy process per core)" if hog else "no hog"
    lengths = ", ".join(f"{p.duration * 1e3:.0f}" for p in pauses[:5])
    more = " ..." if len(pauses) > 5 else ""
    print(f"\n{minutes:g} min real time, {beside}, {len(pauses)} pauses of every follower "
          f"process ({lengths}{more} ms); load average {os.getloadavg()[0]:.1f}")
    print(f"missed commands per {steps * dt:g} s window after the first second:")
    print(f"{'follower':>9} {'windows':>8} {'worst %':>8} {'> 1 %':>6} {'> 5 %':>6}  "
          "worst windows (start s: %)")
    for f, counts in sorted(windows.items()):
        shares = [c / steps for c in counts]
        worst = sorted(range(len(shares)), key=lambda i: -shares[i])[:4]
        listing = ", ".join(f"{1 + i * steps * dt:g}: {100 * shares[i]:.1f}" for i in worst
                            if shares[i] > 0)
        print(f"{f:>9} {len(shares):>8} {100 * max(shares, default=0):>8.2f} "
              f"{sum(s > 0.01 for s in shares):>6} {sum(s > 0.05 for s in shares):>6}  {listing}")
    lost = {f: spans for f, spans in (summary.get("lost") or {}).items() if spans}
    print(f"trips: {trips or 'none'}; lost: {lost or 'none'}; misses in all: "
          f"{summary.get('misses')}")
    lat = summary.get("latency") or {}
    print(f"pose->command latency: median {lat.get('median_ms', float('nan')):.2f} ms, "
          f"p99 {lat.get('p99_ms', float('nan')):.2f} ms, max {lat.get('max_ms', float('nan')):.1f} ms"
          f" ({lat.get('count', 0)} commands)")
    print(f"{'process':>18} {'RSS start MiB':>14} {'RSS end MiB':>12} {'CPU %':>6}")
    for label in sorted(sampler.first):
        t0, c0, c1 = sampler.cpu[label]
        _, _, t1 = sampler.cpu[label + "@"]
        cpu = 100 * (c1 - c0) / max(t1 - t0, 1e-9)
        print(f"{label:>18} {sampler.first[label]:>14.1f} {sampler.last[label]:>12.1f} {cpu:>6.0f}")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from sim_world.scenario import build_setup

    from support.pauses import pause_run
    from support.realtime import real_time_priority
    setup = build_setup(args.scenario)
    t_end = setup.t_start + args.minutes * 60.0
    from sim_world.testing import private_env
    env = private_env()          # a domain held for this run, lent to formation-run
    work = Path(tempfile.mkdtemp(prefix="bench_realtime_"))
    hogs = start_hog() if args.hog else []
    pauses_at = [t for t in _times(args.pause_every, t_end) if args.pause > 0]
    try:
        with real_time_priority():
            run = subprocess.Popen([str(ROOT / ".venv/bin/formation-run"), args.scenario,
                                    "--mode", "realtime", "--t-end", str(t_end), "--bag-dir",
                                    str(work), "--name", "bench", "--no-eval", "--quiet",
                                    "--max-missed", "1.0", "--timeout", "600"],
                                   env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   text=True, start_new_session=True)
        sampler = Sampler(run)
        sampler.start()
        print(f"running {args.minutes:g} min of {args.scenario} in real time (domain "
              f"{env['ROS_DOMAIN_ID']}, bag {work / 'bench'}), pauses at {len(pauses_at)} times",
              flush=True)
        with real_time_priority():    # the pauses last what they should beside the hog
            made = pause_run(run, env, setup.t_start, [(t, args.pause) for t in pauses_at],
                             "followers", timeout=120 + args.minutes * 60)
        # RSS shortly before the end: the sampler's last reading is at most 5 s old
        out, _ = run.communicate(timeout=args.minutes * 60 + 600)
        sampler.stop.set()
        if run.returncode not in (0, 1):
            print(out[-3000:])
            return 1
        summary, trips = read_results(work / "bench")
        report(summary, trips, sampler, made, setup.dt, args.minutes, args.hog)
        return 0
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
        if args.keep:
            print(f"bag kept: {work / 'bench'}")
        else:
            shutil.rmtree(work, ignore_errors=True)


def _times(every: float, t_end: float) -> list[float]:
    """Pause times every ``every`` s of scenario time, the first after ``every`` s."""
    out, t = [], every
    while t < t_end - 1.0:
        out.append(t)
        t += every
    return out


if __name__ == "__main__":
    sys.exit(main())

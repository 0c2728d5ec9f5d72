#!/usr/bin/env python3
"""Benchmark of the DDS runtime: prints, in one run,

* lockstep real-time factor for 1 leader + 3 followers and for 1 + 12 (recorded, as formation-run;
  "1+12 b": the 12 followers in one process stepping one batched controller),
* real-time mode pose->command latency median / p99 (measured by the world, wall clock),
* CPU (% of one core) and peak RSS (MiB) per process kind;

with ``--ratio``: ``formation-run v_shape`` (lockstep, recorded, markers on) interleaved with the
bare rclpy ceiling of :mod:`bench_ceiling` (A B A B ..., ``--pairs`` pairs): each run's steps/s,
the medians and the ratio project / ceiling (issue 14 target >= 0.50), with CPU ms per step;

with ``--scaling``: the 24-vehicle hexagon (``hexagon_scaled_24``) in real time, recorded, all
followers in one batched process, at 100 / 50 / 20 Hz control: command deadlines missed (a
command not in by the end of its step), latency and CPU per process.

    .venv/bin/python scripts/bench_dds.py [--t-end 10] [--scaling | --ratio [--pairs 3]]

Targets (issue 3): >= 20x real time in lockstep for 1 + 3 at 100 Hz; latency p99 <= 2 ms.

A configuration whose run fails (formation-run exit code not 0: a follower lost, commands
missed in lockstep, ...) still prints its figures when its bag has the world's summary, marked
``FAILING`` with the reason, and the benchmark goes on to the next; the exit code is then 1.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from formation_ctrl import rosenv

USER_DOMAIN = os.environ.get("ROS_DOMAIN_ID")   # kept if free, else a free one is claimed
rosenv.apply_defaults()

from sim_world.scenario import load_scenario

NODE_EXECUTABLES = ("world", "follower", "recorder", "markers", "virtual_leaders")


def twelve_follower_scenario(path: Path) -> Path:
    """The V-shape scenario with 12 followers: two arms of six, 5 m apart on the rear diagonals."""
    scenario = load_scenario("v_shape")
    scenario["name"] = "v_shape_12"
    scenario["formation"] = {"type": "explicit"}
    followers = []
    for arm, side in ((0, 1.0), (1, -1.0)):
        for j in range(6):
            back, lateral = 10.0 + 5.0 * j, side * 4.0 * (j + 1)
            d = math.hypot(back, lateral)
            bearing = math.atan2(-lateral, back)   # phi > 0: behind-right (spec §3)
            followers.append({"name": f"f{arm * 6 + j + 1}",
                              "initial": {"x": -back - 3.0, "y": lateral * 1.2,
                                          "heading": "at_leader"},
                              "spec": {"distance": d, "bearing": bearing}})
    scenario["followers"] = followers
    path.write_text(yaml.safe_dump(scenario, sort_keys=False))
    return path


def run(scenario: str, mode: str, t_end: float, bags: Path, name: str,
        extra: tuple[str, ...] = ()) -> dict:
    """One formation-run with per-process CPU/RSS sampling; returns the world summary + stats,
    with ``failed`` (why) when formation-run did not exit 0 (no ``steps`` then when the bag
    has no summary: no figures)."""
    cmd = [str(Path(sys.executable).parent / "formation-run"), scenario, "--mode", mode,
           "--t-end", str(t_end), "--bag-dir", str(bags), "--name", name, "--quiet", "--no-eval",
           *extra]
    proc = psutil.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak: dict[int, float] = {}
    cpu: dict[int, tuple[str, float]] = {}
    samples: dict[int, list[tuple[float, float]]] = {}   # pid -> [(monotonic s, CPU s)]
    while proc.poll() is None:
        for child in proc.children(recursive=True):
            try:
                with child.oneshot():
                    names = [Path(a).name for a in child.cmdline()]
                    kind = next((n for n in names if n in NODE_EXECUTABLES), names[0])
                    t = child.cpu_times()
                    cpu[child.pid] = (kind, t.user + t.system)
                    samples.setdefault(child.pid, []).append((time.monotonic(), t.user + t.system))
                    peak[child.pid] = max(peak.get(child.pid, 0.0), child.memory_info().rss)
            except (psutil.NoSuchProcess, psutil.AccessDenied, IndexError):
                pass
        time.sleep(0.2)  # sampling interval of the monitor (not synchronisation)
    out, err = proc.communicate()
    summary = bag_summary(bags / name) or {}
    if proc.returncode != 0:
        summary["failed"] = failure_reason(proc.returncode, out, err, summary)
    if "steps" not in summary:
        return summary
    wall = summary["wall_time_s"]
    kinds: dict[str, list[tuple[float, float]]] = {}
    for pid, (kind, seconds) in cpu.items():
        kinds.setdefault(kind, []).append((100.0 * seconds / wall, peak[pid] / 2**20))
    summary["processes"] = kinds
    summary["cpu_ms_per_step"] = step_cpu(cpu, samples, summary["steps"], wall)
    return summary


def bag_summary(bag: Path) -> dict | None:
    """The world's ``/formation/summary`` of a bag (a truncated one too), or None."""
    from formation_ctrl.bag import BagError, read_bag
    try:
        topic = read_bag(bag, topics=["/formation/summary"]).topics.get("/formation/summary")
    except BagError:
        return None
    if topic is None or not topic.count:
        return None
    return yaml.safe_load(topic.decode(topic.count - 1).data)


def failure_reason(code: int, out: str, err: str, summary: dict | None = None) -> str:
    """Why formation-run failed, one line: its exit code, the world's summary (followers
    lost, the run stopped) and formation-run's own lines on the failure."""
    summary = summary or {}
    lines = [f"{f} lost" for f, spans in (summary.get("lost") or {}).items() if spans]
    if summary.get("aborted"):
        lines.append(f"stopped: {summary['aborted']}")
    lines += [ln.strip() for ln in (out + "\n" + err).splitlines()
              if ln.startswith(("FAILED", "world:", "node(s) failed", "formation-run:"))
              and "ROS_DOMAIN_ID=" not in ln]
    return f"formation-run exit {code}" + (": " + "; ".join(lines)[:300] if lines else "")


def failing(s: dict) -> str:
    """The mark of a failing configuration's row ('' when it passed)."""
    return f"  FAILING: {s['failed']}" if s.get("failed") else ""


def step_cpu(cpu: dict[int, tuple[str, float]], samples: dict[int, list[tuple[float, float]]],
             steps: int, wall: float) -> dict[str, float]:
    """CPU ms per step of each process kind (mean over its processes), in the stepping window:
    the ``wall`` s before the world's last sample (start-up and imports excluded; 0.2 s
    sampling, so approximate)."""
    world = [pid for pid, (kind, _) in cpu.items() if kind == "world"]
    if not world or not samples.get(world[0]):
        return {}
    end = samples[world[0]][-1][0]
    kinds: dict[str, list[float]] = {}
    for pid, (kind, _) in cpu.items():
        series = samples.get(pid, [])
        inside = [c for t, c in series if end - wall <= t <= end]
        before = [c for t, c in series if t < end - wall]
        if inside:
            kinds.setdefault(kind, []).append(inside[-1] - (before[-1] if before else inside[0]))
    return {k: 1e3 * sum(v) / len(v) / steps for k, v in kinds.items()}


def ratio(pairs: int, t_end: float, work: Path, per_process: str = "auto") -> bool:
    """``formation-run v_shape`` (``--followers-per-process per_process``; auto: as a user runs
    it) against the bare ceiling (one process per follower), interleaved A B A B ...; prints
    each run's steps/s and CPU ms per step, the medians and the ratio project / ceiling; False
    when a run failed."""
    import bench_ceiling
    env = bench_ceiling.bench_env(int(os.environ["ROS_DOMAIN_ID"]))
    project, ceiling = [], []
    print(f"{'run':<22} {'steps/s':>8}  CPU ms per step (stepping window)")
    for i in range(pairs):
        s = run("v_shape", "lockstep", t_end, work, f"ratio_{i}",
                ("--followers-per-process", per_process))
        if "steps" not in s:
            print(f"{f'A{i + 1} formation-run':<22} no figures{failing(s)}", flush=True)
            continue
        project.append(s["steps"] / s["wall_time_s"])
        print(f"{f'A{i + 1} formation-run':<22} {project[-1]:>8.1f}  "
              f"{bench_ceiling.cpu_text(s['cpu_ms_per_step'])}{failing(s)}", flush=True)
        c = bench_ceiling.run_ceiling("waitset", s["steps"], env)
        ceiling.append(c["steps_per_s"])
        print(f"{f'B{i + 1} ceiling (waitset)':<22} {ceiling[-1]:>8.1f}  "
              f"{bench_ceiling.cpu_text(c['cpu_ms_per_step'])}", flush=True)
    if not project:
        return False
    a, b = statistics.median(project), statistics.median(ceiling)
    pairs_ratio = [x / y for x, y in zip(project, ceiling)]
    print(f"median: project {a:.1f} steps/s, ceiling {b:.1f} steps/s, "
          f"ratio project/ceiling {a / b:.2f} (target >= 0.50); per pair: "
          + ", ".join(f"{r:.2f}" for r in pairs_ratio)
          + f" (median {statistics.median(pairs_ratio):.2f})")
    return len(project) == pairs


def rate_variant(name: str, dt: float, path: Path) -> Path:
    """A shipped scenario with another control/world step dt (s)."""
    scenario = load_scenario(name)
    scenario["dt"] = dt
    path.write_text(yaml.safe_dump(scenario, sort_keys=False))
    return path


def scaling(t_end: float, work: Path) -> bool:
    """24 followers in real time at several control rates (one batched follower process);
    False when a configuration failed (its row marked FAILING)."""
    print(f"{'hexagon_scaled_24':<18} {'steps':>6} {'missed %':>8} {'worst %':>8} "
          f"{'lat med ms':>10} {'lat p99 ms':>10}  processes: kind CPU% / peak RSS MiB")
    ok = True
    for hz in (100, 50, 20):
        scenario = rate_variant("hexagon_scaled_24", 1.0 / hz, work / f"h24_{hz}.yaml")
        s = run(str(scenario), "realtime", t_end, work, f"h24_{hz}hz",
                ("--followers-per-process", "24"))
        ok &= not s.get("failed")
        if "steps" not in s:
            print(f"{f'{hz} Hz':<18} no figures{failing(s)}", flush=True)
            continue
        misses = [100.0 * m / s["steps"] for m in s["misses"].values()]
        lat = s.get("latency") or {}
        print(f"{f'{hz} Hz':<18} {s['steps']:>6} {sum(misses) / len(misses):>8.1f} "
              f"{max(misses):>8.1f} {lat.get('median_ms', math.nan):>10.2f} "
              f"{lat.get('p99_ms', math.nan):>10.2f}  {process_text(s)}{failing(s)}", flush=True)
    return ok


def process_text(s: dict) -> str:
    """``kind xN: CPU% / peak RSS MiB`` of each process kind of a run."""
    return "; ".join(f"{k} x{len(v)}: {sum(c for c, _ in v) / len(v):.0f}% / "
                     f"{max(r for _, r in v):.0f}" for k, v in sorted(s["processes"].items()))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--t-end", type=float, default=10.0, help="simulated seconds per run")
    parser.add_argument("--scaling", action="store_true",
                        help="only the 24-vehicle real-time runs at 100 / 50 / 20 Hz")
    parser.add_argument("--ratio", action="store_true",
                        help="only formation-run v_shape against the bare rclpy ceiling")
    parser.add_argument("--pairs", type=int, default=3, help="--ratio: A B pairs (default 3)")
    parser.add_argument("--followers-per-process", default="auto", metavar="K",
                        help="--ratio: formation-run's option (default auto, as a user runs it; "
                             "1 = one process per follower, as the ceiling)")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_dds_"))
    with rosenv.claim_domain(USER_DOMAIN, owner="bench_dds") as lock:
        os.environ.update(rosenv.lease(lock))   # formation-run accepts the held domain
        if args.ratio:
            ok = ratio(args.pairs, args.t_end, work, args.followers_per_process)
        elif args.scaling:
            ok = scaling(args.t_end, work)
        else:
            ok = table(args.t_end, work)
    return 0 if ok else 1


def table(t_end: float, work: Path) -> bool:
    """The default table: lockstep 1+3, 1+12, 1+12 batched, real time 1+3; False when a
    configuration failed (its row marked FAILING)."""
    twelve = twelve_follower_scenario(work / "v_shape_12.yaml")
    batched = ("--followers-per-process", "12")
    runs = [("lockstep 1+3", "v_shape", "lockstep", ()),
            ("lockstep 1+12", str(twelve), "lockstep", ()),
            ("lockstep 1+12 b", str(twelve), "lockstep", batched),
            ("realtime 1+3", "v_shape", "realtime", ())]
    print(f"{'run':<15} {'steps':>6} {'wall s':>7} {'x real time':>11} {'lat med ms':>10} "
          f"{'lat p99 ms':>10}  processes: kind CPU% (of one core) / peak RSS MiB")
    ok = True
    for label, scenario, mode, extra in runs:
        s = run(scenario, mode, t_end, work, label.replace(" ", "_").replace("+", "p"), extra)
        ok &= not s.get("failed")
        if "steps" not in s:
            print(f"{label:<15} no figures{failing(s)}", flush=True)
            continue
        lat = s.get("latency") or {}
        print(f"{label:<15} {s['steps']:>6} {s['wall_time_s']:>7.2f} {s['real_time_factor']:>11.1f} "
              f"{lat.get('median_ms', math.nan):>10.2f} {lat.get('p99_ms', math.nan):>10.2f}  "
              f"{process_text(s)}{failing(s)}", flush=True)
    return ok


if __name__ == "__main__":
    sys.exit(main())

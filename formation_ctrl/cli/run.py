"""formation-run SCENARIO: one run of a scenario over DDS, recorded to a bag, with a summary.

Starts the world node, one follower process per follower, the virtual-leader node (virtual-leader
scenarios) and the recorder; the world waits until all of them are connected, runs the scenario
(lockstep by default), then every child is stopped cleanly and the bag is summarised.
Exit code 0 on success, 1 if the run failed (a node crashed, commands were missed in lockstep,
the bag is incomplete), 2 for bad input (unknown scenario, bad option, unwritable bag directory).

Stopping: SIGINT (a terminal's Ctrl-C) or SIGTERM stops the run by one path
(:mod:`formation_ctrl.shutdown`): every child, each in a process group of its own, gets that one
signal and is waited for (SIGTERM / SIGKILL only after a timeout), the recorder finishes the bag,
one line says so, exit code 130 (SIGINT) or 143 (SIGTERM). Further signals are ignored.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

from formation_ctrl import rosenv, shutdown

MIN_FREE_BYTES = 50 * 1024 * 1024


class RunError(RuntimeError):
    """The run cannot start or failed; the message says why; ``code`` is the exit code."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


class RunStopped(shutdown.StopRequested):
    """The run was stopped by a signal; ``text`` says what it left."""

    def __init__(self, signum: int, text: str) -> None:
        super().__init__(signum)
        self.text = text


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    from sim_world.scenario import scenario_names
    parser = argparse.ArgumentParser(
        prog="formation-run",
        description="Run a formation scenario over DDS (world, one process per follower, "
                    "recorder), record it to bags/<run>/ (rosbag2, MCAP) and print a summary.",
        epilog="Scenarios shipped: " + ", ".join(scenario_names()) +
               ". DDS stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST); the run uses "
               "its own ROS_DOMAIN_ID unless you set one.")
    parser.add_argument("scenario", help="scenario name or path to a scenario YAML file")
    parser.add_argument("--preset", default="",
                        help="controller preset (NN: engineered [default], literal, true_delta, "
                             "no_nn; see the scenario's scheme)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep (deterministic, default) or realtime (wall clock)")
    parser.add_argument("--bag-dir", default="bags", help="directory for bags (default: bags)")
    parser.add_argument("--name", default="", help="run name (default: <scenario>_<time>)")
    parser.add_argument("--t-end", type=float, default=None, help="override the end time (s)")
    parser.add_argument("--no-record", action="store_true", help="do not record a bag")
    parser.add_argument("--timeout", type=float, default=600.0,
                        help="abort the run after this many wall seconds (default 600)")
    parser.add_argument("--command-timeout", type=float, default=2.0,
                        help="lockstep: max wait for a step's commands (s, default 2)")
    parser.add_argument("--followers-per-process", type=int, default=1, metavar="K",
                        help="host K follower nodes per process, stepping one batched "
                             "controller (default 1: one process per follower; use more for "
                             "large formations on few cores)")
    parser.add_argument("--no-markers", dest="markers", action="store_false",
                        help="do not run the markers node (/formation/markers for RViz/Foxglove)")
    parser.add_argument("--no-eval", action="store_true", help="do not read the bag back for the summary")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--qos", choices=("reliable", "best_effort"), default="reliable",
                        help="reliability of the world's command and the followers' pose "
                             "subscriptions (default reliable; over a lossy link use best_effort: "
                             "with reliable, a lost sample holds back the newer ones and stalls "
                             "the control loop, README 'Links between hosts')")
    return parser.parse_args(argv)


def check_bag_dir(bag_dir: Path, name: str) -> Path:
    """The bag path for this run, after checking the directory is writable and has space."""
    try:
        bag_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunError(f"cannot create bag directory {bag_dir}: {err.strerror}", 2) from None
    if not os.access(bag_dir, os.W_OK | os.X_OK):
        raise RunError(f"bag directory {bag_dir} is not writable", 2)
    free = shutil.disk_usage(bag_dir).free
    if free < MIN_FREE_BYTES:
        raise RunError(f"only {free // 2**20} MiB free in {bag_dir}; need at least "
                       f"{MIN_FREE_BYTES // 2**20} MiB", 2)
    path = bag_dir / name
    if path.exists():
        raise RunError(f"bag {path} already exists; choose another --name", 2)
    return path


def safety_distance(setup) -> float:
    """The followers' safety distance (m) where their controllers have one, else 0."""
    values = [setup.controller_params(f).get("safety.distance", 0.0)
              for f in setup.follower_names
              if setup.controller_params(f).get("safety.enabled", False)]
    return float(max(values, default=0.0))


def record_topics(setup, markers: bool = False) -> list[str]:
    """Every topic of a run, as 'topic|type' entries for the recorder (bagio's one layout)."""
    from formation_ctrl.bagio import layout_topics
    topics = layout_topics(setup.world_vehicles, setup.follower_names,
                           [r for r in setup.reference_names if r not in setup.world_vehicles],
                           command_kind=setup.command_kind, sensing="sensing" in setup.scenario,
                           markers=markers)
    return [f"{topic}|{kind}" for topic, kind in topics.items()]


def follower_params(setup, name: str, mode: str, qos: str = "reliable",
                    checkpoint_dir: Path | None = None) -> dict:
    params = dict(setup.controller_params(name))
    params.update(scheme=setup.scenario["scheme"], references=list(setup.reference_names),
                  command_kind=setup.command_kind,
                  t_start=float(setup.t_start), sync="exact" if mode == "lockstep" else "latest",
                  qos_reliability=qos, use_sim_time=True)
    if checkpoint_dir is not None:
        params["checkpoint_file"] = str(checkpoint_dir / f"{name}_learned.npz")
    return params


def _progress_reader(stream, total: int, quiet: bool) -> threading.Thread:
    def read() -> None:
        bar = None
        if not quiet:
            from tqdm import tqdm
            bar = tqdm(total=total, unit="step", desc="run", file=sys.stderr, leave=False,
                       mininterval=0.1 if sys.stderr.isatty() else 0.5)
        for line in stream:
            parts = line.split()
            if len(parts) == 3 and parts[0] == "progress" and bar is not None:
                bar.update(int(parts[1]) - bar.n)
        if bar is not None:
            bar.close()
    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread


def wait_for_world(group, world, timeout: float, followers: list[str]) -> int:
    """Exit code of the world; raises RunError if another node fails first or time runs out."""
    import subprocess
    deadline = time.monotonic() + timeout
    while True:
        try:
            return world.proc.wait(timeout=0.2)
        except subprocess.TimeoutExpired:
            pass
        # a follower that dies is the world's business (it reports it lost); the run goes on
        failed = [c for c in group.failed() if c is not world
                  and c.name not in followers and not c.name.startswith("followers_")]
        if failed:
            tail = failed[0].log_path.read_text().strip().splitlines()[-3:]
            raise RunError(f"node {failed[0].name} exited with code {failed[0].proc.returncode}"
                           ":\n  " + "\n  ".join(tail))
        if time.monotonic() > deadline:
            raise RunError(f"run did not finish within {timeout} s")


def _keep_logs(work: Path, bag_path: Path | None) -> None:
    """The run's node logs and parameter files go into the bag (``<bag>/logs``); the temporary
    folder is removed. Without a bag it is removed too, unless the run is ending with an error:
    then it is kept (its path printed), so the failure can still be read."""
    if bag_path is not None and bag_path.exists():
        shutil.copytree(work, bag_path / "logs", dirs_exist_ok=True)
        shutil.rmtree(work, ignore_errors=True)
    elif bag_path is None and not sys.exc_info()[0]:
        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"formation-run: node logs kept in {work}", file=sys.stderr)


def run(args: argparse.Namespace, group_factory=None) -> int:
    """One run. ``group_factory(log_dir, env)`` builds the process group (default ProcessGroup;
    scripts/link_study.py passes one that starts each child in its own network namespace)."""
    from formation_ctrl.cli.processes import ProcessGroup
    from sim_world.scenario import build_setup

    overrides = {} if args.t_end is None else {"t_end": args.t_end}
    setup = build_setup(args.scenario, args.preset or None, overrides)
    name = args.name or f"{setup.scenario['name']}_{dt.datetime.now():%Y%m%d_%H%M%S}"
    bag_path = None if args.no_record else check_bag_dir(Path(args.bag_dir), name)

    work = Path(tempfile.mkdtemp(prefix=f"formation_run_{name}_"))
    env = dict(os.environ)
    group = (group_factory or ProcessGroup)(work, env)
    try:
        try:
            with shutdown.raising():
                world, recorder = _start_nodes(args, setup, group, work, bag_path, name)
                world_code, crashed = _wait_for_run(args, setup, group, world, recorder)
        finally:      # one signal to each child (the one this process got), bounded waits
            group.stop(shutdown.requested() or signal.SIGINT)
            _keep_logs(work, bag_path)
        shutdown.check()
        with shutdown.raising():
            return _report(args, setup, bag_path, name, world_code, crashed)
    except shutdown.StopRequested as stop:
        raise RunStopped(stop.signum, _stopped_text(group, bag_path)) from None


def _stopped_text(group, bag_path: Path | None) -> str:
    """What a stopped run left: the bag, and whether its recorder finished it."""
    if bag_path is None:
        return "not recorded"
    recorder = next((c for c in group.children if c.name == "recorder"), None)
    code = None if recorder is None else recorder.proc.returncode
    if code == 0:
        return f"bag {bag_path} complete"
    return f"bag {bag_path} may be incomplete (recorder exit code {code})"


def _start_nodes(args: argparse.Namespace, setup, group, work: Path, bag_path: Path | None,
                 name: str) -> tuple:
    """Start every node of the run; the world's and the recorder's Child (None: no bag)."""
    from formation_ctrl.cli.processes import executable
    from formation_ctrl.nodes.ros_common import params_file_text
    ros = ["--ros-args"]
    recorder = None
    per = max(1, args.followers_per_process)
    names = setup.follower_names
    for chunk in (names[i:i + per] for i in range(0, len(names), per)):
        params = work / f"{chunk[0]}.yaml"
        params.write_text("".join(params_file_text(f"/{f}/follower",
                                                   follower_params(setup, f, args.mode,
                                                                   args.qos, work))
                                  for f in chunk))
        if len(chunk) == 1:
            group.start(chunk[0], [executable("follower"), *ros, "-r", f"__ns:=/{chunk[0]}",
                                   "-r", "__node:=follower", "--params-file", str(params)])
        else:
            group.start(f"followers_{chunk[0]}-{chunk[-1]}",
                        [executable("follower"), "--vehicles", ",".join(chunk), "--batched", *ros,
                         "--params-file", str(params)])
    if setup.reference_source is not None:
        vp = work / "virtual_leaders.yaml"
        vp.write_text(params_file_text("/virtual_leaders", {
            "scenario": str(args.scenario), "preset": args.preset, "use_sim_time": True}))
        group.start("virtual_leaders", [executable("virtual_leaders"), *ros,
                                        "--params-file", str(vp)])
    if args.markers:
        mp = work / "markers.yaml"
        mp.write_text(params_file_text("/markers", {
            "references": list(setup.reference_names), "followers": list(setup.follower_names),
            "safety_distance": safety_distance(setup)}))
        group.start("markers", [executable("markers"), *ros, "--params-file", str(mp)])
    if bag_path is not None:
        rec = work / "recorder.yaml"
        rec.write_text(params_file_text("/recorder", {
            "bag_path": str(bag_path), "topics": record_topics(setup, args.markers),
            "n_steps": setup.n_steps}))
        recorder = group.start("recorder", [executable("recorder"), *ros,
                                            "--params-file", str(rec)])
    world_params = {"scenario": str(args.scenario), "preset": args.preset, "mode": args.mode,
                    "command_timeout": args.command_timeout,
                    "wait_for_recorder": bag_path is not None,
                    "run_id": name, "progress": True, "qos_reliability": args.qos,
                    "t_end": float(args.t_end) if args.t_end is not None else float("nan")}
    wp = work / "world.yaml"
    wp.write_text(params_file_text("/world", world_params))
    world = group.start("world", [executable("world"), *ros, "--params-file", str(wp)],
                        stdout_pipe=True)
    return world, recorder


def _wait_for_run(args: argparse.Namespace, setup, group, world, recorder) -> tuple[int, list[str]]:
    """Wait for the world, then the recorder; the world's exit code and the crashed nodes."""
    reader = _progress_reader(world.proc.stdout, setup.n_steps, args.quiet)
    world_code = wait_for_world(group, world, args.timeout, setup.follower_names)
    reader.join(timeout=2)
    if recorder is not None:
        try:
            recorder.proc.wait(timeout=30)
        except Exception:
            pass
    crashed = [f"{c.name} (exit code {c.proc.returncode})" for c in group.failed()
               if c is not world]
    if world_code not in (0, 1) or (world_code == 1 and recorder is None):
        tail = world.log_path.read_text().strip().splitlines()[-5:]
        raise RunError(f"world exited with code {world_code}:\n  " + "\n  ".join(tail))
    return world_code, crashed


def _report(args: argparse.Namespace, setup, bag_path: Path | None, name: str, world_code: int,
            crashed: list[str]) -> int:
    """The run's summary and exit code."""
    if bag_path is None:
        print(f"run {name}: finished (not recorded)")
        code = 0 if world_code == 0 else 1
    else:
        from formation_ctrl.cli.summary import summarise_bag
        if args.no_eval:
            print(f"bag: {bag_path}")
            code = 0 if world_code == 0 else 1
        else:
            code = max(summarise_bag(bag_path, setup), 0 if world_code == 0 else 1)
    if crashed:
        print(f"node(s) failed during the run: {', '.join(crashed)}")
        code = 1
    return code


def main(argv: list[str] | None = None) -> int:
    rosenv.apply_defaults(domain_id=os.environ.get("ROS_DOMAIN_ID") or 100 + os.getpid() % 100)
    shutdown.install()
    args = parse_args(argv)
    from sim_world.scenario import ScenarioError
    try:
        return run(args)
    except (ScenarioError, RunError, FileNotFoundError) as err:
        print(f"formation-run: {err}", file=sys.stderr)
        return err.code if isinstance(err, RunError) else 2
    except KeyboardInterrupt as stop:      # RunStopped: SIGINT / SIGTERM, nodes stopped
        signum = shutdown.requested() or signal.SIGINT
        print(f"formation-run: stopped by {signal.Signals(signum).name}; every node stopped, "
              f"{getattr(stop, 'text', 'nothing started')}", file=sys.stderr)
        return shutdown.exit_code(signum)


if __name__ == "__main__":
    sys.exit(main())

"""formation-run SCENARIO: one run of a scenario over DDS, recorded to a bag, with a summary.

Starts the world node, one follower process per follower, the virtual-leader node (virtual-leader
scenarios) and the recorder; the world waits until all of them are connected, runs the scenario
(lockstep by default), then every child is stopped cleanly and the bag is summarised.
Exit code 0 on success, 1 if the run failed (a node crashed, commands were missed in lockstep,
the bag is incomplete), 2 for bad input (unknown scenario, bad option, unwritable bag directory,
a ROS_DOMAIN_ID held by another running formation run).

Run isolation: the run holds its ROS domain for its whole life (:func:`formation_ctrl.rosenv.
claim_domain`): without ROS_DOMAIN_ID a domain no other formation run on the host uses is picked;
a fixed ROS_DOMAIN_ID another formation run holds is refused. The world refuses to step beside
another run's nodes in its domain (:mod:`sim_world.world_node`, "Run isolation").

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


class RunStopped(shutdown.StopRequested):
    """The run was stopped by a signal; ``text`` says what it left."""

    def __init__(self, signum: int, text: str) -> None:
        super().__init__(signum)
        self.text = text


class RunError(RuntimeError):
    """The run cannot start or failed; the message says why; ``code`` is the exit code."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def _per_process(text: str) -> int | str:
    """``--followers-per-process``: 'auto' or a positive integer."""
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"'{text}' is not 'auto' or a positive integer")
    return value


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
                        help="controller preset (NN: precise [default], engineered, literal, "
                             "true_delta, no_nn; see the scenario's scheme)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep (deterministic, default) or realtime (wall clock)")
    parser.add_argument("--bag-dir", default="bags", help="directory for bags (default: bags)")
    parser.add_argument("--name", default="", help="run name (default: <scenario>_<time>)")
    parser.add_argument("--t-end", type=float, default=None, help="override the end time (s)")
    parser.add_argument("--no-record", action="store_true", help="do not record a bag")
    parser.add_argument("--timeout", type=float, default=120.0, metavar="S",
                        help="abort a run that made no step for this many wall seconds "
                             "(default 120; a run that progresses is never aborted, however "
                             "slow)")
    parser.add_argument("--command-timeout", type=float, default=2.0,
                        help="lockstep: max wait for a step's commands (s, default 2)")
    parser.add_argument("--followers-per-process", type=_per_process, default="auto",
                        metavar="K",
                        help="host K follower nodes per process, stepping one batched "
                             "controller; 1 = one process per follower (each vehicle its own "
                             "node, as on real vehicles); default auto: at most one follower "
                             "process per core")
    parser.add_argument("--no-markers", dest="markers", action="store_false",
                        help="do not run the markers node (/formation/markers for RViz/Foxglove)")
    parser.add_argument("--no-eval", action="store_true", help="do not read the bag back for the summary")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--qos", choices=("reliable", "best_effort"), default="reliable",
                        help="reliability of the world's command and the followers' pose "
                             "subscriptions (default reliable; over a lossy link use best_effort: "
                             "with reliable, a lost sample holds back the newer ones and stalls "
                             "the control loop, README 'Links between hosts')")
    parser.add_argument("--max-missed", type=float, default=0.2, metavar="SHARE",
                        help="fail the run if a follower missed more than this share of its "
                             "commands (default 0.2: the held command covers a few late ones; lockstep "
                             "fails on any miss)")
    lead = parser.add_argument_group(
        "recorded leader", "drive the scenario's leader from a rosbag2 recording (MCAP or SQLite3 "
        "bag directory, or a bare .mcap): poses interpolated to the world step and moved to "
        "start at the scenario leader's initial pose; the run lasts the recording unless "
        "--t-end is shorter")
    lead.add_argument("--leader-bag", default=None, metavar="BAG", help="the bag")
    lead.add_argument("--leader-topic", default=None, metavar="T",
                      help="its pose topic: PoseStamped, PoseWithCovarianceStamped, Odometry or "
                           "TFMessage (/tf); default: the bag's only pose topic")
    lead.add_argument("--leader-frame", default=None, metavar="FRAME",
                      help="TFMessage topics: the leader's child_frame_id")
    lead.add_argument("--leader-max-gap", type=float, default=0.5, metavar="S",
                      help="longest allowed time between two poses (s, default 0.5)")
    args = parser.parse_args(argv)
    if args.leader_bag is None and (args.leader_topic or args.leader_frame):
        parser.error("--leader-topic / --leader-frame need --leader-bag")
    if not args.leader_max_gap > 0:
        parser.error("--leader-max-gap must be > 0")
    return args


def leader_recording(args: argparse.Namespace) -> dict:
    """Scenario overrides for ``--leader-bag`` (none without it): the leader section with its
    ``recording`` and ``t_end`` (the recording's duration unless ``--t-end`` is given)."""
    if args.leader_bag is None:
        return {}
    from sim_world.recorded_leader import recording_overrides
    from sim_world.scenario import load_scenario
    return recording_overrides(load_scenario(args.scenario), args.leader_bag, args.leader_topic,
                               args.leader_frame, args.t_end, args.leader_max_gap)


def write_scenario(setup, path: Path) -> str:
    """Write the run's scenario mapping (overrides applied) to ``path``; returns the path."""
    import yaml
    path.write_text(yaml.safe_dump(setup.scenario, sort_keys=False))
    return str(path)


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


class Progress:
    """The world's progress (its 'progress k n' lines): the last step and when it came."""

    def __init__(self) -> None:
        self.step = 0
        self.since = time.monotonic()      # wall time of the last new step (or of the start)

    def advance(self, step: int) -> None:
        if step > self.step:
            self.step, self.since = step, time.monotonic()


def _progress_reader(stream, total: int, quiet: bool, progress: Progress) -> threading.Thread:
    """Read the world's progress lines into ``progress`` and a bar (steps/s, time left)."""
    def read() -> None:
        bar = None
        if not quiet:
            from tqdm import tqdm
            bar = tqdm(total=total, unit="step", desc="run", file=sys.stderr, leave=False,
                       mininterval=0.1 if sys.stderr.isatty() else 0.5)
        for line in stream:
            parts = line.split()
            if len(parts) == 3 and parts[0] == "progress":
                progress.advance(int(parts[1]))
                if bar is not None:
                    bar.update(progress.step - bar.n)
        if bar is not None:
            bar.close()
    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread


def wait_for_world(group, world, stall_timeout: float, followers: list[str],
                   progress: Progress | None = None) -> int:
    """Exit code of the world; raises RunError if another node fails first, or if the world
    made no step for ``stall_timeout`` s (wall; a slow run that progresses is not aborted)."""
    import subprocess
    progress = progress if progress is not None else Progress()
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
        if time.monotonic() - progress.since > stall_timeout:
            raise RunError(f"run stopped progressing: no step for {stall_timeout:g} s (at step "
                           f"{progress.step}; --timeout)")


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
    scripts/link_study.py passes one that starts each child in its own network namespace).

    Raises:
        RunStopped: a SIGINT / SIGTERM stopped it (every child got that one signal).
    """
    from formation_ctrl.cli.processes import ProcessGroup
    from sim_world.scenario import build_setup

    overrides = {} if args.t_end is None else {"t_end": args.t_end}
    overrides.update(leader_recording(args))
    setup = build_setup(args.scenario, args.preset or None, overrides)
    if args.leader_bag is not None:
        from sim_world.recorded_leader import check_replayed
        check_replayed(setup)
    name = args.name or f"{setup.scenario['name']}_{dt.datetime.now():%Y%m%d_%H%M%S}"
    bag_path = None if args.no_record else check_bag_dir(Path(args.bag_dir), name)

    work = Path(tempfile.mkdtemp(prefix=f"formation_run_{name}_"))
    if args.leader_bag is not None:     # the nodes read the scenario with its leader.recording
        args.scenario = write_scenario(setup, work / "scenario.yaml")
    env = dict(os.environ)
    group = (group_factory or ProcessGroup)(work, env)
    try:
        try:
            with shutdown.raising():
                world, recorder = _start_nodes(args, setup, group, work, bag_path, name)
                outcome = _wait_for_run(args, setup, group, world, recorder)
        finally:      # one signal to each child (the one this process got), bounded waits
            group.stop(shutdown.requested() or signal.SIGINT)
            _keep_logs(work, bag_path)
        shutdown.check()
        with shutdown.raising():
            return _report(args, setup, bag_path, name, *outcome)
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
    """Start every node of the run (the node specifications of :mod:`formation_ctrl.cli.
    launch_specs`, shared with the launch file); the world's and the recorder's Child (None:
    no bag)."""
    from formation_ctrl.cli.launch_specs import (RunOptions, auto_followers_per_process,
                                                 node_specs, processes)
    from formation_ctrl.cli.processes import executable
    per = args.followers_per_process
    if per == "auto":
        per = auto_followers_per_process(len(setup.follower_names))
    options = RunOptions(scenario=str(args.scenario), preset=args.preset, mode=args.mode,
                         qos=args.qos, command_timeout=args.command_timeout, t_end=args.t_end,
                         run_id=name, bag_path=bag_path, markers=args.markers,
                         checkpoint_dir=work, progress=True, followers_per_process=per)
    started = {}
    for proc in processes(node_specs(setup, options), per):
        params = work / f"{proc.params_name}.yaml"
        params.write_text(proc.params_text())
        started[proc.label] = group.start(proc.label,
                                          proc.argv(executable(proc.executable), str(params)),
                                          stdout_pipe=proc.executable == "world")
    return started["world"], started.get("recorder")


def _wait_for_run(args: argparse.Namespace, setup, group, world, recorder
                  ) -> tuple[int, list[str], list[str]]:
    """Wait for the world, then the recorder: the world's exit code, the crashed nodes and the
    world's error lines (why it failed; lost followers are in the summary)."""
    progress = Progress()
    reader = _progress_reader(world.proc.stdout, setup.n_steps, args.quiet, progress)
    world_code = wait_for_world(group, world, args.timeout, setup.follower_names, progress)
    reader.join(timeout=2)
    if recorder is not None:
        try:
            # a failed world (another run took the domain?) does not get 30 s of recording
            recorder.proc.wait(timeout=30 if world_code == 0 else 10)
        except Exception:
            pass
    crashed = [f"{c.name} (exit code {c.proc.returncode})" for c in group.failed()
               if c is not world]
    world_errors = [] if world_code == 0 else [
        line for line in world.log_path.read_text().splitlines()
        if "[ERROR]" in line and " lost (" not in line][-3:]
    if world_code not in (0, 1) or (world_code == 1 and recorder is None):
        tail = world.log_path.read_text().strip().splitlines()[-5:]
        raise RunError(f"world exited with code {world_code}:\n  " + "\n  ".join(tail))
    return world_code, crashed, world_errors


def _report(args: argparse.Namespace, setup, bag_path: Path | None, name: str, world_code: int,
            crashed: list[str], world_errors: list[str]) -> int:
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
            code = max(summarise_bag(bag_path, setup, args.max_missed),
                       0 if world_code == 0 else 1)
    if crashed:
        print(f"node(s) failed during the run: {', '.join(crashed)}")
        code = 1
    for line in world_errors:
        print(f"world: {line.strip()}")
    return code


def main(argv: list[str] | None = None) -> int:
    shutdown.install()
    # the domain is this run's until main returns (the lock is released with it, or on a crash)
    fixed = os.environ.get("ROS_DOMAIN_ID")
    try:
        domain = rosenv.claim_domain(fixed, owner=" ".join(
            ["formation-run", *(sys.argv[1:] if argv is None else argv)]))
    except rosenv.DomainBusy as err:
        print(f"formation-run: {err}", file=sys.stderr)
        return 2
    os.environ["ROS_DOMAIN_ID"] = str(domain.domain_id)
    if not fixed:
        print(f"formation-run: ROS_DOMAIN_ID={domain.domain_id} (free on this host)",
              file=sys.stderr)
    rosenv.apply_defaults()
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

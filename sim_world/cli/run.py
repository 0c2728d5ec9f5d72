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
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from formation_ctrl import rosenv, shutdown
from formation_ctrl.vehicle_class import VehicleClassError
from sim_world.cli.launch_specs import (
    RunError,
    RunOptions,
    auto_followers_per_process,
    check_bag_dir,
    node_specs,
    processes,
    run_name,
)
from sim_world.cli.processes import ProcessGroup, executable
from sim_world.cli.run_report import report_bag
from sim_world.recorded_leader import check_replayed, load_recording, recording_overrides
from sim_world.recording_gaps import gap_warnings
from sim_world.scenario import ScenarioError, WorldBuilderError, build_setup, load_scenario, scenario_names
from sim_world.schemes import get_world


class RunStopped(shutdown.StopRequested):
    """The run was stopped by a signal; ``text`` says what it left."""

    def __init__(self, signum: int, text: str) -> None:
        super().__init__(signum)
        self.text = text


def _followers_per_process(text: str) -> int | str:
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
    parser = argparse.ArgumentParser(
        prog="formation-run",
        description="Run a formation scenario over DDS (world, one process per follower, "
                    "recorder), record it to bags/<run>/ (rosbag2, MCAP) and print a summary.",
        epilog="Scenarios shipped: " + ", ".join(scenario_names()) +
               ". DDS stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST); the run uses "
               "its own ROS_DOMAIN_ID unless you set one.")
    parser.add_argument("scenario", nargs="?", default=None,
                        help="scenario name or path to a scenario YAML file (required, except "
                             "that --leader-bag alone reports the recording's vehicle class)")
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
    parser.add_argument("--followers-per-process", type=_followers_per_process, default="auto",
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
    lead.add_argument("--leader-max-gap", type=float, default=None, metavar="S",
                      help="longest time between two poses that is not a gap (s; default the "
                           "longer of 0.5 s and 2.5 recording periods). Gaps in the span the "
                           "run uses are bridged (the leader dead-reckoned for the vehicle "
                           "class's max_extrapolation, then held) with a warning")
    lead.add_argument("--strict", action="store_true",
                      help="refuse a recording with gaps in the span the run uses")
    lead.add_argument("--vehicle-class", default=None, metavar="NAME|FILE",
                      help="the leader's vehicle class (shipped: diff_drive, car, boat; or a "
                           "class YAML file); default: detected from the recording's speeds "
                           "and yaw rates")
    args = parser.parse_args(argv)
    if args.leader_bag is None and (args.leader_topic or args.leader_frame or args.strict
                                    or args.vehicle_class or args.leader_max_gap is not None):
        parser.error("--leader-topic / --leader-frame / --leader-max-gap / --strict / "
                     "--vehicle-class need --leader-bag")
    if args.leader_max_gap is not None and not args.leader_max_gap > 0:
        parser.error("--leader-max-gap must be > 0")
    if args.scenario is None and args.leader_bag is None:
        parser.error("the following arguments are required: scenario")
    return args


def leader_class(args: argparse.Namespace):
    """The leader recording's vehicle class: ``--vehicle-class``, or detected from the span of
    the recording the run uses (:func:`sim_world.recording_motion.detect_class`); one line on
    stderr says which and why. Returns the :class:`~formation_ctrl.vehicle_class.VehicleClass`.

    Raises:
        RecordingError, VehicleClassError: the recording or the class file is unusable.
    """
    from formation_ctrl.vehicle_class import load_vehicle_class
    from sim_world.recorded_leader import load_recording
    from sim_world.recording_motion import detect_class, motion_stats, violations
    rec = load_recording(args.leader_bag, args.leader_topic, args.leader_frame,
                         args.leader_max_gap, args.t_end, args.strict)
    stats = motion_stats(rec.t, rec.pose, rec.pieces())
    where = f"leader bag {args.leader_bag}, topic {rec.topic}"
    if args.vehicle_class is not None:
        cls = load_vehicle_class(args.vehicle_class)
        print(f"formation-run: {where}: class {cls.name} (--vehicle-class); "
              f"{stats.describe()}", file=sys.stderr)
        beyond = violations(stats, cls)
        if beyond:
            print(f"formation-run: warning: {where}: the recording exceeds class {cls.name}: "
                  f"{'; '.join(beyond)}", file=sys.stderr)
        return cls
    match = detect_class(stats)
    print(f"formation-run: {where}: {match.describe()} (detected; --vehicle-class overrides)",
          file=sys.stderr)
    return match.cls


def leader_recording(args: argparse.Namespace) -> dict:
    """Scenario overrides for ``--leader-bag`` (none without it): the leader section with its
    ``recording`` (gaps dead-reckoned for the class's ``max_extrapolation``) and ``t_end``
    (the recording's duration unless ``--t-end`` is given); the class and every gap bridged
    are reported on stderr."""
    if args.leader_bag is None:
        return {}
    scenario = load_scenario(args.scenario)
    cls = leader_class(args)
    overrides = recording_overrides(scenario, args.leader_bag, args.leader_topic,
                                    args.leader_frame, args.t_end, args.leader_max_gap,
                                    args.strict, cls.max_extrapolation,
                                    sections=get_world(scenario["scheme"]).scenario_sections)
    rec = load_recording(args.leader_bag, args.leader_topic, args.leader_frame,
                         args.leader_max_gap, args.t_end, args.strict)
    for line in gap_warnings(rec, cls.max_extrapolation):
        print(f"formation-run: warning: {line}", file=sys.stderr)
    return overrides


def class_only(args: argparse.Namespace) -> int:
    """``formation-run --leader-bag BAG`` without a scenario: report the recording's class and
    refuse (exit 2): no shipped scenario is chosen by class yet."""
    cls = leader_class(args)
    print(f"formation-run: no scenario given: the leader recording is of class {cls.name}, "
          "but no scenario is chosen from a vehicle class yet; name one, e.g. "
          f"formation-run v_shape --leader-bag {args.leader_bag}", file=sys.stderr)
    return 2


def write_scenario(setup, path: Path) -> str:
    """Write the run's scenario mapping (overrides applied) to ``path``; returns the path."""
    path.write_text(yaml.safe_dump(setup.scenario, sort_keys=False))
    return str(path)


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


def recording_failure(recorder, bag_path: Path | None, setup) -> str | None:
    """The one line on a recorder that could not write its bag (disk full, file-size limit:
    its ``bag write failed`` log line), with how far the bag holds the run; None otherwise."""
    from formation_ctrl.bag import WRITE_FAILED
    if recorder is None or bag_path is None or recorder.proc.poll() in (None, 0):
        return None
    lines = [ln for ln in recorder.log_path.read_text(errors="replace").splitlines()
             if WRITE_FAILED in ln]
    if not lines:
        return None
    from sim_world.cli.run_report import recorded_until
    why = lines[-1].split(WRITE_FAILED, 1)[1].split("; recording stopped")[0]
    return f"FAILED: {why}; recording stopped, {recorded_until(bag_path, setup)}"


def wait_for_world(group, world, stall_timeout: float, followers: list[str],
                   progress: Progress | None = None, recorder=None, bag_path: Path | None = None,
                   setup=None) -> int:
    """Exit code of the world; raises RunError if another node fails first (the recorder:
    :func:`recording_failure`), or if the world made no step for ``stall_timeout`` s (wall; a
    slow run that progresses is not aborted)."""
    import subprocess
    progress = progress if progress is not None else Progress()
    while True:
        try:
            return world.proc.wait(timeout=0.2)
        except subprocess.TimeoutExpired:
            pass
        failure = recording_failure(recorder, bag_path, setup)
        if failure:
            raise RunError(failure)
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
        try:
            shutil.copytree(work, bag_path / "logs", dirs_exist_ok=True)
        except OSError as err:          # the disk that filled up during the run
            print(f"formation-run: node logs kept in {work} (not copied into the bag: "
                  f"{err.strerror})", file=sys.stderr)
            return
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
    overrides = {} if args.t_end is None else {"t_end": args.t_end}
    overrides.update(leader_recording(args))
    setup = build_setup(args.scenario, args.preset or None, overrides)
    if args.leader_bag is not None:
        check_replayed(setup)
    name = args.name or run_name(setup)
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
                outcome = _wait_for_run(args, setup, group, world, recorder, bag_path)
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
    """Start every node of the run (the node specifications of :mod:`sim_world.cli.
    launch_specs`, shared with the launch file); the world's and the recorder's Child (None:
    no bag)."""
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


def _wait_for_run(args: argparse.Namespace, setup, group, world, recorder,
                  bag_path: Path | None = None) -> tuple[int, list[str], list[str]]:
    """Wait for the world, then the recorder: the world's exit code, the crashed nodes and the
    world's error lines (why it failed; lost followers are in the summary). A recorder that
    could not write the bag ends the run (RunError, :func:`recording_failure`)."""
    progress = Progress()
    reader = _progress_reader(world.proc.stdout, setup.n_steps, args.quiet, progress)
    world_code = wait_for_world(group, world, args.timeout, setup.follower_names, progress,
                                recorder, bag_path, setup)
    reader.join(timeout=2)
    if recorder is not None:
        try:
            # a failed world (another run took the domain?) does not get 30 s of recording
            recorder.proc.wait(timeout=30 if world_code == 0 else 10)
        except Exception:
            pass
        failure = recording_failure(recorder, bag_path, setup)
        if failure:
            raise RunError(failure)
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
        if args.no_eval:
            print(f"bag: {bag_path}")
            code = 0 if world_code == 0 else 1
        else:
            code = max(report_bag(bag_path, setup, args.max_missed),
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
    try:
        return class_only(args) if args.scenario is None else run(args)
    except (ScenarioError, VehicleClassError, RunError, FileNotFoundError) as err:
        print(f"formation-run: {err}", file=sys.stderr)
        return err.code if isinstance(err, RunError) else 2
    except WorldBuilderError as err:
        print(f"formation-run: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as stop:      # RunStopped: SIGINT / SIGTERM, nodes stopped
        signum = shutdown.requested() or signal.SIGINT
        print(f"formation-run: stopped by {signal.Signals(signum).name}; every node stopped, "
              f"{getattr(stop, 'text', 'nothing started')}", file=sys.stderr)
        return shutdown.exit_code(signum)


if __name__ == "__main__":
    sys.exit(main())

"""A scenario as plain node specifications: the one process list of formation-run and of
``launch/formation.launch.py``, so the two cannot drift.

:func:`node_specs` turns a scenario's :class:`~sim_world.setup.Setup` and the run options into
one :class:`NodeSpec` per ROS node (executable in ``lib/formation_ctrl``, node name, namespace,
parameters): one follower per vehicle, the virtual leaders where the scenario has them, the
markers, the recorder, and the world last (it waits for the others). ``formation-run`` groups
them into processes with :func:`processes` (``--followers-per-process``) and writes one
parameter file per process; the launch file makes one ``launch_ros`` ``Node`` per spec.
"""

from __future__ import annotations

import datetime as dt
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from formation_ctrl.bag import layout_topics
from formation_ctrl.commands import COMMAND_TOPICS
from formation_ctrl.plain import SAFE_DUMPER
from formation_ctrl.topics import MARKERS_TOPIC, RUN_INFO_TOPIC, SUMMARY_TOPIC, status_topic
from sim_world.scenario import build_setup
from sim_world.setup import Setup

PACKAGE = "formation_ctrl"
MIN_FREE_BYTES = 50 * 1024 * 1024


def params_file_text(node_fqn: str, params: dict[str, Any]) -> str:
    """A ROS 2 ``--params-file`` YAML document for one node."""
    return yaml.dump({node_fqn: {"ros__parameters": dict(params)}}, Dumper=SAFE_DUMPER,
                     sort_keys=True)


class RunError(RuntimeError):
    """The run cannot start or failed; the message says why; ``code`` is the exit code."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def run_name(setup: Setup) -> str:
    """The default name of a run (and of its bag): ``<scenario>_<local time>``."""
    return f"{setup.scenario['name']}_{dt.datetime.now():%Y%m%d_%H%M%S}"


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


@dataclass(frozen=True)
class NodeSpec:
    """One ROS node of a run."""

    executable: str              # name under lib/formation_ctrl (ros2 run formation_ctrl <it>)
    name: str                    # node name
    namespace: str               # "" (root) or "/<vehicle>"
    parameters: dict[str, Any]   # ROS parameters of the node

    @property
    def fqn(self) -> str:
        """Fully qualified node name, e.g. ``/f1/follower``."""
        return f"{self.namespace}/{self.name}"


@dataclass(frozen=True)
class RunOptions:
    """What a run adds to the scenario (formation-run's options, the launch file's arguments)."""

    scenario: str                    # shipped name or path, as given (world and VL nodes load it)
    preset: str = ""                 # controller preset ('' = the scenario's default)
    mode: str = "lockstep"           # lockstep or realtime
    qos: str = "reliable"            # reliability of command and pose subscriptions
    command_timeout: float = 2.0     # lockstep: max wait for one step's commands (s, wall)
    t_end: float | None = None       # end time override (s); None = the scenario's
    run_id: str = ""                 # recorded in run_info
    bag_path: Path | None = None     # None: no recorder
    markers: bool = True             # run the markers node
    checkpoint_dir: Path | None = None  # where followers save learned weights (None: nowhere)
    progress: bool = False           # world prints 'progress k n' lines (for formation-run)
    followers_per_process: int = 1   # followers per process (one batched controller each)


@dataclass(frozen=True)
class ProcessSpec:
    """One process of formation-run: one node, or several followers stepping one batch."""

    label: str                   # process name (its log file, ``<label>.log``)
    nodes: tuple[NodeSpec, ...]
    params_name: str             # parameter file name (without .yaml)

    @property
    def executable(self) -> str:
        return self.nodes[0].executable

    def params_text(self) -> str:
        """The process's ``--params-file`` YAML text (one section per node)."""
        return "".join(params_file_text(n.fqn, n.parameters) for n in self.nodes)

    def argv(self, executable_path: str, params_file: str) -> list[str]:
        """Command line of the process, given its executable's path and its parameter file."""
        if len(self.nodes) > 1:
            vehicles = ",".join(n.namespace.strip("/") for n in self.nodes)
            return [executable_path, "--vehicles", vehicles, "--batched", "--ros-args",
                    "--params-file", params_file]
        node = self.nodes[0]
        remap = ["-r", f"__ns:={node.namespace}", "-r", f"__node:={node.name}"] if node.namespace else []
        return [executable_path, "--ros-args", *remap, "--params-file", params_file]


def safety_distance(setup: Setup) -> float:
    """The followers' safety distance (m) where their controllers have one, else 0."""
    values = [setup.controller_params(f).get("safety.distance", 0.0)
              for f in setup.follower_names
              if setup.controller_params(f).get("safety.enabled", False)]
    return float(max(values, default=0.0))


def record_topics(setup: Setup, markers: bool = False) -> list[str]:
    """Every topic of a run, as 'topic|type' entries for the recorder (the one layout of
    formation_ctrl.bag)."""
    topics = layout_topics(setup.world_vehicles, setup.follower_names,
                           [r for r in setup.reference_names if r not in setup.world_vehicles],
                           command_kind=setup.command_kind, sensing=setup.sensing,
                           markers=markers)
    return [f"{topic}|{kind}" for topic, kind in topics.items()]


def recorder_completion(setup: Setup, mode: str) -> dict[str, Any]:
    """When the recorder may stop: lockstep, once every per-step topic is complete (a command
    and a status per step); real time (followers may miss steps), once the world's own topics
    are complete and 0.5 s passed without a message (the followers' last answers)."""
    if mode == "lockstep":
        return {"settle_time": 0.0}
    suffix = COMMAND_TOPICS[setup.command_kind][0]
    answers = {f"/{f}/{suffix}" for f in setup.follower_names} | {
        status_topic(f) for f in setup.follower_names}
    world_topics = [t for t in (e.split("|", 1)[0] for e in record_topics(setup))
                    if t not in answers | {MARKERS_TOPIC, RUN_INFO_TOPIC, SUMMARY_TOPIC}]
    return {"settle_time": 0.5, "step_topics": world_topics}


def follower_params(setup: Setup, name: str, mode: str, qos: str = "reliable",
                    checkpoint_dir: Path | None = None) -> dict[str, Any]:
    """ROS parameters of follower ``name``: its controller's, plus the run's wiring and timing."""
    params = {**setup.controller_params(name), **setup.runtime_params}
    params.update(scheme=setup.scenario["scheme"], references=list(setup.reference_names),
                  command_kind=setup.command_kind,
                  t_start=float(setup.t_start), sync="exact" if mode == "lockstep" else "latest",
                  qos_reliability=qos, use_sim_time=True)
    if checkpoint_dir is not None:
        params["checkpoint_file"] = str(checkpoint_dir / f"{name}_learned.npz")
    return params


def node_specs(setup: Setup, options: RunOptions) -> list[NodeSpec]:
    """Every node of a run of ``setup`` (built from ``options.scenario``), world last."""
    recorded = {"recorded": True} if options.bag_path is not None else {}
    specs = [NodeSpec("follower", "follower", f"/{f}",
                      {**follower_params(setup, f, options.mode, options.qos,
                                         options.checkpoint_dir), **recorded})
             for f in setup.follower_names]
    if setup.reference_source is not None:
        specs.append(NodeSpec("virtual_leaders", "virtual_leaders", "", {
            "scenario": str(options.scenario), "preset": options.preset}))
        # no use_sim_time: it stamps with /clock's own stamps (a second /clock reader, the
        # time source's, would cost the world one more delivery per step)
    if options.markers:
        specs.append(NodeSpec("markers", "markers", "", {
            "references": list(setup.reference_names), "followers": list(setup.follower_names),
            "safety_distance": safety_distance(setup)}))
    if options.bag_path is not None:
        specs.append(NodeSpec("recorder", "recorder", "", {
            "bag_path": str(options.bag_path), "topics": record_topics(setup, options.markers),
            "n_steps": setup.n_steps, **recorder_completion(setup, options.mode)}))
    specs.append(NodeSpec("world", "world", "", {
        "scenario": str(options.scenario), "preset": options.preset, "mode": options.mode,
        "command_timeout": options.command_timeout,
        "wait_for_recorder": options.bag_path is not None, "run_id": options.run_id,
        "progress": options.progress, "qos_reliability": options.qos,
        "follower_groups": [",".join(g) for g in follower_groups(
            setup.follower_names, options.followers_per_process)] or [""],
        "t_end": float(options.t_end) if options.t_end is not None else math.nan}))
    return specs


def final_node(specs: list[NodeSpec]) -> NodeSpec:
    """The node whose exit ends a run: the recorder (it stops by itself once the bag is
    complete), else the world (it exits after the last step)."""
    return next((s for s in specs if s.executable == "recorder"),
                next(s for s in specs if s.executable == "world"))


def auto_followers_per_process(n_followers: int, cores: int | None = None) -> int:
    """Followers per process when the user does not choose: at most one follower process per
    core (``cores``: default the host's). Every process costs an interpreter and a wake-up per
    message; more follower processes than cores only add context switches to each step, while a
    batched process steps its followers' controllers as one vectorized call."""
    cores = max(1, cores if cores is not None else (os.cpu_count() or 1))
    return max(1, math.ceil(n_followers / cores))


def _chunks(items: list, followers_per_process: int) -> list[list]:
    """``items`` (the followers) cut into processes of ``followers_per_process`` (the last
    may be smaller)."""
    per = max(1, followers_per_process)
    return [items[i:i + per] for i in range(0, len(items), per)]


def follower_groups(names: list[str], followers_per_process: int) -> list[list[str]]:
    """The followers that share a process (groups of more than one), as :func:`processes`
    groups them."""
    return [list(g) for g in _chunks(list(names), followers_per_process) if len(g) > 1]


def processes(specs: list[NodeSpec], followers_per_process: int = 1) -> list[ProcessSpec]:
    """The specs grouped into processes: the followers first, ``followers_per_process`` at a
    time (one batched process each), then every other node alone, in the order of ``specs``."""
    out: list[ProcessSpec] = []
    for chunk in _chunks([s for s in specs if s.executable == "follower"],
                         followers_per_process):
        first, last = (c.namespace.strip("/") for c in (chunk[0], chunk[-1]))
        out.append(ProcessSpec(first if len(chunk) == 1 else f"followers_{first}-{last}",
                               tuple(chunk), first))
    out += [ProcessSpec(s.name, (s,), s.name) for s in specs if s.executable != "follower"]
    return out


# Arguments of launch/formation.launch.py: name -> (default, description); all strings.
LAUNCH_ARGUMENTS: dict[str, tuple[str, str]] = {
    "scenario": ("v_shape", "scenario name or path to a scenario YAML file"),
    "preset": ("", "controller preset ('' = the scenario's default)"),
    "mode": ("lockstep", "lockstep (deterministic) or realtime (wall clock)"),
    "qos": ("reliable", "reliability of command and pose subscriptions: reliable or best_effort"),
    "command_timeout": ("2.0", "lockstep: max wait for one step's commands (s)"),
    "t_end": ("", "end time override (s); '' = the scenario's"),
    "record": ("true", "record the run to <bag_dir>/<name> (true/false)"),
    "bag_dir": ("bags", "directory for bags"),
    "name": ("", "run name ('' = <scenario>_<time>)"),
    "markers": ("true", "run the markers node (true/false)"),
}


def _flag(value: str, name: str) -> bool:
    if value.lower() not in ("true", "false", "1", "0"):
        raise ValueError(f"launch argument {name}: '{value}' is not true or false")
    return value.lower() in ("true", "1")


def launch_options(values: dict[str, str]) -> tuple[Setup, RunOptions]:
    """The scenario's Setup and the :class:`RunOptions` of the launch file's arguments
    (``values``: argument -> string; missing ones take :data:`LAUNCH_ARGUMENTS` defaults).

    Raises:
        ScenarioError: bad scenario; ValueError: bad argument; RunError: unusable bag dir.
    """
    v = {name: str(values.get(name, default)) for name, (default, _) in LAUNCH_ARGUMENTS.items()}
    for arg, allowed in (("mode", ("lockstep", "realtime")), ("qos", ("reliable", "best_effort"))):
        if v[arg] not in allowed:
            raise ValueError(f"launch argument {arg}: '{v[arg]}' is not one of {', '.join(allowed)}")
    t_end = float(v["t_end"]) if v["t_end"].strip() else None
    setup = build_setup(v["scenario"], v["preset"] or None, {} if t_end is None else {"t_end": t_end})
    name = v["name"] or run_name(setup)
    bag_path = check_bag_dir(Path(v["bag_dir"]), name) if _flag(v["record"], "record") else None
    options = RunOptions(scenario=v["scenario"], preset=v["preset"], mode=v["mode"], qos=v["qos"],
                         command_timeout=float(v["command_timeout"]), t_end=t_end, run_id=name,
                         bag_path=bag_path, markers=_flag(v["markers"], "markers"))
    return setup, options

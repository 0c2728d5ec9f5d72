"""One process list: formation-run and launch/formation.launch.py both start the nodes of
:func:`sim_world.cli.launch_specs.node_specs`, for every shipped scenario.

formation-run runs here with a fake process group that records what it would start (command
line and parameter file) and plays a world that ends at once; the launch file runs with stub
``launch``/``launch_ros`` modules (they are not installable here) that record the Nodes.
"""

from __future__ import annotations

import importlib.util
import io
import sys
import types
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from formation_ctrl.plain import SAFE_DUMPER, SAFE_LOADER
from sim_world.cli import run as run_cli
from sim_world.cli.launch_specs import (
    LAUNCH_ARGUMENTS,
    RunOptions,
    auto_followers_per_process,
    launch_options,
    node_specs,
    processes,
)
from sim_world.cli.processes import executable
from sim_world.scenario import build_setup, scenario_names

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "launch" / "formation.launch.py"
# Parameters that name the run itself (paths, ids, stdout protocol): formation-run's differ
RUN_OWN = {"checkpoint_file", "bag_path", "run_id", "progress"}


class FakeProc:
    """A finished process (exit 0)."""

    returncode = 0

    def __init__(self, stdout_pipe: bool) -> None:
        self.stdout = io.StringIO("") if stdout_pipe else None

    def wait(self, timeout: float | None = None) -> int:
        return 0

    def poll(self) -> int:
        return 0




def load_yaml(text: str):
    """``yaml.safe_load`` of ``text``."""
    return yaml.load(text, Loader=SAFE_LOADER)


class FakeGroup:
    """Records every process formation-run starts, with its parameter file as parsed YAML."""

    last: "FakeGroup | None" = None

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self.log_dir, self.children, self.started = log_dir, [], []
        FakeGroup.last = self

    def start(self, name: str, argv: list[str], stdout_pipe: bool = False):
        params = Path(argv[argv.index("--params-file") + 1])
        self.started.append((name, list(argv), load_yaml(params.read_text()), stdout_pipe))
        if name == "recorder":              # the real recorder creates its bag directory
            Path(self.started[-1][2]["/recorder"]["ros__parameters"]
                 ["bag_path"]).mkdir(parents=True)
        log = self.log_dir / f"{name}.log"
        log.write_text("")
        child = SimpleNamespace(name=name, proc=FakeProc(stdout_pipe), log_path=log, log=None)
        self.children.append(child)
        return child

    def failed(self) -> list:
        return []

    def stop(self, *args, **kwargs) -> None:
        pass


def formation_run_starts(scenario: str, bag_dir: Path, *extra: str) -> list[tuple]:
    """(label, argv, parameter file sections, stdout_pipe) of each process formation-run starts."""
    args = run_cli.parse_args([scenario, "--bag-dir", str(bag_dir), "--name", "r", "--no-eval",
                               "--quiet", *extra])
    assert run_cli.run(args, group_factory=FakeGroup) == 0
    return FakeGroup.last.started


@pytest.fixture(scope="module")
def one_per_vehicle(tmp_path_factory):
    """scenario -> (bag directory, :func:`formation_run_starts` with ``--followers-per-process
    1``), started once per scenario for the tests of this module."""
    done: dict[str, tuple[Path, list[tuple]]] = {}

    def started(scenario: str) -> tuple[Path, list[tuple]]:
        if scenario not in done:
            bag_dir = tmp_path_factory.mktemp(f"run_{scenario}")
            done[scenario] = (bag_dir, formation_run_starts(scenario, bag_dir,
                                                            "--followers-per-process", "1"))
        return done[scenario]
    return started


def sections(started: list[tuple]) -> dict[str, tuple[str, dict]]:
    """node FQN -> (executable name, parameters) over every started process."""
    out = {}
    for _, argv, params, _ in started:
        for fqn, section in params.items():
            out[fqn] = (Path(argv[0]).name, section["ros__parameters"])
    return out


def dumped(params: dict) -> str:
    """Parameters as their parameter-file YAML (NaN-safe comparison)."""
    return yaml.dump(params, Dumper=SAFE_DUMPER, sort_keys=True)


@pytest.fixture(scope="module")
def launch_module():
    """launch/formation.launch.py, imported as ros2 launch would (without launch installed)."""
    spec = importlib.util.spec_from_file_location("formation_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert "launch" not in sys.modules and "launch_ros" not in sys.modules
    return module


def stub_launch(monkeypatch: pytest.MonkeyPatch) -> None:
    """Stub ``launch``/``launch_ros`` modules whose actions keep their arguments."""
    def action(name: str) -> type:
        return type(name, (), {"__init__": lambda self, *a, **kw: self.__dict__.update(args=a, **kw)})
    mods = {n: types.ModuleType(n) for n in ("launch", "launch.actions", "launch_ros",
                                            "launch_ros.actions")}
    mods["launch"].LaunchDescription = type(
        "LaunchDescription", (), {"__init__": lambda self, entities: setattr(self, "entities", entities)})
    mods["launch.actions"].DeclareLaunchArgument = type(
        "DeclareLaunchArgument", (), {"__init__": lambda self, name, default_value, description:
                                      self.__dict__.update(name=name, default=default_value)})
    mods["launch.actions"].OpaqueFunction = action("OpaqueFunction")
    mods["launch.actions"].Shutdown = action("Shutdown")
    mods["launch.actions"].LogInfo = action("LogInfo")
    mods["launch_ros.actions"].Node = action("Node")
    for name, module in mods.items():
        monkeypatch.setitem(sys.modules, name, module)


def launched_nodes(module, monkeypatch: pytest.MonkeyPatch, **arguments: str) -> list:
    """The Nodes the launch file starts with ``arguments`` (the others at their defaults)."""
    stub_launch(monkeypatch)
    description = module.generate_launch_description()
    declared = [e for e in description.entities if hasattr(e, "default")]
    assert [d.name for d in declared] == list(LAUNCH_ARGUMENTS)
    configurations = {d.name: d.default for d in declared} | arguments
    opaque = [e for e in description.entities if hasattr(e, "function")]
    assert len(opaque) == 1
    return opaque[0].function(SimpleNamespace(launch_configurations=configurations))


@pytest.mark.parametrize("scenario", scenario_names())
def test_formation_run_starts_the_node_specs(scenario, one_per_vehicle):
    """One process per vehicle (``--followers-per-process 1``), as the launch file starts them."""
    bag_dir, started = one_per_vehicle(scenario)
    setup = build_setup(scenario)
    work = Path(started[0][1][started[0][1].index("--params-file") + 1]).parent
    options = RunOptions(scenario=scenario, run_id="r", bag_path=bag_dir / "r", checkpoint_dir=work,
                         progress=True)
    expected = [(p.label, p.argv(executable(p.executable), str(work / f"{p.params_name}.yaml")),
                 load_yaml(p.params_text()), p.executable == "world")
                for p in processes(node_specs(setup, options))]
    assert [s[0] for s in started] == [e[0] for e in expected]
    assert [s[1] for s in started] == [e[1] for e in expected]
    assert [dumped(s[2]) for s in started] == [dumped(e[2]) for e in expected]
    assert [s[3] for s in started] == [e[3] for e in expected]
    # what the specs must contain, independently of how they are built
    labels = [s[0] for s in started]
    others = ["virtual_leaders"] * (setup.reference_source is not None) + ["markers", "recorder"]
    assert labels == list(setup.follower_names) + others + ["world"]
    for name, argv, params, _ in started[:len(setup.follower_names)]:
        assert argv[-4:-2] == ["-r", "__node:=follower"] and f"__ns:=/{name}" in argv
        assert list(params) == [f"/{name}/follower"]


@pytest.mark.parametrize("n_followers, cores, per_process", [
    (3, 2, 2), (6, 2, 3), (24, 2, 12), (3, 8, 1), (1, 1, 1), (96, 4, 24)])
def test_auto_batching_gives_at_most_one_follower_process_per_core(n_followers, cores,
                                                                   per_process):
    assert auto_followers_per_process(n_followers, cores) == per_process


def test_formation_run_batches_by_itself(tmp_path):
    import os
    started = formation_run_starts("hexagon", tmp_path, "--no-markers")
    batches = [s for s in started if "follower" in s[1][0]]
    assert len(batches) == min(6, os.cpu_count() or 1)


def test_batched_followers_come_from_the_same_specs(tmp_path):
    started = formation_run_starts("hexagon", tmp_path, "--followers-per-process", "4",
                                   "--no-markers")
    names = build_setup("hexagon").follower_names
    batches = [s for s in started if s[0].startswith("followers_")]
    assert [b[0] for b in batches] == [f"followers_{names[0]}-{names[3]}",
                                       f"followers_{names[4]}-{names[-1]}"]
    assert batches[0][1][1:4] == ["--vehicles", ",".join(names[:4]), "--batched"]
    assert sorted(f for b in batches for f in b[2]) == sorted(f"/{n}/follower" for n in names)
    assert "markers" not in [s[0] for s in started]


@pytest.mark.parametrize("scenario", scenario_names())
def test_launch_file_starts_what_formation_run_starts(scenario, tmp_path, monkeypatch,
                                                      launch_module, one_per_vehicle):
    nodes = launched_nodes(launch_module, monkeypatch, scenario=scenario,
                           bag_dir=str(tmp_path / "launch"), name="l")
    setup, options = launch_options({"scenario": scenario, "bag_dir": str(tmp_path / "launch"),
                                     "name": "l"})
    specs = node_specs(setup, options)
    assert len(nodes) == len(specs)
    for node, spec in zip(nodes, specs):
        assert (node.package, node.executable, node.name) == ("formation_ctrl", spec.executable,
                                                             spec.name)
        assert (node.namespace or "") == spec.namespace
        assert [dumped(p) for p in node.parameters] == [dumped(spec.parameters)]
    launched = {f"{n.namespace or ''}/{n.name}": (n.executable, n.parameters[0]) for n in nodes}
    ran = sections(one_per_vehicle(scenario)[1])
    assert list(launched) == list(ran)
    for fqn, (exe, params) in launched.items():
        assert exe == ran[fqn][0], fqn
        assert dumped({k: v for k, v in params.items() if k not in RUN_OWN}) \
            == dumped({k: v for k, v in ran[fqn][1].items() if k not in RUN_OWN}), fqn
    assert launched["/recorder"][1]["bag_path"] == str(tmp_path / "launch" / "l")
    assert [n.name for n in nodes if n.on_exit] == ["recorder"]     # a complete bag ends it


def test_launch_arguments_choose_the_nodes(tmp_path, monkeypatch, launch_module):
    nodes = launched_nodes(launch_module, monkeypatch, scenario="v_shape", record="false",
                           markers="false", mode="realtime", t_end="3.5")
    assert [n.name for n in nodes] == ["follower"] * 3 + ["world"]
    assert [n.name for n in nodes if n.on_exit] == ["world"]        # no recorder: the world
    world = nodes[-1].parameters[0]
    assert (world["mode"], world["t_end"], world["wait_for_recorder"]) == ("realtime", 3.5, False)
    assert {n.parameters[0]["sync"] for n in nodes[:-1]} == {"latest"}
    for bad in ({"mode": "fast"}, {"record": "maybe"}, {"qos": "loose"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            launch_options({"scenario": "v_shape", **bad})


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_recorder_stops_on_complete_step_topics_not_on_the_markers(mode):
    """The recorder finishes the bag once the topics with a message per step are complete: in
    lockstep every per-step topic but the markers (10 Hz); in real time (commands may be missed)
    the world's own topics, then 0.5 s of quiet for the followers' last answers."""
    setup = build_setup("hexagon_safe", None, {"t_end": 1.0})
    specs = node_specs(setup, RunOptions(scenario="hexagon_safe", mode=mode, markers=True,
                                         bag_path=Path("/tmp/never_written"), t_end=1.0))
    (recorder,) = [s for s in specs if s.executable == "recorder"]
    recorded = {e.split("|", 1)[0] for e in recorder.parameters["topics"]}
    step_topics = recorder.parameters.get("step_topics")
    if mode == "lockstep":
        assert step_topics is None and recorder.parameters["settle_time"] == 0.0
        return
    assert recorder.parameters["settle_time"] == 0.5
    assert set(step_topics) <= recorded
    assert {"/clock", "/f1/pose", "/f1/odom", "/vl1/pose", "/f1/neighbors"} <= set(step_topics)
    assert not {"/f1/cmd_vel", "/f1/status", "/formation/markers",
                "/formation/summary"} & set(step_topics)

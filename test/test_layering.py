"""The layers of the two packages, checked on the source: every ``import`` / ``from`` statement
anywhere in a module (also inside functions) and ``importlib.import_module`` / ``__import__``
calls with a literal name.

``formation_ctrl`` is the vehicle side and imports nothing from ``sim_world``; ``sim_world`` is the
simulation side on top of it. Every module of both is in exactly one layer of :data:`LAYERS`
(bottom to top) and imports only modules of its own layer or of the layers below, with no
exception; the modules import no circle (an import of ``a.b.c`` from outside the package ``a.b``
also runs ``a`` and ``a.b``, so those count as imported too).

No product module imports the test support (``support``, ``dds_util``, ``test.*``).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("formation_ctrl", "sim_world")
TEST_SUPPORT = ("support", "dds_util", "test")

# bottom -> top; a name is a module or ``package.*`` (every module below it); the longest
# matching name wins, an exact name over a ``.*``
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("formation_ctrl basics: arrays, stamps, parameters, geometry, slots, interfaces, topics",
     ("formation_ctrl", "formation_ctrl.pose", "formation_ctrl.plain", "formation_ctrl.stamps",
      "formation_ctrl.params", "formation_ctrl.geometry", "formation_ctrl.interfaces",
      "formation_ctrl.slots", "formation_ctrl.tyres", "formation_ctrl.topics",
      "formation_ctrl.markers", "formation_ctrl.rosenv", "formation_ctrl.shutdown",
      "formation_ctrl.vehicle_class", "formation_ctrl.leader_motion",
      "formation_ctrl.leader_path")),
    ("formation_ctrl messages: type names, conversions, the command vocabulary, the codec",
     ("formation_ctrl.bag.types", "formation_ctrl.bag.messages", "formation_ctrl.commands",
      "formation_ctrl.bag.codec", "formation_ctrl.bag.layout")),
    ("formation_ctrl scheme contract", ("formation_ctrl.schemes.contract",)),
    ("formation_ctrl scheme controllers and the safety filter",
     ("formation_ctrl.schemes.*", "formation_ctrl.safety", "formation_ctrl.safety.*")),
    ("formation_ctrl scheme registry", ("formation_ctrl.schemes",)),
    ("formation_ctrl runtime, bag writing/reading, evaluation",
     ("formation_ctrl.runtime", "formation_ctrl.runtime.*", "formation_ctrl.bag",
      "formation_ctrl.bag.*", "formation_ctrl.evaluation", "formation_ctrl.evaluation.*")),
    ("sim_world models: setup, scenario fields, worlds, leaders, sensors, stepping, offline, "
     "Monte-Carlo basics",
     ("sim_world", "sim_world.setup", "sim_world.scenario_fields", "sim_world.world_side",
      "sim_world.vehicles", "sim_world.leader_model", "sim_world.recorded_leader",
      "sim_world.range_sensor", "sim_world.stepping", "sim_world.offline", "sim_world.pose_faults",
      "sim_world.recording_motion", "sim_world.recording_gaps", "sim_world.leader_recordings",
      "sim_world.class_scenarios",
      "sim_world.monte_carlo", "sim_world.monte_carlo.config", "sim_world.monte_carlo.variants",
      "sim_world.monte_carlo.hooks", "sim_world.monte_carlo.metrics",
      "sim_world.monte_carlo.memory", "sim_world.monte_carlo.worker_group", "sim_world.bench",
      "sim_world.bench.declaration")),
    ("sim_world scheme world sides", ("sim_world.schemes.*",)),
    ("sim_world scheme registry", ("sim_world.schemes",)),
    ("sim_world execution: scenarios, re-run, Monte-Carlo",
     ("sim_world.scenario", "sim_world.rerun", "sim_world.monte_carlo.runner",
      "sim_world.monte_carlo.cluster", "sim_world.monte_carlo.study", "sim_world.bench.*")),
    ("formation_ctrl ROS glue", ("formation_ctrl.ros", "formation_ctrl.ros.*")),
    ("formation_ctrl nodes", ("formation_ctrl.nodes", "formation_ctrl.nodes.*")),
    ("sim_world nodes", ("sim_world.world_node", "sim_world.virtual_leaders_node")),
    ("formation_ctrl commands", ("formation_ctrl.cli", "formation_ctrl.cli.*")),
    ("sim_world commands and the pytest plugin",
     ("sim_world.cli", "sim_world.cli.*", "sim_world.testing", "sim_world.testing.*")),
]


@dataclass(frozen=True)
class Import:
    """One imported module, where it is imported (path relative to the repository, line)."""

    module: str
    path: str
    line: int

    def __str__(self) -> str:
        return f"{self.path}:{self.line} imports {self.module}"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    """Every module of both packages by name."""
    return {_module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob(
        "*.py"))}


MODULES = _modules()


def _resolve(node: ast.ImportFrom, path: Path) -> str:
    """Absolute module name of a ``from`` import (relative imports resolved against ``path``)."""
    if not node.level:
        return node.module or ""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package.pop()
    base = package[:len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _named(name: str) -> str | None:
    """The module of the two packages that ``name`` (a module or an attribute of one) is."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in MODULES:
            return ".".join(parts)
        parts.pop()
    return None


def _imports_of(path: Path) -> Iterator[Import]:
    """The modules of the two packages (and the test support) ``path`` imports."""
    rel = path.relative_to(ROOT).as_posix()
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=rel)
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = _resolve(node, path)
            names = [module] + [f"{module}.{alias.name}" for alias in node.names]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module"
                   or isinstance(node.func, ast.Name) and node.func.id in ("import_module",
                                                                           "__import__"))):
            names = [node.args[0].value]
        found = {n for n in map(_named, names) if n is not None}
        found |= {n for n in names if n.split(".")[0] in TEST_SUPPORT}
        for module in sorted(found, key=len, reverse=True):
            # ``from pkg import sub``: the submodule only (not the package as well)
            if not any(other != module and other.startswith(module + ".") for other in found):
                yield Import(module, rel, node.lineno)


IMPORTS = {name: list(_imports_of(path)) for name, path in MODULES.items()}


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def layer_of(module: str) -> int | None:
    """Index in :data:`LAYERS` of a module (None: no layer names it)."""
    best, length, exact = None, -1, False
    for i, (_, names) in enumerate(LAYERS):
        for name in names:
            if name.endswith(".*"):
                if module.startswith(name[:-1]) and not exact and len(name) - 2 > length:
                    best, length = i, len(name) - 2
            elif module == name:
                best, length, exact = i, len(name), True
    return best


def _runtime_edges(module: str) -> set[str]:
    """What importing ``module`` runs: its imports and, for an import from outside a package,
    that package's ``__init__`` too."""
    out = set()
    for imp in IMPORTS[module]:
        if imp.module not in MODULES:
            continue
        out.add(imp.module)
        parts = imp.module.split(".")
        for k in range(1, len(parts)):
            package = ".".join(parts[:k])
            if not _within(module, package):
                out.add(package)
    return out


def _cycles() -> list[list[str]]:
    """The import circles (strongly connected components of more than one module, or a module
    importing itself), each as its modules in name order."""
    graph = {m: _runtime_edges(m) for m in MODULES}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:          # Tarjan, iterative enough for this graph's depth
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _message(rule: str, offending: list[str]) -> str:
    return f"{rule}:\n  " + "\n  ".join(offending)


def test_every_module_is_in_exactly_one_layer_and_the_walk_sees_imports_in_functions() -> None:
    unplaced = sorted(m for m in MODULES if layer_of(m) is None)
    assert not unplaced, _message("modules that no layer names (add them to LAYERS)", unplaced)
    names = [n for _, ns in LAYERS for n in ns]
    assert len(names) == len(set(names)), "a name in two layers"
    # imports inside a function count: formation-mc imports matplotlib's pyplot in one, and
    # the consensus world side's package imports its builder through world_folder
    run = {imp.module for imp in IMPORTS["sim_world.cli.run"]}
    assert "sim_world.scenario" in run and "sim_world.cli.launch_specs" in run
    assert layer_of("formation_ctrl.schemes.nn_leader_follower.controller") == 3
    assert layer_of("formation_ctrl.schemes") == 4 and layer_of("formation_ctrl.bag.types") == 1


def test_the_vehicle_side_never_imports_the_simulator() -> None:
    offending = [str(imp) for m, imps in IMPORTS.items() if _within(m, "formation_ctrl")
                 for imp in imps if _within(imp.module, "sim_world")]
    assert not offending, _message("formation_ctrl must not import sim_world", offending)


def test_the_vehicle_side_imports_without_the_simulator(tmp_path) -> None:
    """Every module of formation_ctrl imports in a process where sim_world cannot be imported
    (as on a robot that installs the vehicle side only)."""
    names = sorted(m for m in MODULES if _within(m, "formation_ctrl"))
    code = ("import importlib, sys; sys.modules['sim_world'] = None; "
            f"[importlib.import_module(m) for m in {names!r}]; "
            "print(sorted(m for m in sys.modules if m.startswith('sim_world')))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120, cwd=tmp_path,
                            env={"PATH": "/usr/bin:/bin", "ROS_LOG_DIR": str(tmp_path)})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "['sim_world']", result.stdout


def test_no_import_runs_up_a_layer() -> None:
    offending = [f"{imp} ({LAYERS[layer_of(imp.module)][0]}, above "
                 f"{LAYERS[layer_of(m)][0]})"
                 for m, imps in IMPORTS.items() for imp in imps
                 if imp.module in MODULES and layer_of(imp.module) > layer_of(m)]
    assert not offending, _message("imports of a higher layer", offending)


def test_no_import_circle() -> None:
    cycles = _cycles()
    assert not cycles, _message("import circles", [" -> ".join(c) for c in cycles])


def test_the_circle_check_sees_a_circle_through_a_package_init() -> None:
    """An import of ``a.b.c`` from outside ``a.b`` runs ``a/b/__init__``: the circle check
    follows it (an eager ``formation_ctrl.bag`` would close commands -> bag -> codec -> commands)."""
    edges = _runtime_edges("formation_ctrl.commands")
    assert "formation_ctrl.bag.messages" in edges and "formation_ctrl.bag" in edges
    assert "formation_ctrl.bag" not in _runtime_edges("formation_ctrl.bag.codec")


def test_product_never_imports_test_support() -> None:
    offending = [str(imp) for imps in IMPORTS.values() for imp in imps
                 if any(_within(imp.module, t) for t in TEST_SUPPORT)]
    assert not offending, _message(
        f"formation_ctrl and sim_world must not import the test support "
        f"({', '.join(TEST_SUPPORT)})", offending)

"""One-way layering of the two packages, checked on the source (every ``import`` / ``from``
statement anywhere in a module, also inside functions, plus ``importlib.import_module`` calls
with a literal name).

Layers, bottom to top:

- vehicle side: all of ``formation_ctrl`` except ``formation_ctrl/cli/**`` and the simulator-side
  modules of scheme folders (``formation_ctrl/schemes/*/world.py``, ``.../monte_carlo.py``).
  It never imports ``sim_world`` (nor a simulator-side scheme module, which would pull it in)
  nor the application layer ``formation_ctrl.cli``.
- simulator side: ``sim_world`` and the scheme folders' ``world.py`` / ``monte_carlo.py``; they
  may use the vehicle side, never the application layer ``formation_ctrl.cli``.
- application layer: ``formation_ctrl/cli`` on top of both.

No product module imports the test support (``support``, ``dds_util``, ``test.*``).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("formation_ctrl", "sim_world")
SIMULATOR_SIDE_SCHEME_MODULES = ("world.py", "monte_carlo.py")
TEST_SUPPORT = ("support", "dds_util", "test")


@dataclass(frozen=True)
class Import:
    """One imported module name, where it is imported (path relative to the repository, line)."""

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


def _resolve(node: ast.ImportFrom, path: Path) -> str:
    """Absolute module name of a ``from`` import (relative imports resolved against ``path``)."""
    if not node.level:
        return node.module or ""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package.pop()
    base = package[:len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports_of(path: Path) -> Iterator[Import]:
    rel = path.relative_to(ROOT).as_posix()
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=rel)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Import(alias.name, rel, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            module = _resolve(node, path)
            yield Import(module, rel, node.lineno)
            for alias in node.names:  # ``from pkg import sub`` may import a submodule
                yield Import(f"{module}.{alias.name}", rel, node.lineno)
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module"
                   or isinstance(node.func, ast.Name) and node.func.id in ("import_module",
                                                                           "__import__"))):
            yield Import(node.args[0].value, rel, node.lineno)


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _is_cli(path: Path) -> bool:
    return (ROOT / "formation_ctrl" / "cli") in path.parents


def _is_simulator_side_scheme_module(path: Path) -> bool:
    rel = path.relative_to(ROOT).parts
    return (len(rel) == 4 and rel[:2] == ("formation_ctrl", "schemes")
            and rel[3] in SIMULATOR_SIDE_SCHEME_MODULES)


def _vehicle_side() -> list[Path]:
    return [p for p in _modules("formation_ctrl")
            if not _is_cli(p) and not _is_simulator_side_scheme_module(p)]


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def _is_simulator_side_scheme_name(module: str) -> bool:
    parts = module.split(".")
    return (len(parts) == 4 and parts[:2] == ["formation_ctrl", "schemes"]
            and parts[3] + ".py" in SIMULATOR_SIDE_SCHEME_MODULES)


def _offending(paths: list[Path], bad: Callable[[str], bool]) -> list[str]:
    """``path:line imports module`` once per offending statement (its most specific name)."""
    found: dict[tuple[str, int], str] = {}
    for path in paths:
        for imp in _imports_of(path):
            key = (imp.path, imp.line)
            if bad(imp.module) and len(imp.module) > len(found.get(key, "")):
                found[key] = imp.module
    return [str(Import(module, *key)) for key, module in sorted(found.items())]


def _message(rule: str, offending: list[str]) -> str:
    return f"{rule}; offending imports:\n  " + "\n  ".join(offending)


def test_the_walk_sees_every_module_and_imports_inside_functions() -> None:
    vehicle = _vehicle_side()
    assert ROOT / "formation_ctrl" / "geometry.py" in vehicle
    assert ROOT / "formation_ctrl" / "schemes" / "multibody" / "controller.py" in vehicle
    assert not any(_is_cli(p) or _is_simulator_side_scheme_module(p) for p in vehicle)
    assert any(_is_simulator_side_scheme_module(p) for p in _modules("formation_ctrl"))
    cli_imports = {imp.module for imp in _imports_of(ROOT / "formation_ctrl" / "cli" / "run.py")}
    assert "sim_world.scenario" in cli_imports  # imported inside a function there


def test_vehicle_side_never_imports_the_simulator() -> None:
    def bad(module: str) -> bool:
        return (_within(module, "sim_world") or _is_simulator_side_scheme_name(module)
                or _within(module, "formation_ctrl.cli"))

    offending = _offending(_vehicle_side(), bad)
    assert not offending, _message(
        "the vehicle side (formation_ctrl except cli/ and schemes/*/world.py, monte_carlo.py) "
        "must not import sim_world, a simulator-side scheme module or formation_ctrl.cli",
        offending)


def test_simulator_never_imports_the_application_layer() -> None:
    simulator = _modules("sim_world") + [p for p in _modules("formation_ctrl")
                                         if _is_simulator_side_scheme_module(p)]
    offending = _offending(simulator, lambda m: _within(m, "formation_ctrl.cli"))
    assert not offending, _message(
        "sim_world and the scheme folders' world.py / monte_carlo.py must not import "
        "formation_ctrl.cli", offending)


def test_product_never_imports_test_support() -> None:
    paths = [p for package in PACKAGES for p in _modules(package)]
    offending = _offending(paths, lambda m: any(_within(m, t) for t in TEST_SUPPORT))
    assert not offending, _message(
        "formation_ctrl and sim_world must not import the test support "
        f"({', '.join(TEST_SUPPORT)})", offending)

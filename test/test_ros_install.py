"""ROS install paths: the README's .venv is an ament prefix, and colcon builds an installable package.

ros2cli is not installable here, so these tests check what it checks: ``ros2 pkg executables``
and ``ros2 run`` find the package's prefix with ``ament_index_python.get_package_prefix`` (the
marker ``share/ament_index/resource_index/packages/<pkg>`` under a prefix of AMENT_PREFIX_PATH),
then take every executable file under ``<prefix>/lib/<pkg>/`` (ros2pkg.api.get_executable_paths).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest

from dds_util import private_env

PKG = "formation_ctrl"
REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def console_scripts() -> set[str]:
    """Names of the package's console scripts (setup.py entry points)."""
    return {ep.name for ep in distribution(PKG).entry_points if ep.group == "console_scripts"}


def package_prefix(ament_prefix_path: str, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The prefix ament_index_python finds for the package (what ``ros2 pkg prefix`` prints)."""
    from ament_index_python import get_package_prefix
    monkeypatch.setenv("AMENT_PREFIX_PATH", ament_prefix_path)
    return Path(get_package_prefix(PKG))


def executable_paths(prefix: Path) -> dict[str, Path]:
    """name -> path of the executables ros2cli lists for the package (ros2pkg's rule)."""
    found = {}
    for dirpath, dirnames, filenames in os.walk(prefix / "lib" / PKG):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            path = Path(dirpath, name)
            if os.access(path, os.X_OK):
                found[name] = path
    return found


def check_help(paths: dict[str, Path], env: dict[str, str] | None = None) -> None:
    """Every executable explains itself: ``--help`` prints a usage on stdout, exit code 0, no
    traceback (all started at once)."""
    procs = {name: subprocess.Popen([str(path), "--help"], env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
             for name, path in paths.items()}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, f"{name} --help: exit {proc.returncode}\n{out}{err}"
        assert "usage" in out.lower(), f"{name} --help printed no usage:\n{out}{err}"
        assert "Traceback" not in err, f"{name} --help:\n{err}"


def test_venv_is_an_ament_prefix(monkeypatch):
    """The venv is the package's ament prefix; every executable ros2cli finds there explains
    itself (``lib/<pkg>/<name>`` reads as ``bin/<name>``: scripts/setup_env.sh links them)."""
    prefix = Path(sys.prefix)
    other = str(prefix / "no_such_prefix")
    assert package_prefix(os.pathsep.join([other, str(prefix)]), monkeypatch) == prefix
    assert (prefix / "share" / PKG / "package.xml").is_file()
    assert (prefix / "share" / PKG / "package.xml").read_text() == (REPO / "package.xml").read_text()
    paths = executable_paths(prefix)
    assert set(paths) == console_scripts()
    assert {"follower", "world", "recorder", "markers", "virtual_leaders"} <= set(paths)
    for name, path in paths.items():
        assert path.read_text() == (BIN / name).read_text(), name
    check_help(paths, env=private_env())


def test_venv_share_has_the_data_files():
    share = Path(sys.prefix) / "share" / PKG
    for sub, pattern in (("scenarios", "sim_world/schemes/*/scenarios/*.yaml"),
                         ("launch", "launch/*.launch.py"),
                         ("config", f"{PKG}/config/*.yaml")):
        shipped = {p.name for p in REPO.glob(pattern)}
        assert shipped and shipped <= {p.name for p in (share / sub).iterdir()}, sub


def test_colcon_build_installs_a_runnable_follower(tmp_path, monkeypatch):
    """``colcon build`` of the repository cloned into ``ws/src/`` (formation_ctrl only: msg_defs
    takes over a minute to generate here and is already in the venv), then the installed
    ``lib/formation_ctrl/follower --help`` runs from the install prefix."""
    colcon = BIN / "colcon"
    assert colcon.exists(), "colcon missing: run scripts/setup_env.sh (test extra)"
    ws = tmp_path / "ws"
    (ws / "src").mkdir(parents=True)
    (ws / "src" / PKG).symlink_to(REPO, target_is_directory=True)
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
               COLCON_HOME=str(tmp_path / "colcon_home"))
    env.pop("AMENT_PREFIX_PATH", None)
    build = subprocess.run([str(colcon), "--log-base", "log", "build", "--base-paths", "src",
                            "--build-base", "build", "--install-base", "install"],
                           cwd=ws, env=env, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    install = ws / "install" / PKG
    site = install / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    assert (site / PKG / "nodes" / "follower_node.py").is_file()
    assert package_prefix(f"{install}{os.pathsep}{sys.prefix}", monkeypatch) == install
    assert (install / "share" / PKG / "package.xml").is_file()
    paths = executable_paths(install)
    assert set(paths) == console_scripts()
    run_env = dict(env, PYTHONPATH=str(site), AMENT_PREFIX_PATH=f"{install}{os.pathsep}{sys.prefix}")
    follower = subprocess.run([str(paths["follower"]), "--help"], env=run_env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=60)
    assert follower.returncode == 0, follower.stdout + follower.stderr
    assert "follower" in follower.stdout
    where = subprocess.run([sys.executable, "-c", "import formation_ctrl.nodes.follower_node as m;"
                            " print(m.__file__)"], env=run_env, cwd=tmp_path, capture_output=True,
                           text=True, timeout=60)
    assert Path(where.stdout.strip()).is_relative_to(install), where.stdout + where.stderr
    shutil.rmtree(ws / "build", ignore_errors=True)

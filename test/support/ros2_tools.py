"""The real ROS 2 Jazzy command line for tests (``ros2 launch``, ``ros2 param``, ``ros2 topic``).

:func:`ros2_command` finds a ``ros2``: one on PATH (a Jazzy install), else the one
``../shared/ros2-tools/install.sh`` builds from the Jazzy sources beside the repository, over
this venv, into a cache folder kept between sessions (``FORMATION_ROS2_TOOLS`` overrides it;
the first build takes one to several minutes, later sessions reuse it). ``None`` with the reason
where neither exists (the tests then skip naming it).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SOURCES = REPO.parent / "shared" / "ros2-tools"
VENV = Path(sys.prefix)


def _cache_dir() -> Path:
    """Where the tools are: FORMATION_ROS2_TOOLS, else the venv's (scripts/setup_env.sh
    builds them there), else a per-venv cache directory (built on first use)."""
    given = os.environ.get("FORMATION_ROS2_TOOLS")
    if given:
        return Path(given)
    if (VENV / "ros2-tools" / "bin" / "ros2").exists():
        return VENV / "ros2-tools"
    key = hashlib.sha256(str(VENV.resolve()).encode()).hexdigest()[:12]
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "formation_ctrl" / f"ros2-tools-{key}"


def ros2_command() -> tuple[list[str] | None, str]:
    """(``ros2`` command, how it was found), or (None, why there is none)."""
    system = shutil.which("ros2")
    if system:
        return [system], f"ros2 on PATH ({system})"
    installer = SOURCES / "install.sh"
    if not installer.is_file():
        return None, f"no ros2 on PATH and no Jazzy ros2cli sources at {SOURCES}"
    target = _cache_dir()
    target.mkdir(parents=True, exist_ok=True)
    with open(target / ".lock", "w") as lock:            # one session builds, others wait
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = subprocess.run(["bash", str(installer), str(VENV), str(target)],
                              capture_output=True, text=True, timeout=1200)
    if done.returncode != 0:
        return None, f"{installer} failed: {done.stderr.strip()[-300:]}"
    return [str(target / "bin" / "ros2")], f"built from {SOURCES} into {target}"


def ros2_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The test session's environment (loopback DDS, its domain) with this venv as an ament
    prefix, so ``ros2 launch formation_ctrl ...`` finds the package."""
    env = dict(os.environ)
    prefixes = [str(VENV)] + [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(dict.fromkeys(prefixes))
    env.update(extra or {})
    return env

"""Bad input to the commands: one clear line and an exit code, never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dds_util import private_env

BIN = Path(sys.executable).parent

SCENARIO = """\
name: bad
scheme: nn_leader_follower
description: a scenario with one broken field
dt: 0.01
t_start: -0.5
t_end: 3.0
leader:
  name: leader
  initial: {x: 0.0, y: 0.0, psi: 0.0, u: 25.0}
formation:
  type: explicit
followers:
  - name: f1
    initial: {x: -14.0, y: 0.0}
    spec: {distance: ten, bearing: 0.0}
"""


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "formation-run"), *args], capture_output=True, text=True,
                          env=private_env(), timeout=60)


@pytest.mark.parametrize("text,line,field", [
    (SCENARIO, 15, "followers.0.spec.distance"),
    (SCENARIO.replace("dt: 0.01", "dt: -1"), 4, "dt"),
    (SCENARIO.replace("scheme: nn_leader_follower", "scheme: flocking"), 2, "scheme"),
    (SCENARIO.replace("t_end: 3.0", "t_end: [3"), 7, None),   # where the parser notices
])
def test_malformed_scenario_names_file_line_and_field(tmp_path, text, line, field):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    result = run(str(path))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert f"{path}:{line}" in result.stderr, result.stderr
    if field:
        assert f"'{field}'" in result.stderr


def test_unknown_scenario_lists_the_known_ones():
    result = run("no_such_scenario")
    assert result.returncode == 2 and "v_shape" in result.stderr and "Traceback" not in result.stderr


def test_unwritable_bag_directory_is_refused_before_the_run(tmp_path):
    bags = tmp_path / "ro"
    bags.mkdir()
    bags.chmod(0o500)
    if os.access(bags, os.W_OK):       # root ignores permissions: use a path under a file
        bags = tmp_path / "file"
        bags.write_text("")
        bags = bags / "bags"
    result = run("v_shape", "--bag-dir", str(bags))
    assert result.returncode == 2, result.stderr
    assert "bag directory" in result.stderr and "Traceback" not in result.stderr
    assert not list(tmp_path.glob("**/*.mcap"))   # nothing was started


def test_existing_bag_name_is_refused(tmp_path):
    (tmp_path / "taken").mkdir()
    result = run("v_shape", "--bag-dir", str(tmp_path), "--name", "taken")
    assert result.returncode == 2 and "already exists" in result.stderr


def test_help_explains_the_command():
    result = subprocess.run([str(BIN / "formation-run"), "--help"], capture_output=True,
                            text=True, timeout=30)
    assert result.returncode == 0 and "lockstep" in result.stdout and "v_shape" in result.stdout


# Every executable's --help (usage, exit 0, no traceback): test_ros_install.check_help, on
# the same scripts under the ament prefix.

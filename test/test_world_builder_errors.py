"""A world builder's own bug (any exception but a ScenarioError) reaches the user as one line
"internal error in scheme X's world builder: <cause>" and exit 1, not as bad input (exit 2) and
never as a traceback: build_setup, formation-run, formation-mc, formation-replay --rerun and
the world node."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from formation_ctrl import bag as bagmod
from sim_world.offline import run_offline
from sim_world.scenario import WorldBuilderError, build_setup
from sim_world.schemes import get_world, worlds

from dds_util import private_env

CAUSE = "internal error in scheme consensus's world builder: KeyError: 'speed_of_light'"
# a process whose consensus world builder has a bug (a KeyError inside the builder)
BUGGY = ("import dataclasses, sys; from sim_world.schemes import get_world, worlds; "
         "worlds()['consensus'] = dataclasses.replace(get_world('consensus'), "
         "build_setup=lambda scenario, preset=None: {}['speed_of_light']); ")


def _buggy_builder(scenario: dict, preset: str | None = None):
    return {}["speed_of_light"]


def test_build_setup_names_the_scheme_and_the_cause(monkeypatch):
    monkeypatch.setitem(worlds(), "consensus",
                        dataclasses.replace(get_world("consensus"), build_setup=_buggy_builder))
    with pytest.raises(WorldBuilderError) as err:
        build_setup("consensus_line")
    assert str(err.value) == CAUSE
    assert isinstance(err.value.__cause__, KeyError)


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BUGGY + code], env=private_env(),
                          capture_output=True, text=True, timeout=120)


def _one_line_exit_1(result: subprocess.CompletedProcess) -> None:
    assert result.returncode == 1, result.stdout + result.stderr
    assert CAUSE in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert len([ln for ln in result.stderr.splitlines() if CAUSE in ln]) == 1


def test_formation_run_exits_1_with_the_cause(tmp_path):
    _one_line_exit_1(_run("from sim_world.cli.run import main; "
                          f"sys.exit(main(['consensus_line', '--bag-dir', '{tmp_path}']))"))
    assert not any(tmp_path.iterdir())           # nothing started, nothing recorded


def test_formation_mc_exits_1_with_the_cause(tmp_path):
    _one_line_exit_1(_run("from sim_world.cli.mc import main; sys.exit(main(["
                          f"'consensus_line', '-n', '2', '--workers', '0', '--out', '{tmp_path}'"
                          "]))"))


def test_rerun_exits_1_with_the_cause(tmp_path):
    setup = build_setup("consensus_line", None, {"t_end": 0.2})
    bag = bagmod.write_offline_bag(setup, run_offline(setup), tmp_path / "bag")
    _one_line_exit_1(_run("from sim_world.cli.replay import main; "
                          f"sys.exit(main(['{bag}', '--rerun']))"))


def test_world_node_exits_1_with_the_cause():
    _one_line_exit_1(_run("from sim_world.world_node import main; sys.exit(main(["
                          "'world', '--ros-args', '-p', 'scenario:=consensus_line']))"))

"""A scheme from a separate package (test/ext_scheme, scheme ``tiny``) installed through the
``formation_ctrl.schemes`` and ``sim_world.schemes`` entry-point groups (its vehicle side and its
world side): the registries find it and its scenario, and it runs offline and over DDS without
any edit to formation_ctrl or sim_world.

The package is installed offline (``pip install --no-deps --no-build-isolation --target``) into
a temporary directory that goes on PYTHONPATH of the subprocesses (the registry's lru_cache and
the imported modules then stay out of this test process)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from formation_ctrl.schemes import scheme_names, schemes

from dds_util import BIN, formation_run, private_env

PACKAGE = Path(__file__).parent / "ext_scheme"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """Directory the tiny scheme package is installed into."""
    tmp = tmp_path_factory.mktemp("ext_scheme")
    src, target = tmp / "src", tmp / "site"
    shutil.copytree(PACKAGE, src, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                                "__pycache__"))
    env = {**os.environ, "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    result = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps",
                             "--no-build-isolation", "--quiet", "--target", str(target),
                             str(src)], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    return target


def _env(site: Path) -> dict[str, str]:
    return private_env(PYTHONPATH=os.pathsep.join(
        [str(site)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))


def _python(code: str, env: dict[str, str]) -> str:
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def test_registry_finds_the_installed_scheme_and_its_scenario(site):
    code = ("import json; from formation_ctrl.schemes import get_scheme, scheme_names; "
            "from sim_world.scenario import scenario_names; "
            "from sim_world.schemes import get_world; s = get_scheme('tiny'); "
            "print(json.dumps([scheme_names(), scenario_names(), s.spec_kind, "
            "str(get_world('tiny').scenario_dir)]))")
    names, scenarios, kind, folder = json.loads(_python(code, _env(site)))
    assert "tiny" in names and "consensus" in names
    assert "tiny_line" in scenarios and kind == "body_offset"
    assert Path(folder) == site / "tiny_scheme" / "sim" / "scenarios"
    # without the package on the path the scheme is unknown: the entry point is what adds it
    bare = ("import json; from formation_ctrl.schemes import scheme_names; "
            "print(json.dumps(scheme_names()))")
    assert "tiny" not in json.loads(_python(bare, private_env()))


def test_in_process_registry_needs_cache_clear(site, monkeypatch):
    before = scheme_names()
    assert "tiny" not in before
    monkeypatch.syspath_prepend(str(site))
    try:
        assert "tiny" not in scheme_names()          # cached
        schemes.cache_clear()
        assert "tiny" in scheme_names()
    finally:
        monkeypatch.undo()
        for mod in [m for m in sys.modules if m == "tiny_scheme" or m.startswith("tiny_scheme.")]:
            del sys.modules[mod]
        schemes.cache_clear()
    assert scheme_names() == before


def test_installed_scheme_runs_offline(site):
    code = ("import json; from sim_world.scenario import build_setup; "
            "from sim_world.offline import run_offline; r = run_offline(build_setup('tiny_line')); "
            "print(json.dumps(r['status.position_error'][-1].tolist()))")
    final = json.loads(_python(code, _env(site)))
    # no feed-forward: each follower settles U / k_v = 0.5 m / 1 s^-1 behind its slot
    assert final == pytest.approx([0.5, 0.5], abs=1e-3)


def test_installed_scheme_runs_over_dds_evaluates_and_reruns(site, tmp_path):
    env = _env(site)
    result = formation_run("tiny_line", "--t-end", "1", "--bag-dir", str(tmp_path),
                           "--name", "tiny", env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    bag = tmp_path / "tiny"
    ev = subprocess.run([str(BIN / "formation-eval"), str(bag), "--no-plots", "--no-json"],
                        env=env, capture_output=True, text=True, timeout=60)
    assert ev.returncode == 0 and "scheme tiny" in ev.stdout, ev.stdout + ev.stderr
    rerun = subprocess.run([str(BIN / "formation-replay"), str(bag), "--rerun"], env=env,
                           capture_output=True, text=True, timeout=60)
    assert rerun.returncode == 0 and "IDENTICAL" in rerun.stdout, rerun.stdout + rerun.stderr


def test_installed_scheme_appears_in_the_benchmark_without_any_edit(site, tmp_path):
    """The tiny scheme declares no benchmark tasks: its shipped scenario is a task of its own,
    run in the quick suite's ``own`` section, in the same report as a shipped scheme."""
    out = tmp_path / "bench"
    result = subprocess.run([sys.executable, "-m", "sim_world.cli.bench", "--suite", "quick",
                             "--case", "own", "--case", "line", "--scheme", "tiny", "--scheme",
                             "consensus", "--workers", "0", "--quiet", "--out", str(out)],
                            env=_env(site), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads((out / "report.json").read_text())
    cells = {(c["case"], c["entrant"]): c for c in report["cells"]}
    assert ("tiny_line", "tiny") in cells and cells[("tiny_line", "tiny")]["error"] is None
    assert {c["scheme"] for c in report["cells"]} == {"tiny", "consensus"}
    assert "| tiny_line |" in (out / "report.md").read_text()

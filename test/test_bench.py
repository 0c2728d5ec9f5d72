"""formation-bench: the quick suite's report, the one evaluation without a bag, --compare
against a deliberately degraded controller, bad input (one line or a failed cell, never a
traceback). The entry-point scheme's appearance is in test_entry_point_scheme.py."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl.bag import write_offline_bag
from formation_ctrl.evaluation.report import evaluate, evaluate_run
from formation_ctrl.schemes.consensus.controller import ConsensusController
from sim_world.bench.cell_metrics import offline_run_data
from sim_world.bench.report import leaderboard
from sim_world.cli.bench import main
from sim_world.offline import run_offline
from sim_world.scenario import build_setup

TINY_SUITE = """
name: tiny
version: 1
seeds: 2
randomize: {initial_pose: {position_std: 0.2, heading_std: 0.02}}
sections:
  - name: s
    cases:
      - {task: line, t_end: 3.0, window: [2.0, null], gates: {max_error: 2.0}}
      - {task: line, name: line/delay, t_end: 3.0, window: [2.0, null],
         gates: {max_error: 2.0}, disturbance: {kind: delay, steps: 1}}
      - {task: no_such_task}
"""


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("bench_quick")
    assert main(["--suite", "quick", "--workers", "0", "--quiet", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    report["_out"] = out
    return report


@pytest.mark.bench
def test_quick_suite_report_has_every_scheme_section_metric_and_gate(quick):
    out = quick["_out"]
    cells = quick["cells"]
    assert {c["scheme"] for c in cells} >= {"nn_leader_follower", "multibody",
                                            "virtual_leader", "consensus"}
    assert [s["name"] for s in quick["sections"]] == ["seeds", "disturbances", "own"]
    for c in cells:
        assert c["error"] is None, c["error"]
        assert c["passed"], (c["case"], c["entrant"], c["gates"])
        assert c["gates"], c["case"]            # every case of the quick suite has a gate
        for m in ("iae", "rms", "p95", "max", "settle_0.1", "min_separation", "trips", "cpu_us"):
            assert m in c["metrics"]
        assert c["metrics"]["max"]["mean"] >= c["metrics"]["p95"]["mean"] >= 0.0
    md = (out / "report.md").read_text()
    for s in quick["sections"]:
        assert f"## {s['name']}" in md
    assert "**" in md                                       # a best cell marked per row
    assert (out / "summary.png").stat().st_size > 0
    assert len(list(out.glob("case_*.png"))) == len(quick["cases"])
    assert quick["versions"]["formation_ctrl"] and quick["timing"]["runs"] == len(cells)


def test_in_memory_evaluation_equals_the_bag_evaluation(tmp_path):
    setup = build_setup("consensus_line", overrides={"t_end": 2.0})
    series = run_offline(setup, fast=True)
    a = evaluate_run(offline_run_data(setup, series)).report
    b = evaluate(write_offline_bag(setup, series, tmp_path / "bag")).report
    assert a["followers"].keys() == b["followers"].keys()
    for f in a["followers"]:
        fa, fb = a["followers"][f], b["followers"][f]
        for key in ("windows", "convergence", "final", "effort", "saturation", "outage"):
            assert fa[key] == fb[key], (f, key)
        assert fa["commands"]["missed"] == fb["commands"]["missed"] == 0
    assert a["formation"]["min_separation"] == b["formation"]["min_separation"]


def _tiny(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY_SUITE)
    return path


@pytest.mark.bench
def test_same_command_same_table_and_compare_flags_a_degraded_controller(
        tmp_path, monkeypatch, capsys):
    suite = _tiny(tmp_path)
    args = ["--suite", str(suite), "--workers", "0", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b"), "--compare",
                        str(tmp_path / "a" / "report.json")]) == 0
    assert "no change beyond the seed spread" in capsys.readouterr().out
    a, b = (json.loads((tmp_path / d / "report.json").read_text()) for d in "ab")
    assert leaderboard(a, "s") == leaderboard(b, "s")
    assert a["unrun"] == {"no_such_task": ["no scheme declares task 'no_such_task'"]}

    step = ConsensusController.step

    def degraded(self, *args, **kw):                  # a slower, sluggish controller
        return np.asarray(step(self, *args, **kw)) * 0.5

    monkeypatch.setattr(ConsensusController, "step", degraded)
    assert main(args + ["--out", str(tmp_path / "c"), "--compare",
                        str(tmp_path / "a" / "report.json")]) == 1
    text = capsys.readouterr().out
    assert "REGRESSION line / consensus: gate max_error" in text
    assert "worse: line / consensus: max" in text


def test_a_scheme_that_raises_is_a_failed_cell_with_its_reason(tmp_path, monkeypatch, capsys):
    def broken(self, *args, **kw):
        raise RuntimeError("controller exploded")

    monkeypatch.setattr(ConsensusController, "step", broken)
    out = tmp_path / "r"
    assert main(["--suite", str(_tiny(tmp_path)), "--workers", "0", "--quiet", "--seeds", "1",
                 "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert all("controller exploded" in c["error"] for c in report["cells"])
    md = (out / "report.md").read_text()
    assert "| line | error |" in md and "controller exploded" in md
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--suite", "no_such_suite"], "unknown suite 'no_such_suite'"),
    (["--suite", "quick", "--case", "nope"], "unknown case 'nope' in suite quick"),
    (["--suite", "quick", "--scheme", "nope"], "unknown scheme 'nope'"),
    (["--suite", "/nonexistent/suite.yaml"], "no such suite file"),
])
def test_bad_input_is_one_line(argv, message, capsys):
    assert main(argv + ["--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


@pytest.mark.parametrize("text, field", [
    ("sections: [{name: s, cases: [{task: line, disturbance: {kind: quake}}]}]",
     "sections[0].cases[0].disturbance.kind"),
    ("sections: [{name: s, cases: [{task: line, gates: {max_eror: 1}}]}]",
     "unknown threshold 'max_eror'"),
    ("seeds: 0\nsections: [{name: s, cases: [{task: line}]}]", "seeds"),
    ("sections: [{name: s, cases: [{task: line, t_ned: 3}]}]", "t_ned"),
    ("sections: [{: [}", "cannot read the suite"),
])
def test_bad_suite_file_names_the_field(text, field, capsys):
    path = Path(tempfile.mkdtemp()) / "bad.yaml"
    path.write_text(text)
    assert main(["--suite", str(path), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and str(path) in err[0], err


def test_a_case_randomize_replaces_the_suites(tmp_path):
    """A case's own ``randomize`` (robots 1 m apart need a tenth of the suite's spread) is the
    one its seeds draw from; a case without one draws the suite's."""
    import dataclasses

    from sim_world.bench.cases import run_case
    from sim_world.bench.suite import load_suite
    path = tmp_path / "own.yaml"
    path.write_text(TINY_SUITE.replace(
        "{task: line, t_end: 3.0, window: [2.0, null], gates: {max_error: 2.0}}",
        "{task: v_shape, t_end: 0.05, randomize: {initial_pose: {position_std: 0.0}}}"))
    own, delayed, _ = load_suite(path).cases()
    assert own.randomize == {"initial_pose": {"position_std": 0.0}} and delayed.randomize is None
    spread = {"initial_pose": {"position_std": 1.0, "heading_std": 0.0}}
    start = run_case(own, "v_shape", None, 1, {})          # no draws at all
    first = lambda run: run.series["planar"][0]            # noqa: E731
    assert np.array_equal(first(run_case(own, "v_shape", None, 1, spread)), first(start))
    suites = run_case(dataclasses.replace(own, randomize=None), "v_shape", None, 1, spread)
    assert np.abs(first(suites) - first(start)).max() > 0.1        # the suite's draw

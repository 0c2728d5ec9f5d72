"""The DDS benchmark (scripts/bench_dds.py) reports a failing configuration and goes on."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
bench_dds = importlib.import_module("bench_dds")

FIGURES = {"steps": 200, "wall_time_s": 10.0, "real_time_factor": 1.0,
           "misses": {"f1": 60, "f2": 0}, "latency": {"median_ms": 1.5, "p99_ms": 12.0},
           "processes": {"world": [(40.0, 90.0)], "follower": [(60.0, 120.0)]}}


def test_scaling_prints_a_failing_configuration_and_goes_on(monkeypatch, tmp_path, capsys):
    def fake_run(scenario, mode, t_end, bags, name, extra=()):
        if name == "h24_100hz":        # failed its gates, its bag has the summary: figures
            return {**FIGURES, "failed": "formation-run exit 1: world: f3 lost"}
        if name == "h24_50hz":         # crashed before a summary: no figures
            return {"failed": "formation-run exit 1: formation-run: world exited with code -9"}
        return dict(FIGURES)
    monkeypatch.setattr(bench_dds, "run", fake_run)
    assert bench_dds.scaling(10.0, tmp_path) is False
    rows = capsys.readouterr().out.splitlines()[1:]
    assert len(rows) == 3, rows
    assert rows[0].split()[:6] == ["100", "Hz", "200", "15.0", "30.0", "1.50"], rows[0]
    assert rows[0].endswith("  FAILING: formation-run exit 1: world: f3 lost"), rows[0]
    assert rows[1] == ("50 Hz              no figures  FAILING: formation-run exit 1: "
                       "formation-run: world exited with code -9")
    assert rows[2].startswith("20 Hz") and "FAILING" not in rows[2]


def test_summary_and_reason_of_a_failed_run(tmp_path):
    from formation_ctrl.bag import write_offline_bag
    from sim_world.offline import run_offline
    from sim_world.scenario import build_setup

    setup = build_setup("v_shape", None, {"t_end": 0.2})
    write_offline_bag(setup, run_offline(setup), tmp_path / "bag")
    assert bench_dds.bag_summary(tmp_path / "bag")["mode"] == "offline"
    assert bench_dds.bag_summary(tmp_path / "none") is None
    reason = bench_dds.failure_reason(1, "bag: b\nworld: [ERROR] f2 lost\n",
                                      "formation-run: ROS_DOMAIN_ID=4 (free on this host)\n")
    assert reason == "formation-run exit 1: world: [ERROR] f2 lost"
    lost = bench_dds.failure_reason(1, "", "", {"lost": {"f1": [], "f7": [[40, -1]]}})
    assert lost == "formation-run exit 1: f7 lost"

"""Monte-Carlo evaluation (sim_world/monte_carlo/, formation-mc)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from formation_ctrl.geometry import unicycle_arc
from sim_world import monte_carlo as mc
from sim_world.cli.mc import main as mc_main
from sim_world.leader_model import (
    leader_config,
    scaled_leader_section,
    simulate_leader,
    simulate_leader_batch,
)
from sim_world.monte_carlo import runner, study
from sim_world.offline import run_offline
from sim_world.scenario import build_setup, load_scenario
from sim_world.vehicles import lag_unicycle_step

from support.mc_cases import all_randomizations, short_v_shape


def test_zero_randomization_equals_run_offline():
    sc = short_v_shape(5.0)
    setup = build_setup(sc)
    cfg = mc.zero_config(1)
    bat = runner.run_batched(setup, cfg, record=True)
    ref = run_offline(setup)
    assert np.max(np.abs(bat["planar"][:, 0] - ref["planar"])) <= 1e-9
    assert np.max(np.abs(bat["commands"][:, 0, :, 0] - ref["commands"][:, :, 0])) <= 1e-9
    assert np.max(np.abs(bat["commands"][:, 0, :, 1] - ref["commands"][:, :, 5])) <= 1e-9
    ref_m = mc.run_metrics(ref, cfg, true_error=True)
    for key in mc.METRICS:
        a, b = float(bat["per_run"][key][0]), ref_m[key]
        assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9 * max(1.0, abs(b)), key
    # and the looped generic path is the same run
    loop = runner.run_looped(sc, setup, cfg)
    assert loop["per_run"]["steady_error"][0] == pytest.approx(ref_m["steady_error"], abs=1e-12)


def test_batched_equals_looped_with_every_randomization():
    sc = short_v_shape(2.5)  # 301 steps: several noise chunks
    setup = build_setup(sc)
    cfg = all_randomizations(2)
    var = mc.sample_variants(cfg, 3)
    assert var.delay.max() > 0 and var.yaw_rate_lag.max() > 0
    bat = runner.run_batched(setup, cfg, var)["per_run"]
    loop = runner.run_looped(sc, setup, cfg, var)["per_run"]
    for key in ("steady_error", "min_pair_distance", "effort_accel", "effort_yaw", "flip_steps"):
        np.testing.assert_allclose(bat[key], loop[key], rtol=1e-7, atol=1e-9, err_msg=key)
    # the randomization had an effect
    nominal = runner.run_batched(setup, mc.zero_config(1))["per_run"]
    assert not np.allclose(bat["effort_yaw"], nominal["effort_yaw"][0])


def test_chunks_of_runs_equal_one_batch():
    """What each Dask task runs (run_chunk on a contiguous chunk), here in process: the same
    numbers as one batch (test_monte_carlo_dask.py runs it on a cluster)."""
    from sim_world.monte_carlo.cluster import chunk_runs, run_chunk

    sc = short_v_shape(1.0)
    setup = build_setup(sc)
    cfg = all_randomizations(3)
    var = mc.sample_variants(cfg, 3)
    one = runner.run_batched(setup, cfg)["per_run"]
    two = [run_chunk(sc, setup, cfg, var.subset(sel), True, None) for sel in chunk_runs(3, 2)]
    for key in mc.METRICS:
        np.testing.assert_allclose(one[key], np.concatenate([p[key] for p in two]), rtol=1e-12,
                                   atol=1e-12)   # a chunk of one run steps on floats


def test_randomization_reproducible_from_seed():
    cfg = all_randomizations(5)
    a, b = mc.sample_variants(cfg, 3), mc.sample_variants(cfg, 3)
    for f in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))
    short = mc.sample_variants(cfg, 3, runs=3)  # run i does not depend on N
    np.testing.assert_array_equal(short.position_offset, a.position_offset[:3])
    np.testing.assert_array_equal(short.acceleration_scale, a.acceleration_scale[:3])
    other = mc.sample_variants(dataclasses.replace(cfg, seed=8), 3)
    assert not np.allclose(other.position_offset, a.position_offset)
    lo, hi = cfg.acceleration_scale
    assert np.all((a.acceleration_scale >= lo) & (a.acceleration_scale <= hi))
    assert set(a.delay.tolist()) <= {0, 1, 2, 3}
    setup = build_setup(short_v_shape(0.5))
    r1 = runner.run_batched(setup, dataclasses.replace(cfg, runs=2))["per_run"]
    r2 = runner.run_batched(setup, dataclasses.replace(cfg, runs=2))["per_run"]
    np.testing.assert_array_equal(r1["effort_yaw"], r2["effort_yaw"])


def test_leader_batch_matches_scalar_model():
    sec = {k: v for k, v in load_scenario("v_shape")["leader"].items() if k != "name"}
    scales = np.array([[1.0, 1.0, 1.0], [1.25, 0.8, 0.9]])
    st, nu = simulate_leader_batch(leader_config(sec), 0.01, 10.0, *scales.T)
    for i, (a, s, k) in enumerate(scales):
        ref = simulate_leader(leader_config(scaled_leader_section(sec, a, s, k)), 0.01, 10.0)
        assert np.max(np.abs(st[i] - ref.state)) < 1e-9
        assert np.max(np.abs(nu[i] - ref.nu)) < 1e-12
    assert np.max(np.abs(st[0] - st[1])) > 1.0  # the scaling changes the maneuver


def test_lag_unicycle():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 3))
    u, r = rng.normal(size=4), rng.normal(size=4)
    new, r_act = lag_unicycle_step(x, np.zeros(4), u, r, np.zeros(4), 0.01)
    np.testing.assert_array_equal(new, unicycle_arc(x, u, r, 0.01))   # T = 0: ideal unicycle
    np.testing.assert_array_equal(r_act, r)
    big_t, dt = 0.05, 0.01
    new, r_act = lag_unicycle_step(x, np.zeros(4), u, r, np.full(4, big_t), dt)
    np.testing.assert_allclose(r_act, r * (1 - math.exp(-dt / big_t)), rtol=1e-12)
    dpsi = r * (dt - big_t * (1 - math.exp(-dt / big_t)))           # analytic heading change
    np.testing.assert_allclose(new[:, 2] - x[:, 2], dpsi, rtol=1e-12)


def test_distributions_tiny_n():
    per_run = {"settle_time": np.array([1.0, 2.0, np.nan, 4.0]),
               "steady_error": np.array([0.1, 0.4, 0.2, 0.3]),
               "min_pair_distance": np.array([5.0, 1.0, 3.0, 2.0]),
               "effort_accel": np.ones(4), "effort_yaw": np.arange(4.0),
               "flip_steps": np.array([0.0, 0.0, 3.0, 0.0]),
               "nonfinite": np.array([False, False, False, False]),
               "error_above_limit": np.array([False, True, False, False]),
               "failed": np.array([False, True, True, False])}
    d = mc.distributions(per_run)
    assert d["settle_time"]["median"] == 2.0 and d["settle_time"]["n_nan"] == 1
    assert d["settle_time"]["worst"] == 4.0
    assert d["settle_time"]["p95"] == pytest.approx(np.percentile([1, 2, 4], 95))
    assert d["steady_error"]["median"] == pytest.approx(0.25)
    assert d["steady_error"]["p95"] == pytest.approx(0.385)        # 0.3 + 0.85 * 0.1
    assert d["min_pair_distance"]["worst"] == 1.0                  # lower is worse
    assert d["min_pair_distance"]["p95"] == pytest.approx(1.15)    # 5th percentile
    f = mc.failure_counts(per_run)
    assert (f["failed"], f["heading_flip"], f["error_above_limit"]) == (2, 1, 1)
    assert f["failed_runs"] == [1, 2] and f["rate"] == 0.5


def test_finish_metrics_failure_rules():
    t = np.linspace(0.0, 10.0, 11)
    worst = np.stack([np.r_[np.full(5, 1.0), np.full(6, 0.05)],      # settles at t = 5
                      np.full(11, 6.0),                               # error > 5 m
                      np.full(11, 0.01)], axis=1)                     # settled throughout
    cfg = mc.MCConfig()
    out = mc.finish_metrics(t, worst, cfg, np.ones(3), np.zeros(3), np.zeros(3),
                            np.array([0.0, 0.0, 2.0]), np.array([False, False, False]))
    assert out["settle_time"][0] == 5.0 and math.isnan(out["settle_time"][1])
    assert out["settle_time"][2] == 0.0
    assert mc.steady_start(t, cfg) == 6.0                             # last 40 %
    assert out["steady_error"].tolist() == [0.05, 6.0, 0.01]
    assert out["failed"].tolist() == [False, True, True]


def test_config_errors_name_file_and_field(tmp_path):
    p = tmp_path / "mc.yaml"
    p.write_text("sensor_noise: {position_std: -1}\n")
    with pytest.raises(mc.MCConfigError, match=r"mc\.yaml: field 'sensor_noise.position_std'"):
        mc.load_config(p)
    p.write_text("delay: {stepz: [0, 1]}\n")
    with pytest.raises(mc.MCConfigError, match="field 'delay.stepz': unknown"):
        mc.load_config(p)
    p.write_text("runs: 3\nmodel: {yaw_rate_lag: 0.02}\n")
    cfg = mc.load_config(p)
    assert cfg.runs == 3 and cfg.yaw_rate_lag == (0.02, 0.02)
    assert mc.MCConfig().as_dict() == mc.config_from_dict(mc.MCConfig().as_dict()).as_dict()


def test_cli_tiny_run_writes_json_and_png(tmp_path, capsys):
    out = tmp_path / "mc"
    assert mc_main(["v_shape", "-n", "4", "--t-end", "1", "--seed", "3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "settle_time" in text and "batched: 4 runs" in text
    rep = json.loads((out / "report.json").read_text())
    assert rep["runs"] == 4 and rep["mode"] == "batched" and rep["config"]["seed"] == 3
    assert len(rep["per_run"]["steady_error"]) == 4
    assert set(rep["distributions"]) == set(mc.METRICS)
    assert len(rep["variants"]["delay"]) == 4
    pngs = sorted(p.name for p in out.glob("hist_*.png"))
    assert len(pngs) == len(mc.METRICS)
    assert (out / pngs[0]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv, needle", [
    (["no_such_scenario", "-n", "2"], "unknown scenario 'no_such_scenario'"),
    (["v_shape", "-n", "0"], "field 'runs'"),
    (["v_shape", "--preset", "bogus"], "controller.preset"),
])
def test_cli_bad_input_exits_2_one_line(argv, needle, capsys):
    assert mc_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("formation-mc: error:") and needle in err
    assert len(err.splitlines()) == 1


def test_cli_bad_config_file(tmp_path, capsys):
    p = tmp_path / "bad.yaml"
    p.write_text("maneuver:\n  steering_scale: [2.0, 1.0]\n")
    assert mc_main(["v_shape", "--config", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(p) in err and "maneuver.steering_scale" in err and len(err.splitlines()) == 1


def test_unsupported_randomization_is_an_error_naming_it():
    asked = mc.config_from_dict({"maneuver": {"acceleration_scale": [0.9, 1.1]}})
    with pytest.raises(mc.MCConfigError, match=r"'maneuver\.acceleration_scale' is not "
                                               r"supported for scheme 'virtual_leader'"):
        runner.check_support("virtual_leader", asked)
    notes = runner.check_support("virtual_leader", mc.MCConfig())   # only defaults: notes
    assert any("maneuver.acceleration_scale" in n and "not applied" in n for n in notes)
    assert any(n.startswith("model randomization not supported") for n in notes)
    assert runner.check_support("nn_leader_follower", asked) == []


def test_scheme_without_hooks_runs_generic_randomizations_only(monkeypatch):
    from sim_world.schemes import get_world, worlds

    monkeypatch.setitem(worlds(), "nn_leader_follower",
                        dataclasses.replace(get_world("nn_leader_follower"), perturbations=None))
    assert runner.hooks_for("nn_leader_follower") is mc.NO_HOOKS
    sc = short_v_shape(1.0)
    setup = build_setup(sc)
    assert not runner.can_batch(setup)
    cfg = dataclasses.replace(mc.zero_config(2, seed=3), noise_position_std=0.05,
                              delay_steps=(1, 2))
    res = study.monte_carlo(sc, setup, cfg)
    assert res["mode"] == "looped" and res["notes"] == []
    nominal = runner.run_looped(sc, setup, mc.zero_config(1))["per_run"]
    assert not np.allclose(res["per_run"]["effort_yaw"], nominal["effort_yaw"][0])
    notes = runner.check_support("nn_leader_follower", mc.MCConfig())
    assert {n.split()[0] for n in notes} == {"initial_pose", "maneuver", "model"}
    asked = mc.config_from_dict({"model": {"yaw_rate_lag": [0.0, 0.02]}}, base=cfg)
    with pytest.raises(mc.MCConfigError, match=r"'model\.yaw_rate_lag'"):
        study.monte_carlo(sc, setup, asked)


def test_hooks_must_be_monte_carlo_hooks(monkeypatch):
    from formation_ctrl.schemes import SchemeError
    from sim_world.schemes import get_world, worlds

    broken = dataclasses.replace(get_world("nn_leader_follower"), perturbations=mc.METRICS)
    monkeypatch.setitem(worlds(), "nn_leader_follower", broken)
    with pytest.raises(SchemeError, match="is not a sim_world.monte_carlo.MonteCarloHooks"):
        runner.hooks_for("nn_leader_follower")
    with pytest.raises(ValueError, match="unknown manoeuvre"):
        mc.MonteCarloHooks(randomizations=frozenset({"manoeuvre"}))

"""Evaluation of bags: analytic synthetic runs, offline-simulation bags, real ROS 2 bags,
truncated and corrupted copies, thresholds and the CLI, bag-driven re-runs, speed."""

from __future__ import annotations

import json
import math
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl import bag as bagmod
from formation_ctrl.cli.evaluate import main as eval_main
from formation_ctrl.evaluation import (
    EvaluationError,
    evaluate,
    first_and_settle,
    format_table,
    format_value,
    jsonable,
    load_thresholds,
    settle_time_below,
    verdict,
)
from formation_ctrl.slots import formation_geometry
from formation_ctrl.stamps import step_stamp_ns
from formation_ctrl.topics import RUN_INFO_TOPIC
from sim_world.rerun import rerun

from support.scripted import chunk_offsets
from support.synthetic import synthetic_run

REALBAGS = sorted(Path("/work/shared/realbags").glob("*.mcap"))


@pytest.fixture(scope="module")
def syn_bag(tmp_path_factory):
    setup, result = synthetic_run(duration=6.0, dt=0.01, n_followers=3)
    return bagmod.write_offline_bag(setup, result, tmp_path_factory.mktemp("syn") / "syn")


@pytest.fixture(scope="module")
def vshape_bag(tmp_path_factory):
    scenario = pytest.importorskip("sim_world.scenario")
    offline = pytest.importorskip("sim_world.offline")
    setup = scenario.build_setup("v_shape", overrides={"t_end": 4.0})
    result = offline.run_offline(setup)
    path = bagmod.write_offline_bag(setup, result, tmp_path_factory.mktemp("vs") / "v_shape")
    return path, result


def test_first_and_settle_definitions():
    t = np.arange(6.0)
    e = np.array([1.0, 0.05, 0.2, 0.05, 0.01, 0.0])
    assert first_and_settle(t, e, 0.1) == (1.0, 3.0)
    assert first_and_settle(t, np.full(6, 0.5), 0.1) == (None, None)
    assert first_and_settle(t, np.r_[0.01, 0.2, 0.01, 0.01, 0.01, 0.5], 0.1) == (0.0, None)


def test_one_never_value_and_how_it_prints():
    t = np.arange(-2.0, 4.0)
    e = np.array([0.05, 0.05, 0.2, 0.05, 0.01, 0.0])
    assert settle_time_below(t, e, 0.1) == 1.0                     # default: samples t >= 0
    assert settle_time_below(t, np.r_[e[:2], 0.05, e[3:]], 0.1, -math.inf) == -2.0
    assert math.isnan(settle_time_below(t, np.r_[e[:-1], 0.5], 0.1, -math.inf))   # never
    assert settle_time_below(t, np.r_[e[:-2], np.nan, 0.0], 0.1) == 3.0   # NaN is not below
    # report: None (never) prints "-" and null; a non-finite float "nan" and null
    assert format_value(None) == "-" and format_value(math.nan) == "nan"
    assert json.dumps(jsonable({"a": None, "b": math.nan, "c": [math.inf, 1.0]})) == (
        '{"a": null, "b": null, "c": [null, 1.0]}')


def test_verdict_of_a_report():
    assert verdict({"problems": []}) == (0, None)
    assert verdict({"problems": [], "passed": False}) == (1, None)
    assert verdict({"problems": ["cut"], "passed": True}) == (0, None)
    code, reason = verdict({"problems": ["cut"], "passed": True}, strict=True)
    assert code == 1 and "--strict" in reason


def test_geometry_of_the_three_spec_kinds():
    n = 1
    lead = np.array([[5.0, 1.0, 0, 0, 0, np.sin(0.25), np.cos(0.25)]])   # yaw 0.5
    # distance-bearing: follower exactly in the slot d=10 behind-right phi=0.3
    ang = 0.5 + 0.3
    own = np.array([[5 - 10 * np.cos(ang), 1 - 10 * np.sin(ang), 0, 0, 0, 0, 1.0]])
    spec = np.array([[0, 10.0, 0.3, 0, 0, 0, 0]])
    g = formation_geometry(np.zeros(n, int), spec, lead[:, None], own)
    assert g["e_norm"][0] < 1e-12 and g["d"][0] == pytest.approx(10) and \
        g["phi"][0] == pytest.approx(0.3)
    # the follower 1 m further ahead along the leader heading: e_long = -1, e_lat = 0
    own2 = own.copy()
    own2[0, :2] += [np.cos(0.5), np.sin(0.5)]
    g = formation_geometry(np.zeros(n, int), spec, lead[:, None], own2)
    assert g["e_long"][0] == pytest.approx(-1) and g["e_lat"][0] == pytest.approx(0, abs=1e-12)
    # virtual leader: VL1 at origin, VL2 on +y; slot d=2 at theta=+pi/2 -> (-2, 0)
    refs = np.array([[[0, 0, 0, 0, 0, 0, 1.0], [0, 5, 0, 0, 0, 0, 1.0]]])
    spec = np.array([[1, 2.0, math.pi / 2, 0, 0, 0, 0]])
    own = np.array([[-2.0, 0.5, 0, 0, 0, 0, 1.0]])
    g = formation_geometry(np.ones(n, int), spec, refs, own)
    assert g["p_des"][0] == pytest.approx([-2, 0])
    assert g["e_long"][0] == pytest.approx(-0.5) and g["e_lat"][0] == pytest.approx(0, abs=1e-12)
    # body offset (-10, 2) in the leader frame (yaw 0.5)
    spec = np.array([[2, 0, 0, 0, -10.0, 2.0, 0]])
    c, s = np.cos(0.5), np.sin(0.5)
    own = np.array([[5 - 10 * c - 2 * s, 1 - 10 * s + 2 * c, 0, 0, 0, 0, 1.0]])
    g = formation_geometry(np.full(n, 2), spec, lead[:, None], own)
    assert g["e_norm"][0] < 1e-12 and g["d_c"][0] == pytest.approx(math.hypot(10, 2))


def test_synthetic_run_metrics_are_analytic(syn_bag):
    ev = evaluate(syn_bag)
    rep = ev.report
    assert rep["run"]["followers"] == ["f1", "f2", "f3"] and rep["run"]["scheme"] == \
        "nn_leader_follower"
    for i, f in enumerate(["f1", "f2", "f3"]):
        m = rep["followers"][f]
        fe = ev.followers[f]
        a = (-1) ** i * 0.5 * np.exp(-fe.t)
        assert np.allclose(fe.geometry["e_lat"], a, atol=1e-9)
        assert np.allclose(fe.geometry["e_long"], 0, atol=1e-9)
        # |e| < 0.1 first at ceil(ln 5 / dt) dt, < 0.01 at ceil(ln 50 / dt) dt
        assert m["convergence"]["0.1"]["first"] == pytest.approx(1.61)
        assert m["convergence"]["0.1"]["settle"] == pytest.approx(1.61)
        assert m["convergence"]["0.01"]["first"] == pytest.approx(3.92)
        all_w = m["windows"]["all"]
        assert all_w["max_position_error"] == pytest.approx(0.5, abs=1e-9)
        assert all_w["rms_position_error"] == pytest.approx(
            math.sqrt(np.mean((0.5 * np.exp(-fe.t)) ** 2)), rel=1e-6)
        steady = m["windows"]["steady"]                    # (3.6, 6.0]
        assert steady["max_position_error"] == pytest.approx(0.5 * np.exp(-3.61), rel=1e-6)
        est = m["estimate"]
        assert est["truth_source"] == "odometry"
        assert est["windows"]["all"]["rms"] == pytest.approx([0.01, 0.01], abs=1e-6)
        assert m["commands"]["missed"] == 0 and m["commands"]["late"] == 0
        assert m["saturation"]["speed_saturated"] == 0
    sep = rep["formation"]["min_separation"]
    assert 6.4 < sep["distance"] < 7.6
    assert "f1" in format_table(ev)


def _write_small_bag(path: Path, *, drop=(), late=(), dt=0.01, n=100, with_info=True,
                     with_status=False):
    """Leader straight at 10 m/s, f1 exactly 10 m behind; cmd log times 1 ms (late: 8 ms)."""
    topics = bagmod.layout_topics(["leader", "f1"], ["f1"])
    if not with_info:
        topics.pop(RUN_INFO_TOPIC)
    with bagmod.BagRecorder(path, topics, flush_period_s=None) as bag:
        if with_info:
            info = {"run_id": "small", "scheme": "nn_leader_follower", "mode": "realtime",
                    "dt": dt, "t_start": 0.0, "n_steps": n, "world_vehicles": ["leader", "f1"],
                    "follower_names": ["f1"], "reference_names": ["leader"],
                    "followers": {"f1": {"spec.distance": 10.0, "spec.bearing": 0.0}}}
            bag.write_raw(RUN_INFO_TOPIC, 0, bagmod.encode_string(bagmod.dump_yaml(info)))
        for k in range(n):
            ns = step_stamp_ns(k, dt)
            recv = 10**12 + ns
            x = 10.0 * k * dt
            bag.write_raw("/leader/pose", recv, bagmod.encode_pose_stamped(
                np.array([x, 0, 0, 0, 0, 0, 1.0]), ns))
            bag.write_raw("/f1/pose", recv + 100_000, bagmod.encode_pose_stamped(
                np.array([x - 10, 0, 0, 0, 0, 0, 1.0]), ns))
            if k not in drop:
                delay = 8_000_000 if k in late else 1_000_000
                bag.write_raw("/f1/cmd_vel", recv + 100_000 + delay,
                              bagmod.encode_twist_stamped(np.array([10, 0, 0, 0, 0, 0.0]), ns))
            if with_status:
                bag.write("/f1/status", recv + 200_000, bagmod.make_status(
                    {"vehicle": "f1", "commanded": {"reference": "leader", "distance": 10.0}},
                    ns))
    return path


def test_missed_and_late_commands_from_receive_times(tmp_path):
    bag = _write_small_bag(tmp_path / "b", drop={5, 6, 50}, late={10, 11, 12, 70})
    ev = evaluate(bag)
    cmd = ev.report["followers"]["f1"]["commands"]
    assert cmd["late_limit_ms"] == pytest.approx(2.0)          # min(0.2 * 10 ms, 5 ms)
    assert (cmd["expected"], cmd["received"], cmd["missed"], cmd["late"]) == (100, 97, 3, 4)
    assert cmd["latency_ms"]["median"] == pytest.approx(1.0)
    assert cmd["first_missed_t"] == pytest.approx(0.05)
    assert ev.report["followers"]["f1"]["windows"]["all"]["max_position_error"] < 1e-9
    assert any("summary" in p for p in ev.report["problems"])
    assert eval_main([str(bag), "--no-plots", "--no-json", "--max-late", "3"]) == 1
    assert eval_main([str(bag), "--no-plots", "--no-json", "--max-late", "4",
                      "--max-missed", "3"]) == 0


def test_roles_found_without_run_info(tmp_path):
    bag = _write_small_bag(tmp_path / "b", with_info=False, with_status=True)
    ev = evaluate(bag)
    assert ev.report["run"]["followers"] == ["f1"]
    assert ev.report["run"]["dt"] == pytest.approx(0.01)
    assert any("run_info" in p for p in ev.report["problems"])


def test_offline_sim_bag_matches_controller_status(vshape_bag):
    path, result = vshape_bag
    ev = evaluate(path)
    assert ev.report["run"]["followers"] == ["f1", "f2", "f3"]
    for j, f in enumerate(["f1", "f2", "f3"]):
        pe = result["status.position_error"][:, j]
        ok = np.isfinite(pe)
        assert np.allclose(ev.followers[f].geometry["e_norm"][ok], pe[ok], atol=1e-12)
        assert ev.report["followers"][f]["spec_final"]["distance"] == pytest.approx(
            result["status.commanded.distance"][-1, j])


def test_cli_outputs_and_exit_codes(vshape_bag, tmp_path, capsys):
    path, _ = vshape_bag
    out = tmp_path / "out"
    assert eval_main([str(path), "--out", str(out), "--max-error", "100"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["passed"] is True and report["checks"][0]["name"] == "max_error"
    for name in ("trajectories", "spec", "commands", "estimate", "position_errors"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "follower" in text and "PASS" in text
    assert eval_main([str(path), "--no-plots", "--no-json", "--max-error", "1e-6"]) == 1
    thr = tmp_path / "t.yaml"
    thr.write_text("thresholds:\n  window: all\n  min_separation: 1.0\n  max_error: 100\n")
    assert load_thresholds(thr)["window"] == "all"
    assert eval_main([str(path), "--no-plots", "--no-json", "--thresholds", str(thr)]) == 0
    thr.write_text("max_eror: 1\n")
    assert eval_main([str(path), "--no-plots", "--no-json", "--thresholds", str(thr)]) == 2
    assert "unknown threshold 'max_eror'" in capsys.readouterr().err


@pytest.mark.parametrize("bag", REALBAGS, ids=lambda p: p.stem)
def test_every_real_bag_gets_a_clear_answer(bag, capsys):
    code = eval_main([str(bag), "--no-plots", "--no-json"])
    cap = capsys.readouterr()
    assert code == 2
    assert "Traceback" not in cap.out + cap.err
    err_lines = [line for line in cap.err.splitlines() if line]
    assert len(err_lines) == 1 and err_lines[0].startswith("formation-eval: error:")
    if "wrong_rmw" in bag.name:
        assert "'wrong_format'" in cap.err and "cdr" in cap.err
    else:
        assert "no formation can be evaluated" in cap.err
        assert "messages:" in cap.out                     # what the bag contains
        with pytest.raises(EvaluationError, match="geometry_msgs"):
            evaluate(bag)


def _mcap_of(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def _copy_mcap(src: Path, dst: Path) -> Path:
    shutil.copy(_mcap_of(src), dst)
    return dst


def test_truncated_bag_evaluates_what_is_there(syn_bag, tmp_path, capsys):
    data = _mcap_of(syn_bag).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    ev = evaluate(cut)
    probs = " ".join(ev.report["problems"])
    assert "truncated" in probs and "no MCAP footer" in probs
    assert 1.0 < ev.report["run"]["t_end"] < 6.0               # later data lost, earlier kept
    assert eval_main([str(cut), "--no-plots", "--no-json"]) == 0
    assert "warning:" in capsys.readouterr().out
    assert eval_main([str(cut), "--no-plots", "--no-json", "--strict"]) == 1
    # a bag directory whose metadata.yaml is gone (killed recorder)
    d = tmp_path / "nometa"
    shutil.copytree(syn_bag, d)
    (d / "metadata.yaml").unlink()
    ev = evaluate(d)
    assert any("metadata.yaml" in p for p in ev.report["problems"])
    # nothing usable: header only
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(data[:8])
    with pytest.raises(EvaluationError, match="header"):
        evaluate(tiny)


def test_corrupted_bags_report_and_go_on(syn_bag, tmp_path):
    buf = bytearray(_mcap_of(syn_bag).read_bytes())
    chunks = chunk_offsets(bytes(buf))
    assert len(chunks) >= 3
    # garbage over a record header inside the second chunk: that chunk fails its CRC and is
    # skipped, the rest is read
    inner = bytearray(buf)
    records = chunks[1] + 9 + 28 + 4 + 0 + 8             # uncompressed chunk: records start
    first_len = struct.unpack_from("<Q", buf, records + 1)[0]
    at = records + 9 + first_len                          # second record of the chunk
    inner[at: at + 9] = b"\xff" * 9
    p1 = tmp_path / "inner.mcap"
    p1.write_bytes(inner)
    ev = evaluate(p1)
    assert any("chunk at byte" in p for p in ev.report["problems"])
    assert ev.report["run"]["t_end"] == pytest.approx(6.0)
    # a destroyed chunk header: the linear scan stops, the summary index resumes later chunks
    outer = bytearray(buf)
    outer[chunks[1]] = 0x00
    p2 = tmp_path / "outer.mcap"
    p2.write_bytes(outer)
    ev = evaluate(p2)
    probs = " ".join(ev.report["problems"])
    assert "invalid record opcode" in probs and "summary index" in probs
    assert ev.report["run"]["t_end"] == pytest.approx(6.0)
    # not an MCAP file at all
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world" * 10)
    with pytest.raises(EvaluationError, match="not an MCAP file"):
        evaluate(junk)
    with pytest.raises(EvaluationError, match="no such file"):
        evaluate(tmp_path / "missing")


def test_rerun_is_identical_for_unchanged_controller(vshape_bag):
    path, _ = vshape_bag
    res = rerun(path)
    assert res["identical"] and all(f["n_compared"] > 300 for f in res["followers"].values())
    assert all(max(f["max_abs_command_difference"]) == 0.0 for f in res["followers"].values())
    open_loop = rerun(path, closed_loop=False)
    assert open_loop["identical"]
    other = rerun(path, preset="literal")
    assert not other["identical"]
    assert max(other["followers"]["f1"]["max_abs_command_difference"]) > 1e-3


def test_25s_four_vehicle_bag_table(tmp_path):
    """A 25 s bag of four vehicles is evaluated into a table of every follower (the time it
    takes is a benchmark's figure: scripts/bench_eval.py, not a timed test)."""
    setup, result = synthetic_run(duration=25.0, dt=0.01, n_followers=3)
    bag = bagmod.write_offline_bag(setup, result, tmp_path / "long")
    assert bagmod.read_bag(bag).n_messages > 37_000
    text = format_table(evaluate(bag))
    assert all(f in text for f in ("f1", "f2", "f3"))


@pytest.mark.parametrize("scenario", ["hexagon", "hexagon_3d", "v_shape_multibody"])
def test_every_scheme_bag_agrees_with_the_controllers_status(scenario, tmp_path):
    """The bag evaluation recomputes the same slot error the controller reported (2-D and 3-D
    virtual leaders, body offsets), and a re-run of the bag is bitwise identical."""
    sc = pytest.importorskip("sim_world.scenario")
    offline = pytest.importorskip("sim_world.offline")
    setup = sc.build_setup(scenario, overrides={"t_end": setup_end(scenario)})
    result = offline.run_offline(setup)
    bag = bagmod.write_offline_bag(setup, result, tmp_path / scenario)
    ev = evaluate(bag)
    assert ev.report["run"]["references"] == sorted(setup.reference_names)
    for j, f in enumerate(setup.follower_names):
        pe = result["status.position_error"][:, j]
        ok = np.isfinite(pe)
        assert ok.sum() > 10
        assert np.allclose(ev.followers[f].geometry["e_norm"][ok], pe[ok], atol=1e-9), f
    assert rerun(bag, closed_loop=False)["identical"]


def setup_end(scenario: str) -> float:
    """Short runs: the test checks consistency, not convergence."""
    return 0.5


def test_car_commands_are_evaluated_as_acceleration_and_steering(tmp_path):
    """Multibody cars publish msg_defs/DriveCommand on cmd_drive: evaluation reads it."""
    from formation_ctrl.bag import write_offline_bag
    from formation_ctrl.evaluation import evaluate, make_figures
    from sim_world.offline import run_offline
    from sim_world.scenario import build_setup
    setup = build_setup("v_shape_multibody", None, {"t_end": 2.0})
    result = run_offline(setup)
    bag = write_offline_bag(setup, result, tmp_path / "cars")
    ev = evaluate(bag)
    f1 = ev.report["followers"]["f1"]
    assert f1["commands"]["missed"] == 0
    effort = f1["effort"]
    k = setup.follower_names.index("f1")
    steering = result["commands"][: setup.n_steps, k, 1]
    assert effort["steering_max_abs"] == pytest.approx(np.abs(steering[1:]).max(), rel=1e-12)
    assert effort["steering_max_abs"] <= 0.5
    assert any(p.name == "commands.png" for p in map(Path, make_figures(ev, tmp_path / "fig")))

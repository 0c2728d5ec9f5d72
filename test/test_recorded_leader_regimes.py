"""Recordings as they are (sim_world.recorded_leader, formation-run --leader-bag): only the
span a run uses is checked, gaps inside it are bridged by the stated policy (refused with
--strict), recordings that start or stand still, are noisy or come at 1-50 Hz are accepted,
and the recording's vehicle class is detected, printed and overridable. The recordings are
the synthetic regimes of sim_world.leader_recordings, written as rosbag2 bags."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl.geometry import unicycle_arc
from formation_ctrl.vehicle_class import CLASS_DIR, VehicleClassError, load_vehicle_class
from sim_world.cli import run as run_cli
from sim_world.leader_recordings import make_recording, write_recording
from sim_world.recorded_leader import RecordingError, load_recording, recorded_trajectory, recording_overrides
from sim_world.recording_gaps import Gap, bridges, gap_warnings
from sim_world.recording_motion import body_rates
from sim_world.scenario import ScenarioError, build_setup, load_scenario

DD = load_vehicle_class("diff_drive")
TURTLEBOT_GAP = (40.824, 1.764)    # s: the gap of the nav2 TurtleBot recording of the issue


@pytest.fixture(scope="module")
def turtlebot(tmp_path_factory) -> Path:
    """A diff_drive 'drive' (60 s, 20 Hz, 2 cm / 0.01 rad) with the TurtleBot's 1.764 s gap
    at t = 40.824 s, Odometry on /odom."""
    rec = make_recording(DD, "drive", seed=7, gaps=(TURTLEBOT_GAP,))
    return write_recording(rec, tmp_path_factory.mktemp("tb") / "drive")


def test_only_the_span_a_run_uses_is_checked(turtlebot) -> None:
    sc = load_scenario("v_shape")
    # a 20 s run does not see the gap at 40.8 s, even with --strict
    over = recording_overrides(sc, turtlebot, "/odom", t_end=20.0, strict=True)
    assert over["t_end"] == 20.0 and over["leader"]["recording"]["strict"] is True
    rec = load_recording(turtlebot, "/odom", span=20.0, strict=True)
    assert 20.0 < rec.duration < 20.1 and rec.gaps == ()
    setup = build_setup(sc, None, over)
    assert setup.scenario["t_end"] == 20.0 and setup.n_steps == 2050
    # the whole recording: refused with --strict, naming the gap; bridged without
    with pytest.raises(RecordingError, match=r"topic /odom: gap of 1.764 s without a pose "
                                             r"after t = 40.824 s \(the limit is 0.5 s\); 1 "
                                             r"gap\(s\) in the span used \(--strict"):
        recording_overrides(sc, turtlebot, "/odom", strict=True)
    full = load_recording(turtlebot, "/odom")
    (gap,) = full.gaps
    assert isinstance(gap, Gap) and full.t[gap.index] == pytest.approx(40.824)
    assert (gap.start, gap.length) == pytest.approx((40.824, 1.764))
    text, = gap_warnings(full, DD.max_extrapolation)
    (b,) = bridges(full, DD.max_extrapolation)
    assert text == (f"leader bag {turtlebot}, topic /odom: gap of 1.764 s without a pose after "
                    f"t = 40.824 s (the limit is 0.5 s): bridged: the leader dead-reckoned "
                    f"0.346 s, held still {b.held:.3f} s, then rejoined the recording in "
                    f"{b.rejoin:.3f} s (--strict refuses gaps)")


def test_damage_after_the_span_is_not_checked(tmp_path) -> None:
    rec = make_recording(DD, "creep", rate=20.0, seed=1)
    pose, t = rec.pose.copy(), rec.t.copy()
    pose[400, 1] = np.nan                    # t = 20 s: a non-finite pose
    t[450], t[451] = t[451], t[450]          # t = 22.5 s: stamps going back
    bag = write_recording(dataclasses.replace(rec, pose=pose, t=t), tmp_path / "b")
    assert load_recording(bag, span=15.0).duration == pytest.approx(15.0, abs=0.06)
    with pytest.raises(RecordingError, match="1 pose\\(s\\) with non-finite values"):
        load_recording(bag, span=21.0)
    with pytest.raises(RecordingError, match="1 pose\\(s\\) with non-finite values"):
        load_recording(bag)


@pytest.mark.parametrize("extrapolate", [0.0, DD.max_extrapolation, 5.0])
def test_a_gap_is_dead_reckoned_held_and_rejoined_without_a_jump(turtlebot, extrapolate) -> None:
    rec = load_recording(turtlebot, "/odom")
    body = body_rates(rec.t, rec.pose, rec.pieces())                       # [u, v, r]
    (b,) = bridges(rec, extrapolate)
    gap = b.gap
    assert b.reckoned == min(extrapolate, gap.length - b.rejoin)
    assert b.reckoned + b.held + b.rejoin == pytest.approx(gap.length)
    tr = recorded_trajectory(rec, tuple(rec.pose[0]), 0.01, extrapolate)   # no rotation
    assert tr.extrapolate == extrapolate
    a, u = rec.pose[gap.index], body[gap.index]
    inside = (tr.t > gap.start) & (tr.t < gap.start + gap.length)
    ahead = tr.t[inside] - gap.start
    # dead-reckoned: the arc of the fitted velocity before the gap
    reckoned = ahead <= b.reckoned
    np.testing.assert_allclose(tr.state[inside][reckoned], unicycle_arc(
        np.broadcast_to(a, (int(reckoned.sum()), 3)), u[0], u[2], ahead[reckoned], u[1]),
        atol=1e-12)
    assert np.all(tr.nu[inside][reckoned] == u)
    # held: still, zero velocity
    held = (ahead > b.reckoned) & (ahead <= b.reckoned + b.held)
    if held.any():
        assert np.all(tr.state[inside][held] == tr.state[inside][held][0])
        assert not np.any(tr.nu[inside][held])
    # rejoined: straight to the pose after the gap, no faster than the recording's top speed
    top = np.percentile(np.hypot(body[:, 0], body[:, 1]), 99)
    step = np.hypot(*np.diff(tr.state[:, :2], axis=0).T) / 0.01
    around = (tr.t[1:] > gap.start) & (tr.t[1:] < gap.start + gap.length + 0.02)
    assert b.rejoin > 0 and step[around].max() <= top * 1.01
    after = tr.t >= gap.start + gap.length
    np.testing.assert_allclose(tr.state[after, 0], np.interp(tr.t[after], rec.t, rec.pose[:, 0]),
                               atol=1e-9)


@pytest.mark.parametrize("rate", [1.0, 5.0, 10.0, 20.0, 50.0])
def test_standing_noisy_recordings_at_1_to_50_hz_are_accepted(tmp_path, rate) -> None:
    """A noisy recording that stands still for 20 s: accepted at every rate without a gap,
    and the leader's fitted velocity stays within the noise of the fit while it stands (a line
    through n = rate W poses over the window W = 2 max(0.5 s, 2 periods): sigma sqrt(12 / (n
    W^2))); finite differences of the same poses would reach 1.7 m/s at 20 Hz."""
    rec = make_recording(DD, "stand_still", rate=rate, seed=3)
    loaded = load_recording(write_recording(rec, tmp_path / "b"))
    assert loaded.gaps == ()
    assert loaded.max_gap == pytest.approx(max(0.5, 2.5 * np.median(np.diff(rec.t))))
    tr = recorded_trajectory(loaded, tuple(loaded.pose[0]), 0.01)
    window = 2 * max(0.5, 2 / rate)
    # at rest from 3.1 to 23.1 s: the times whose window lies within
    standing = (tr.t > 3.2 + window / 2) & (tr.t < 23.0 - window / 2)
    spread = np.sqrt(12 / (rate * window ** 3))      # slope noise per unit of pose noise
    assert np.percentile(np.abs(tr.nu[standing, 0]), 99) < 3 * 0.02 * spread
    assert np.percentile(np.abs(tr.nu[standing, 2]), 99) < 3 * 0.01 * spread
    if rate == 20.0:
        diff = np.hypot(*np.gradient(tr.state[standing, :2], 0.01, axis=0).T)
        assert diff.max() > 1.0


def test_a_recording_starting_at_rest_warms_up_at_rest(tmp_path) -> None:
    rec = make_recording(DD, "start_from_rest", rate=50.0, seed=3)
    sc = load_scenario("v_shape")
    setup = build_setup(sc, None, recording_overrides(
        sc, write_recording(rec, tmp_path / "b"), None, t_end=2.0))
    tr = setup.leader_trajectory
    assert abs(tr.initial_speed) < 0.05                       # not the scenario's 25 m/s
    before = np.array([tr.sample(t)[0] for t in np.arange(-0.5, 0.0, 0.01)])
    assert np.hypot(*(before[:, :2] - tr.state[0, :2]).T).max() < 0.025


def test_a_one_hertz_recording_has_gaps_only_where_poses_are_missing(tmp_path) -> None:
    boat = load_vehicle_class("boat")
    rec = make_recording(boat, "corner", rate=1.0, seed=2, gaps=((10.0, 3.0),))
    loaded = load_recording(write_recording(rec, tmp_path / "b"))
    assert loaded.max_gap == pytest.approx(2.5 * np.median(np.diff(rec.t)))
    assert [(g.start, g.length) for g in loaded.gaps] == [(10.0, pytest.approx(3.0))]


def test_the_class_is_detected_printed_and_overridable(turtlebot, tmp_path, capsys) -> None:
    base = ["v_shape", "--leader-bag", str(turtlebot), "--leader-topic", "/odom"]
    over = run_cli.leader_recording(run_cli.parse_args(base + ["--t-end", "20"]))
    err = capsys.readouterr().err
    assert (f"formation-run: leader bag {turtlebot}, topic /odom: class diff_drive (20.0 s at "
            in err and "(detected; --vehicle-class overrides)" in err and "warning" not in err)
    assert over["leader"]["recording"]["extrapolate"] == DD.max_extrapolation
    # the whole recording: the gap is bridged with a warning
    run_cli.leader_recording(run_cli.parse_args(base))
    assert "formation-run: warning: leader bag" in capsys.readouterr().err
    # overridden: by name (and told that the motion exceeds that class), by file
    over = run_cli.leader_recording(run_cli.parse_args(base + ["--vehicle-class", "car"]))
    err = capsys.readouterr().err
    assert "class car (--vehicle-class)" in err and "exceeds class car: " in err
    assert "turns in place" in err.split("exceeds class car: ")[1]
    assert over["leader"]["recording"]["extrapolate"] == load_vehicle_class("car").max_extrapolation
    mine = tmp_path / "mine.yaml"
    mine.write_text((CLASS_DIR / "diff_drive.yaml").read_text().replace("name: diff_drive",
                                                                       "name: mine"))
    run_cli.leader_recording(run_cli.parse_args(base + ["--vehicle-class", str(mine)]))
    err = capsys.readouterr().err
    assert "class mine (--vehicle-class)" in err and "exceeds" not in err
    with pytest.raises(VehicleClassError, match="unknown vehicle class 'bus'"):
        run_cli.leader_recording(run_cli.parse_args(base + ["--vehicle-class", "bus"]))
    # --strict refuses before anything is printed about the class
    with pytest.raises(RecordingError, match="gap of 1.764 s"):
        run_cli.leader_recording(run_cli.parse_args(base + ["--strict"]))
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("argv", [["v_shape", "--strict"], ["v_shape", "--vehicle-class", "car"],
                                  [], ["v_shape", "--leader-bag", "b", "--leader-max-gap", "0"]])
def test_recording_options_are_checked(argv, capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        run_cli.parse_args(argv)
    assert stop.value.code == 2 and "formation-run: error:" in capsys.readouterr().err


def test_scenario_recording_fields_are_checked(turtlebot) -> None:
    sc = load_scenario("v_shape")
    for key, value, problem in (("strict", "yes", "expected true or false"),
                                ("extrapolate", -1.0, "must be >= 0"),
                                ("max_gap", 0.0, "must be > 0")):
        sc["leader"]["recording"] = {"bag": str(turtlebot), key: value}
        with pytest.raises(ScenarioError, match=f"field 'leader.recording.{key}': {problem}"):
            build_setup(sc)


def test_formation_run_without_a_scenario_names_the_class(turtlebot) -> None:
    from dds_util import private_env
    res = subprocess.run([str(Path(sys.executable).parent / "formation-run"), "--leader-bag",
                          str(turtlebot), "--t-end", "20"], capture_output=True, text=True,
                         timeout=120, env=private_env())
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert "class diff_drive" in res.stderr
    assert ("formation-run: no scenario given: the leader recording is of class diff_drive, "
            "but no scenario is chosen from a vehicle class yet") in res.stderr


def test_formation_run_over_dds_bridges_a_gap_with_the_detected_class(tmp_path) -> None:
    """One lockstep DDS run behind a 30 m/s figure-eight missing 0.75 s of poses: the class
    (the nearest, car) and the gap are reported, the nodes replay the bridged leader (the
    car's dead-reckoning limit), and the run equals the offline one."""
    from test_recorded_leader import PERIOD_NS, T0_NS, figure_eight, write_bag

    from formation_ctrl.bag import pose_from_msg
    from sim_world.offline import run_offline

    from dds_util import formation_run, read_bag
    kept = np.r_[0:20, 35:60]                      # no poses for 0.75 s after t = 0.95 s
    bag = write_bag(tmp_path / "eight", "odom", figure_eight(60)[kept],
                    T0_NS + PERIOD_NS * kept, topic="/odom")
    res = formation_run("v_shape", "--leader-bag", str(bag), "--t-end", "2", "--bag-dir",
                        str(tmp_path), "--name", "r", "--no-markers")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "class car, the nearest; no class holds this motion: speed" in res.stderr
    assert ("gap of 0.800 s without a pose after t = 0.950 s (the limit is 0.5 s): bridged: "
            "the leader dead-reckoned") in res.stderr
    car = load_vehicle_class("car")
    logged = load_scenario(tmp_path / "r" / "logs" / "scenario.yaml")
    assert logged["leader"]["recording"]["extrapolate"] == car.max_extrapolation
    sc = load_scenario("v_shape")
    setup = build_setup(sc, None, recording_overrides(sc, bag, "/odom", t_end=2.0,
                                                      extrapolate=car.max_extrapolation))
    offline = run_offline(setup)
    topics = read_bag(tmp_path / "r", [f"/{v}/pose" for v in setup.world_vehicles])
    for i, vehicle in enumerate(setup.world_vehicles):
        dds = np.array([pose_from_msg(m) for _, m in topics[f"/{vehicle}/pose"]])
        assert np.max(np.abs(dds - offline["poses"][:setup.n_steps, i])) <= 1e-9, vehicle

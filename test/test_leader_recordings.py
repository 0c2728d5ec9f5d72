"""Synthetic leader recordings (sim_world.leader_recordings, scripts/make_leader_recording.py):
the motion of every regime is feasible for its class and shows the regime's signature, the pose
stream has the asked-for noise, jitter, gaps and rate, the bags are real rosbag2 bags the
recorded-leader reader reads, and the recording's class is detected from it."""

from __future__ import annotations

import math
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from formation_ctrl.bag import read_bag
from formation_ctrl.vehicle_class import load_vehicle_class
from sim_world.leader_recordings import (
    REGIMES,
    STEP,
    RecordingSpecError,
    make_recording,
    regime_motion,
    write_recording,
    yaw_cap,
)
from sim_world.recorded_leader import load_recording
from sim_world.recording_motion import detect_class, motion_stats

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("diff_drive", "car", "boat")
CASES = [(c, r) for c in CLASSES for r in REGIMES
         if REGIMES[r].unavailable(load_vehicle_class(c)) is None]


def _stretches(mask: np.ndarray, step: float) -> list[tuple[int, int, float]]:
    """(start, stop, duration s) of the runs of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [(a, b, (b - a) * step) for a, b in zip(edges[::2], edges[1::2])]


def test_every_class_has_the_regimes_it_can_drive() -> None:
    names = {c: {r for cc, r in CASES if cc == c} for c in CLASSES}
    assert names["diff_drive"] == set(REGIMES)
    assert names["car"] == set(REGIMES) - {"turn_in_place"}
    assert names["boat"] == set(REGIMES) - {"turn_in_place", "reverse"}
    with pytest.raises(RecordingSpecError, match="class car cannot turn in place"):
        regime_motion(load_vehicle_class("car"), "turn_in_place")
    with pytest.raises(RecordingSpecError, match="unknown regime 'spin'"):
        regime_motion(load_vehicle_class("car"), "spin")


@pytest.mark.parametrize("name, regime", CASES)
def test_motion_is_feasible_for_the_class(name, regime) -> None:
    cls = load_vehicle_class(name)
    m = regime_motion(cls, regime)
    h, eps = m.t[1] - m.t[0], 1e-9
    assert np.all(m.u <= cls.max_speed + eps) and np.all(m.u >= -cls.max_reverse_speed - eps)
    du = np.diff(m.u) / h
    growing = np.abs(m.u[1:]) > np.abs(m.u[:-1])
    assert np.all(np.abs(du[growing]) <= cls.max_acceleration + 1e-6)
    assert np.all(np.abs(du[~growing]) <= cls.max_deceleration + 1e-6)
    assert np.all(np.abs(m.r) <= cls.max_yaw_rate_at(m.u) + eps)
    assert np.all(np.abs(np.diff(m.r) / h) <= cls.max_yaw_acceleration + 1e-6)
    assert np.all(np.abs(m.u * m.r) <= cls.max_lateral_acceleration + 1e-9)
    turning = np.abs(m.r) > 1e-9
    if cls.min_turn_radius > 0:                 # car, boat: never tighter than the radius
        assert np.all(np.abs(m.u[turning] / m.r[turning]) >= cls.min_turn_radius - 1e-6)
    if not cls.turns_in_place:
        assert not np.any(turning & (m.u == 0))
    # the pose is the integral of the motion (exact arcs: a chord (r h)^2 / 24 shorter)
    step = np.hypot(*np.diff(m.pose[:, :2], axis=0).T) / h
    np.testing.assert_allclose(step, np.abs(0.5 * (m.u[1:] + m.u[:-1])), rtol=1e-6, atol=1e-9)
    # and the scalar yaw envelope of the integrator is the class's
    u = np.linspace(-cls.max_reverse_speed, cls.max_speed, 101)
    np.testing.assert_allclose([yaw_cap(cls)(x) for x in u], cls.max_yaw_rate_at(u), rtol=1e-12)


def test_regime_signatures() -> None:
    dd = load_vehicle_class("diff_drive")
    h = STEP
    # stand still: 20 s at zero speed and yaw rate, the pose unchanged to the last bit
    m = regime_motion(dd, "stand_still")
    a, b, dur = max(_stretches((m.u == 0) & (m.r == 0), h), key=lambda s: s[2])
    assert dur >= 20.0 and np.ptp(m.pose[a:b], axis=0).max() == 0.0
    # turn in place: +180 deg then -90 deg with no translation at all
    m = regime_motion(dd, "turn_in_place")
    spin = (m.u == 0) & (np.abs(m.r) > 0)
    (a1, b1, _), (a2, b2, _) = _stretches(spin, h)
    assert np.ptp(m.pose[a1 - 1:b2 + 1, :2], axis=0).max() == 0.0
    assert m.pose[b1, 2] - m.pose[a1 - 1, 2] == pytest.approx(math.pi, abs=2e-3)
    assert m.pose[b2, 2] - m.pose[a2 - 1, 2] == pytest.approx(-math.pi / 2, abs=2e-3)
    assert np.abs(m.r).max() == pytest.approx(dd.max_yaw_rate)
    # creep: 8 s at each of 0.02, 0.035, 0.05 m/s
    m = regime_motion(dd, "creep")
    for speed in (0.02, 0.035, 0.05):
        assert max(d for *_, d in _stretches(np.isclose(m.u, speed), h)) >= 8.0
    # corner: at top speed all along, two 90 deg corners at the yaw rate the class has there
    car = load_vehicle_class("car")
    m = regime_motion(car, "corner")
    assert np.all(m.u == car.max_speed)
    assert np.abs(m.r).max() == pytest.approx(car.max_yaw_rate_at(car.max_speed))
    assert m.pose[:, 2].max() == pytest.approx(math.pi / 2, abs=2e-3)
    assert m.pose[-1, 2] == pytest.approx(0.0, abs=2e-3)
    # reverse: backs up at its reverse speed for 6 s
    m = regime_motion(dd, "reverse")
    assert max(d for *_, d in _stretches(m.u == -dd.max_reverse_speed, h)) >= 6.0
    # stop and go: four stops of 2 s, four runs at 80 % of top speed
    m = regime_motion(car, "stop_and_go")
    assert sum(d >= 2.0 for *_, d in _stretches(m.u == 0, h)) == 4
    assert len(_stretches(np.isclose(m.u, 0.8 * car.max_speed), h)) == 4
    # start from rest: 3 s still, then away
    m = regime_motion(car, "start_from_rest")
    assert _stretches(m.u == 0, h)[0][:1] == (0,) and _stretches(m.u == 0, h)[0][2] >= 3.0
    # drive: several regimes in one recording
    m = regime_motion(dd, "drive")
    assert max(d for *_, d in _stretches(m.u == 0, h)) >= 8.0                 # long stand
    assert np.any((m.u == 0) & (np.abs(m.r) == dd.max_yaw_rate))              # in place
    assert np.any(m.u == -dd.max_reverse_speed) and np.any(m.u == dd.max_speed)
    assert np.any(np.isclose(m.u, 0.035))                                       # creep


def test_noise_jitter_and_determinism() -> None:
    dd = load_vehicle_class("diff_drive")
    rec = make_recording(dd, "drive", rate=50.0, seed=4)
    err = rec.pose - rec.true_pose
    assert len(rec.t) > 2900
    np.testing.assert_allclose(err[:, :2].std(axis=0), 0.02, rtol=0.06)
    assert err[:, 2].std() == pytest.approx(0.01, rel=0.06)
    assert np.abs(err.mean(axis=0)).max() < 0.002
    period = np.diff(rec.t)
    assert period.min() >= 0.8 / 50 - 1e-12 and period.max() <= 1.2 / 50 + 1e-12
    assert np.median(period) == pytest.approx(0.02, rel=0.02)
    again = make_recording(dd, "drive", rate=50.0, seed=4)
    np.testing.assert_array_equal(again.pose, rec.pose)
    np.testing.assert_array_equal(again.t, rec.t)
    other = make_recording(dd, "drive", rate=50.0, seed=5)
    assert not np.array_equal(other.pose, rec.pose)
    quiet = make_recording(dd, "drive", rate=50.0, noise=(0.0, 0.0), jitter=0.0)
    np.testing.assert_array_equal(quiet.pose, quiet.true_pose)
    np.testing.assert_allclose(np.diff(quiet.t), 0.02, atol=1e-12)


@pytest.mark.parametrize("rate", [1.0, 10.0, 50.0])
def test_rates_and_gaps(rate) -> None:
    boat = load_vehicle_class("boat")
    rec = make_recording(boat, "drive", rate=rate, gaps=((20.0, 1.0), (50.0, 3.0)))
    period = np.diff(rec.t)
    gaps = np.flatnonzero(period > 1.5 / rate)
    if rate > 1.0:
        assert rec.t[gaps].tolist() == [20.0, 50.0]
        assert period[gaps] == pytest.approx([1.0, 3.0], abs=1e-12)
    else:       # at 1 Hz a 1 s "gap" is one period
        assert rec.t[gaps].tolist() == [50.0] and period[gaps] == pytest.approx([3.0])
    assert np.median(period) == pytest.approx(1.0 / rate, rel=0.03)
    assert np.all(period > 0)
    with pytest.raises(RecordingSpecError, match="must lie inside the recording"):
        make_recording(boat, "drive", rate=rate, gaps=((500.0, 2.0),))
    with pytest.raises(RecordingSpecError, match="jitter"):
        make_recording(boat, "drive", rate=rate, jitter=0.6)


@pytest.mark.parametrize("message", ["odom", "pose"])
def test_bags_are_rosbag2_and_the_recorded_leader_reader_reads_them(tmp_path, message) -> None:
    dd = load_vehicle_class("diff_drive")
    rec = make_recording(dd, "turn_in_place", rate=30.0, seed=2, gaps=((6.0, 1.76),))
    bag = write_recording(rec, tmp_path / "bag", message)
    assert (bag / "metadata.yaml").is_file() and (bag / "bag.mcap").is_file()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    topic = "/odom" if message == "odom" else "/pose"
    loaded = load_recording(bag)                      # the bag's only pose topic
    assert loaded.topic == topic and loaded.stamp0_ns == rec.stamps_ns[0]
    assert loaded.frame == ("odom" if message == "odom" else "map")
    if message == "odom":
        assert loaded.msgtype == "nav_msgs/msg/Odometry" and loaded.child_frame == "base_footprint"
    np.testing.assert_array_equal(loaded.t_ns, rec.stamps_ns - rec.stamps_ns[0])
    np.testing.assert_allclose(loaded.pose[:, :2], rec.pose[:, :2], atol=1e-12)
    np.testing.assert_allclose(loaded.pose[:, 2], rec.pose[:, 2], atol=1e-9)
    assert [(g.start, round(g.length, 9)) for g in loaded.gaps] == [(6.0, 1.76)]
    info = yaml.safe_load(read_bag(bag).topics["/recording/info"].decode(0).data)
    assert info["vehicle_class"] == "diff_drive" and info["regime"] == "turn_in_place"
    assert info["gaps"] == [{"start_s": 6.0, "length_s": 1.76}] and info["seed"] == 2
    with pytest.raises(RecordingSpecError, match="already exists"):
        write_recording(rec, bag, message)


@pytest.mark.parametrize("name", CLASSES)
def test_the_class_of_a_recording_is_detected(name) -> None:
    cls = load_vehicle_class(name)
    for regime in ("drive", "corner"):
        rec = make_recording(cls, regime, seed=1)
        match = detect_class(motion_stats(rec.t, rec.pose))
        assert match.fits and match.cls.name == name, match.describe()


def test_the_script(tmp_path, capsys) -> None:
    script = ROOT / "scripts" / "make_leader_recording.py"
    res = subprocess.run([sys.executable, str(script), "--help"], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0 and "turn_in_place" in res.stdout and "--gap" in res.stdout
    main = runpy.run_path(str(script))["main"]
    assert main(["car", "all", "-o", str(tmp_path / "car"), "--rate", "5",
                 "--duration", "8"]) == 0
    assert "turn_in_place: skipped: class car cannot turn in place" in capsys.readouterr().out
    made = sorted(p.name for p in (tmp_path / "car").iterdir())
    assert made == sorted(set(REGIMES) - {"turn_in_place"})
    assert load_recording(tmp_path / "car" / "corner", "/odom").duration <= 8.0
    for args, message in ((["boat", "reverse"], "class boat does not reverse"),
                          (["bus", "drive"], "unknown vehicle class 'bus'"),
                          (["car", "drive", "--rate", "0"], "rate 0.0 Hz outside")):
        assert main(args + ["-o", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("make_leader_recording.py: ") and message in err, err
        assert len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as stop:                  # argparse: exit 2 with usage
        main(["car", "drive", "-o", str(tmp_path / "y"), "--gap", "x"])
    assert stop.value.code == 2 and "is not START:LENGTH" in capsys.readouterr().err

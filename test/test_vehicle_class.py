"""Vehicle classes (formation_ctrl.vehicle_class): the shipped classes carry the values of the
real vehicles they describe, class files are checked like scenarios (file:line: field), and
the derived figures (envelope, slot demands / headroom, gain scaling, extrapolation limit)
follow from the class analytically."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl.vehicle_class import (
    CLASS_DIR,
    FIELDS,
    VehicleClassError,
    class_names,
    class_summary,
    gain_scaling,
    load_vehicle_class,
    parse_vehicle_class,
    path_slot_demand,
    rigid_slot_demand,
    rigid_slot_max_yaw_rate,
    slot_speed,
)


def test_the_shipped_classes_have_the_real_vehicles_values() -> None:
    assert class_names() == ["boat", "car", "diff_drive"]
    dd, car, boat = (load_vehicle_class(n) for n in ("diff_drive", "car", "boat"))
    # TurtleBot class behind nav2: 0.5 m/s, 1 rad/s, backs up at 0.05 m/s, turns in place,
    # 0.3 m footprint, odometry at 20-50 Hz
    assert (dd.max_speed, dd.max_yaw_rate, dd.max_reverse_speed) == (0.5, 1.0, 0.05)
    assert dd.turns_in_place and dd.min_turn_radius == 0 and 2 * dd.footprint_radius == 0.3
    assert dd.pose_rate == (20.0, 50.0)
    # road car: 0-15 m/s, ~5 m radius, stops, 10 Hz
    assert car.max_speed == 15.0 and car.min_speed == 0 and car.min_turn_radius == 5.0
    assert car.stands_still and not car.turns_in_place and car.pose_rate == (10.0, 10.0)
    # boat: 0.5-3 m/s, no turning at standstill, 1-5 Hz GNSS
    assert (boat.min_speed, boat.max_speed) == (0.5, 3.0) and not boat.turns_in_place
    assert boat.max_yaw_rate_at(0.0) == 0.0 and boat.pose_rate == (1.0, 5.0)
    for c in (dd, car, boat):
        assert (c.pose_noise_position, c.pose_noise_yaw) == (0.02, 0.01)


@pytest.mark.parametrize("name", ["diff_drive", "car", "boat"])
def test_every_value_of_a_shipped_class_says_where_it_comes_from(name) -> None:
    for line in (CLASS_DIR / f"{name}.yaml").read_text().splitlines():
        key = line.split(":")[0]
        if key in FIELDS:
            assert "#" in line and len(line.split("#", 1)[1].strip()) > 10, line


def test_a_users_own_file_is_found_by_path_and_a_name_by_name(tmp_path) -> None:
    mine = tmp_path / "my_robot.yaml"
    mine.write_text((CLASS_DIR / "diff_drive.yaml").read_text()
                    .replace("name: diff_drive", "name: my_robot")
                    .replace("max_speed: 0.5 ", "max_speed: 1.2 "))
    cls = load_vehicle_class(mine)
    assert cls.name == "my_robot" and cls.max_speed == 1.2 and cls.source == str(mine)
    assert load_vehicle_class(str(mine)) is cls                     # cached per file state
    assert load_vehicle_class("car").name == "car"
    with pytest.raises(VehicleClassError, match="unknown vehicle class 'cars'; did you mean "
                                                "'car'\\? known: boat, car, diff_drive"):
        load_vehicle_class("cars")
    with pytest.raises(VehicleClassError, match="no such vehicle class file"):
        load_vehicle_class(tmp_path / "none.yaml")


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    text = (CLASS_DIR / "car.yaml").read_text()
    assert old in text
    path = tmp_path / "edited.yaml"
    path.write_text(text.replace(old, new))
    return path


def _line_of(path: Path, key: str) -> int:
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1)
                if line.startswith(f"{key}:"))


@pytest.mark.parametrize("old, new, field, problem", [
    ("max_speed: 15.0", "max_speed: 500.0", "max_speed",
     "500.0 is outside the allowed range [0.01, 100.0] (top forward speed (m/s))"),
    ("max_deceleration: 4.0", "max_deceleration: -4.0", "max_deceleration",
     "-4.0 is outside the allowed range [0.01, 20.0]"),
    ("max_yaw_rate: 0.8", "max_yaw_rate: fast", "max_yaw_rate", "expected float, got str"),
    ("max_yaw_rate: 0.8", "max_yaw_rate: .nan", "max_yaw_rate", "nan is not a finite number"),
    ("pose_rate: [10.0, 10.0]", "pose_rate: [10.0]", "pose_rate", "expected 2 values, got 1"),
    ("pose_rate: [10.0, 10.0]", "pose_rate: [10.0, 5.0]", "pose_rate", "10.0 > 5.0"),
    ("turns_in_place: false", "turns_in_place: no way", "turns_in_place",
     "expected true or false"),
    ("turns_in_place: false", "turns_in_place: true", "turns_in_place",
     "has min_turn_radius 0, not 5.0"),
    ("max_reverse_speed: 2.0", "max_reverse_speed: 20.0", "max_reverse_speed",
     "20.0 exceeds max_speed 15.0"),
    ("max_speed: 15.0", "max_sped: 15.0", "max_sped", "unknown field; did you mean 'max_speed'?"),
    ("name: car", "name: 'my car'", "name", "expected class name"),
])
def test_bad_class_files_name_file_line_and_field(tmp_path, old, new, field, problem) -> None:
    path = _edited(tmp_path, old, new)
    with pytest.raises(VehicleClassError) as err:
        load_vehicle_class(path)
    text = str(err.value)
    line = _line_of(path, field.split(".")[0])
    assert text.startswith(f"{path}:{line}: field '{field}': ") and problem in text, text


def test_missing_fields_and_non_mappings_are_refused(tmp_path) -> None:
    text = "\n".join(line for line in (CLASS_DIR / "boat.yaml").read_text().splitlines()
                     if not line.startswith("min_speed:"))
    with pytest.raises(VehicleClassError, match=r"<t>: field 'min_speed': missing \(lowest speed"):
        parse_vehicle_class(text, "<t>")
    with pytest.raises(VehicleClassError, match="a vehicle class is a YAML mapping"):
        parse_vehicle_class("- 1\n- 2\n", "<t>")
    with pytest.raises(VehicleClassError, match=r"<t>:2: not valid YAML"):
        parse_vehicle_class("name: x\n  bad: [\n", "<t>")


def test_yaw_envelope_is_the_tightest_of_rate_radius_lateral_and_steerage() -> None:
    dd, car, boat = (load_vehicle_class(n) for n in ("diff_drive", "car", "boat"))
    assert dd.max_yaw_rate_at(0.0) == 1.0                          # in place
    assert dd.max_yaw_rate_at(0.5) == pytest.approx(0.3 / 0.5)     # lateral acceleration
    assert car.max_yaw_rate_at(0.0) == 0.0
    assert car.max_yaw_rate_at(2.0) == pytest.approx(2.0 / 5.0)    # radius
    assert car.max_yaw_rate_at(4.5) == pytest.approx(0.8)          # yaw-rate limit
    assert car.max_yaw_rate_at(-2.0) == pytest.approx(0.4)         # reversing: radius too
    assert car.max_yaw_rate_at(10.0) == pytest.approx(0.4)         # 4 m/s^2 / 10 m/s
    assert boat.max_yaw_rate_at(0.25) == pytest.approx(0.25 / 8.0 * 0.5)   # no steerage way
    np.testing.assert_allclose(car.max_yaw_rate_at(np.array([2.0, 10.0])), [0.4, 0.4])


def test_slot_speed_behind_a_robot_turning_in_place() -> None:
    # 1 m behind a robot turning in place at 1 rad/s the slot moves at 1 m/s
    assert slot_speed(0.0, 1.0, -1.0, 0.0) == pytest.approx(1.0)
    # beside a car driving straight the slot moves at the car's speed
    assert slot_speed(10.0, 0.0, -14.9, 4.9) == pytest.approx(10.0)
    # on the outside of a turn (y > 0 left of a right turn r < 0) faster: (u - r y, r x)
    assert slot_speed(1.0, -0.5, -2.0, 1.0) == pytest.approx(math.hypot(1.5, 1.0))


@pytest.mark.parametrize("name", ["diff_drive", "car", "boat"])
def test_followers_get_headroom_over_the_outer_path_slot(name) -> None:
    """The outer slot of the class's default V, held on the leader's path, needs |u| + |y| r;
    the followers' limit covers it with at least 10 % to catch up."""
    cls = load_vehicle_class(name)
    x, y = cls.v_slots()[1]                     # f2: rear left (body frame: x forward, y left)
    assert (x, y) == pytest.approx((-cls.spacing - cls.diagonal_spacing / math.sqrt(2),
                                    cls.diagonal_spacing / math.sqrt(2)))
    path = path_slot_demand(cls, y)
    u = np.linspace(0.0, cls.max_speed, 2001)
    assert path.speed == pytest.approx(np.max(u + abs(y) * cls.max_yaw_rate_at(u)), rel=1e-3)
    assert cls.follower_max_speed() >= 1.1 * path.speed


def test_rigid_slots_cannot_hold_behind_a_turning_diff_drive() -> None:
    """The documented limit: a rigid V slot behind a robot turning at 1 rad/s sweeps faster
    than any follower of the class can drive; at top speed it holds only up to 0.40 of the
    0.6 rad/s the leader may turn there."""
    dd = load_vehicle_class("diff_drive")
    x, y = dd.v_slots()[1]
    rigid = rigid_slot_demand(dd, x, y)
    assert rigid.speed > 1.8 * dd.follower_max_speed()
    assert slot_speed(0.0, 1.0, x, y) == pytest.approx(math.hypot(x, y))    # turning in place
    r = rigid_slot_max_yaw_rate(dd, x, y, dd.max_speed)
    # (a left turn r > 0: the outside is the right, y < 0)
    assert slot_speed(dd.max_speed, r, x, -abs(y)) == pytest.approx(dd.follower_max_speed())
    assert 0.35 < r < 0.45 < dd.max_yaw_rate_at(dd.max_speed)
    assert rigid_slot_max_yaw_rate(dd, x, y, 2 * dd.follower_max_speed()) == 0.0


def test_gain_scaling_rule() -> None:
    car = load_vehicle_class("car")
    seeds_car = dataclasses.replace(car, max_speed=30.0, max_yaw_acceleration=100.0,
                                    pose_rate=(100.0, 100.0))
    ref = gain_scaling(seeds_car, spacing=10.0)           # the seeds' design: unchanged gains
    assert ref.limited_by == "spacing/speed" and ref.time_constant == pytest.approx(1 / 3)
    assert ref.gain(2.0) == pytest.approx(2.0) and ref.time(0.5) == pytest.approx(0.5)
    dd = gain_scaling(load_vehicle_class("diff_drive"))   # 1 m at 0.5 m/s: tau = 2 s
    assert dd.limited_by == "spacing/speed" and dd.time_constant == pytest.approx(2.0)
    assert dd.gain(3.0) == pytest.approx(0.5) and dd.speed(30.0) == pytest.approx(0.5)
    slow_gnss = dataclasses.replace(seeds_car, pose_rate=(1.0, 1.0))   # bandwidth < f / 10
    assert gain_scaling(slow_gnss, 10.0).limited_by == "pose rate"
    assert gain_scaling(slow_gnss, 10.0).time_constant == pytest.approx(10 / (2 * math.pi))
    boat = gain_scaling(load_vehicle_class("boat"))       # 3 x 0.15 / 0.1 = 4.5 s
    assert boat.limited_by == "yaw lag" and boat.time_constant == pytest.approx(4.5)
    assert boat.heading_time_constant == pytest.approx(4.5)
    with pytest.raises(ValueError, match="spacing must be a positive"):
        gain_scaling(car, spacing=0.0)


def test_extrapolation_limit_keeps_dead_reckoning_within_a_footprint() -> None:
    for name in class_names():
        cls = load_vehicle_class(name)
        t = cls.max_extrapolation
        a = max(cls.max_acceleration, cls.max_deceleration)
        assert 0.5 * a * t * t == pytest.approx(cls.footprint_radius)
    assert load_vehicle_class("diff_drive").max_extrapolation == pytest.approx(0.346, abs=1e-3)


def test_summary_states_the_headroom_figures() -> None:
    s = class_summary(load_vehicle_class("car"))
    assert s["follower_max_speed"] == pytest.approx(19.5)
    assert s["path"].speed == pytest.approx(16.32, abs=0.01)
    # a rigid outer slot of a car V in a town corner needs more than 1 g of lateral
    # acceleration: rigid car Vs cannot hold through corners
    assert s["rigid"].lateral_acceleration > 9.81
    assert re.fullmatch(r"\w+", s["limited_by"].replace(" ", "_").replace("/", "_"))

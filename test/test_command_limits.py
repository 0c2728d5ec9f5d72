"""Commands a real vehicle can execute: the follower runtime's command limiter (the vehicle
class's speed, reverse, acceleration, braking and yaw-rate limits), the safe stop at the class's
braking deceleration, and the health monitor tripping a runaway before it got far, so that a
tripped follower stops within its class's braking distance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ctrl.geometry import unicycle_arc
from formation_ctrl.pose import from_planar
from formation_ctrl.runtime import FollowerRuntime, RuntimeConfig
from formation_ctrl.runtime.health import HealthLimits
from formation_ctrl.runtime.limits import CommandLimiter, CommandLimits
from formation_ctrl.schemes.contract import ControllerBase, Scheme
from formation_ctrl.vehicle_class import follower_health, load_vehicle_class

DT = 0.02
DD = load_vehicle_class("diff_drive")
LIMITS = CommandLimits.from_class(DD)


def twist(u: float, r: float = 0.0) -> np.ndarray:
    return np.array([u, 0.0, 0.0, 0.0, 0.0, r])


def test_limits_of_a_class_are_the_followers_headroom() -> None:
    h = DD.follower_headroom
    assert LIMITS == CommandLimits(h * 0.5, h * 0.05, 2.5, 2.5, h * 1.0)
    assert LIMITS.braking_distance(LIMITS.max_speed) == pytest.approx(
        LIMITS.max_speed ** 2 / 5.0)
    assert CommandLimits.from_params({"vehicle_class": ""}) is None
    assert CommandLimits.from_params({"vehicle_class": "diff_drive"}) == LIMITS


def test_a_step_to_60_m_s_becomes_a_ramp_to_the_class_speed() -> None:
    lim = CommandLimiter(LIMITS, DT)
    speeds = [lim.limit("twist", twist(60.0, 9.0))[0] for _ in range(30)]
    # from rest at 2.5 m/s^2: 0.05 m/s per 20 ms step, up to 0.925 m/s
    np.testing.assert_allclose(speeds[:18], 0.05 * np.arange(1, 19))
    assert speeds[-1] == pytest.approx(LIMITS.max_speed)
    assert np.max(np.diff([0.0] + speeds)) <= 2.5 * DT + 1e-12
    assert lim.limit("twist", twist(60.0, 9.0))[5] == LIMITS.max_yaw_rate
    assert lim.limit("twist", twist(60.0, -9.0))[5] == -LIMITS.max_yaw_rate


def test_braking_and_reversing_are_rate_limited_and_bounded() -> None:
    lim = CommandLimiter(LIMITS, DT)
    lim.sent(twist(0.9))
    u = [lim.limit("twist", twist(-5.0))[0] for _ in range(60)]
    # brakes at 2.5 m/s^2 through zero, then reverses no faster than the class's reverse speed
    assert np.all(np.abs(np.diff([0.9] + u)) <= 2.5 * DT + 1e-12)
    assert min(u) == pytest.approx(-LIMITS.max_reverse_speed)
    # a class without reverse never commands a negative speed
    boat = CommandLimiter(CommandLimits.from_class(load_vehicle_class("boat")), DT)
    assert all(boat.limit("twist", twist(-3.0))[0] == 0.0 for _ in range(10))


def test_drive_commands_keep_the_acceleration_and_unlimited_rows_pass_through() -> None:
    car = CommandLimiter(CommandLimits.from_class(load_vehicle_class("car")), DT, rows=2)
    out = car.limit("drive", np.array([[9.0, 0.3, 0, 0, 0, 0], [-9.0, -0.3, 0, 0, 0, 0]]))
    np.testing.assert_array_equal(out[:, :2], [[2.5, 0.3], [-4.0, -0.3]])
    free = CommandLimiter(CommandLimits(), DT)
    cmd = np.array([37.0, 0.1, 0.0, 0.0, 0.0, -4.0])
    np.testing.assert_array_equal(free.limit("twist", cmd), cmd)


class _Runaway(ControllerBase):
    """A broken controller: full speed ahead, away from a slot behind it; its status reports
    the true distance to the slot."""

    def __init__(self, slot: np.ndarray) -> None:
        self.slot, self.error = slot, math.nan

    def step(self, t, reference_poses, own_pose, **inputs):
        self.error = float(np.hypot(*(own_pose[:2] - self.slot)))
        return twist(100.0)

    def status(self):
        return {"position_error": self.error}

    def update_params(self, changed):
        pass


def _drive_runaway(cls_name: str, leader_speed: float, seconds: float):
    """A follower of class ``cls_name`` at its slot 1 spacing behind a leader driving at
    ``leader_speed`` (m/s) runs away ahead of it under a broken controller, limited and watched
    by its class bounds; returns (speeds, trip index, positions)."""
    cls = load_vehicle_class(cls_name)
    slot0 = np.array([-cls.spacing, 0.0])
    health = HealthLimits(**{k[7:]: v for k, v in follower_health(
        cls, slot0[None]).items()})
    scheme = Scheme("runaway", "broken", "distance_bearing", [],
                    lambda p: _Runaway(slot0))
    config = RuntimeConfig(name="f1", dt=DT, health=health, limits=CommandLimits.from_class(cls))
    rt = FollowerRuntime(scheme, {}, config)
    state, speeds, where, trip = np.array([[-cls.spacing, 0.0, math.pi]]), [], [], None
    why = ""
    for k in range(int(seconds / DT)):
        leader_x = leader_speed * k * DT
        rt.controller.slot = np.array([leader_x - cls.spacing, 0.0])
        ns = k * round(DT * 1e9)
        rt.on_reference("leader", ns, "map", from_planar(np.array([leader_x, 0.0, 0.0])))
        rt.on_own_pose(ns, "map", from_planar(state[0]), ns)
        out = rt.step(ns)
        if out.fault and trip is None:
            trip, why = k, out.fault
        speeds.append(out.command[0])
        where.append(state[0, :2].copy())
        state = unicycle_arc(state, np.array([out.command[0]]), np.array([out.command[5]]), DT)
    return np.array(speeds), trip, why, np.array(where), cls


@pytest.mark.parametrize("cls_name, leader_speed, reason", [
    ("diff_drive", 0.0, "position error"),       # slow runaway: beyond 3 spacings
    ("car", 15.0, "error growing at"),           # away from a car at top speed: the growth
])
def test_a_tripped_runaway_stops_within_its_class_braking_distance(cls_name, leader_speed,
                                                                   reason) -> None:
    speeds, trip, why, where, cls = _drive_runaway(cls_name, leader_speed, 12.0)
    limits = CommandLimits.from_class(cls)
    assert trip is not None and reason in why, why
    assert np.max(speeds) <= limits.max_speed + 1e-12
    assert np.max(np.abs(np.diff(speeds))) <= max(cls.max_acceleration,
                                                  cls.max_deceleration) * DT + 1e-12
    # braking at the class's deceleration to a stop (before any recovery)
    stop = trip + int(math.ceil(speeds[trip - 1] / (cls.max_deceleration * DT) - 1e-9))
    ramp = np.diff(speeds[trip - 1:stop])
    np.testing.assert_allclose(ramp[:-1], -cls.max_deceleration * DT, atol=1e-9)
    assert -cls.max_deceleration * DT - 1e-12 <= ramp[-1] < 0
    assert speeds[stop - 1] == 0.0
    travelled = np.hypot(*(where[stop] - where[trip]))
    assert travelled <= limits.braking_distance(speeds[trip - 1]) + speeds[trip - 1] * DT
    # the trip came before the follower was far off: within the class's runaway bound
    health = follower_health(cls, np.array([[-cls.spacing, 0.0]]))
    slot = np.array([leader_speed * trip * DT - cls.spacing, 0.0])
    assert np.hypot(*(where[trip] - slot)) <= health["health.max_position_error"] + 0.1


def test_the_growth_check_trips_on_the_reason_it_names() -> None:
    from formation_ctrl.runtime.health import HealthMonitor
    mon = HealthMonitor(HealthLimits(max_error_growth=1.0, growth_window=1.0), 0.1)
    reasons = [mon.check(0.1 * k, np.zeros((1, 6)), {"position_error": [0.5 + 1.2 * 0.1 * k]})
               for k in range(15)]
    first = next(i for i, r in enumerate(reasons) if r[0])
    assert first == 10 and "growing at 1.2 m/s over 1 s" in reasons[first][0]
    # a follower losing ground no faster than its slot moves is healthy
    mon = HealthMonitor(HealthLimits(max_error_growth=1.0, growth_window=1.0), 0.1)
    assert not any(mon.check(0.1 * k, np.zeros((1, 6)), {"position_error": [0.09 * k]})[0]
                   for k in range(40))

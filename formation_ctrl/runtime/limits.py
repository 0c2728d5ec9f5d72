"""What a follower's vehicle can execute: the one command limiter of the follower runtime
(ROS-free).

Every command a follower sends passes :class:`CommandLimiter` (in
:meth:`formation_ctrl.runtime.follower.FollowerRuntime.finish_step`, for every scheme, and in
the offline simulator's batched path, row by row the same numbers):

* ``twist``: the surge speed is kept in ``[-max_reverse_speed, max_speed]`` and changes by at
  most ``max_acceleration * dt`` per step when its magnitude grows, ``max_deceleration * dt``
  when it shrinks (towards zero, or through it: braking first); the yaw rate in
  ``[-max_yaw_rate, max_yaw_rate]``; the sway and the other axes are passed through.
* ``drive`` (a car's [a_x, delta]): the drive acceleration in ``[-max_deceleration,
  max_acceleration]``; the steering angle is the car model's own business.
* ``wrench``: passed through (forces, no kinematic limit applies).

The limits are a vehicle class's follower limits (:meth:`CommandLimits.from_class`): the
class's ``follower_headroom`` times its forward and reverse speed and its yaw rate, and its
acceleration and braking. The first command is limited from rest (a follower that starts
moving sees its speed ramp up; its measured speed is unknown before its first step).

:func:`class_runtime_params` is the one route from a class to a follower's runtime
parameters, for the simulated formations of a class (``sim_world.class_scenarios``) and for a
follower on a robot (``formation_ctrl.cli.robot_launch``) alike.

Decision: the limiter does not resync the controller. A limited command is a saturation like
the controllers' own clamps; their internal states (the NN's heading filter integrates the
yaw-rate command it returned) are kept consistent by giving the controllers the class's speed
and yaw-rate limits themselves (the scheme's world builder does), so only the acceleration
limit acts here, and it changes no controller state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation_ctrl.params import ParamSpec
from formation_ctrl.runtime.health import HealthLimits
from formation_ctrl.vehicle_class import (
    VehicleClass,
    VehicleClassError,
    follower_health,
    gain_scaling,
    load_vehicle_class,
)

SATURATION_TIME = HealthLimits().saturation_time    # s, the seeds' car's
MIN_STALE_TIMEOUT = 0.3     # s: the runtime's default, kept for fast pose streams
STALE_PERIODS = 2.5         # periods of the slowest pose rate before a reference is stale

PARAMETERS: list[ParamSpec] = [
    ParamSpec("vehicle_class", "", "vehicle class of this follower: a shipped name (diff_drive, "
              "car, boat) or a class YAML file; its follower limits bound every command and its "
              "braking deceleration is the safe stop's ('' = no class: the scheme's own limits, "
              "brake_deceleration)"),
]


@dataclass(frozen=True)
class CommandLimits:
    """Speed (m/s), acceleration / braking (m/s^2) and yaw-rate (rad/s) limits of the commands
    (``inf``: none)."""

    max_speed: float = math.inf
    max_reverse_speed: float = math.inf
    max_acceleration: float = math.inf
    max_deceleration: float = math.inf
    max_yaw_rate: float = math.inf

    @classmethod
    def from_class(cls, vehicle: VehicleClass) -> "CommandLimits":
        """A follower's limits in vehicle class ``vehicle``: headroom times the class's speeds
        and yaw rate, its acceleration and braking."""
        h = vehicle.follower_headroom
        return cls(vehicle.follower_max_speed(), h * vehicle.max_reverse_speed,
                   vehicle.max_acceleration, vehicle.max_deceleration,
                   vehicle.follower_max_yaw_rate())

    @classmethod
    def from_params(cls, params: dict) -> "CommandLimits | None":
        """The limits of the ``vehicle_class`` parameter (None when it is '').

        Raises:
            VehicleClassError: no such class, or an invalid class file.
        """
        name = str(params.get("vehicle_class", "") or "")
        return cls.from_class(load_vehicle_class(name)) if name else None

    def braking_distance(self, speed: float) -> float:
        """Distance (m) to stop from ``speed`` (m/s) at ``max_deceleration``."""
        return speed * speed / (2.0 * self.max_deceleration)


class CommandLimiter:
    """Limits the commands of ``rows`` followers stepped together (see the module docstring).

    The acceleration limit is relative to the previous command of each row
    (:meth:`limit` returns and remembers it; :meth:`sent` tells it of a command sent by
    something else, the safe stop).
    """

    def __init__(self, limits: CommandLimits, dt: float, rows: int = 1) -> None:
        self.limits, self.dt = limits, float(dt)
        self.last = np.zeros((rows, 6))

    def limit(self, kind: str, commands: np.ndarray) -> np.ndarray:
        """The executable commands ``(rows, 6)`` (or ``(6,)`` for one row) of ``commands``."""
        cmd = np.array(commands, dtype=float)
        one = cmd.ndim == 1
        cmd = cmd.reshape(self.last.shape)
        lim, dt = self.limits, self.dt
        if kind == "twist":
            u = np.clip(cmd[:, 0], -lim.max_reverse_speed, lim.max_speed)
            u0 = self.last[:, 0]
            du = u - u0
            speeding_up = (du * u0 > 0) | (u0 == 0)
            up, down = lim.max_acceleration * dt, lim.max_deceleration * dt
            step = np.where(speeding_up, up, down)
            with np.errstate(invalid="ignore"):       # inf - inf where nothing is limited
                cmd[:, 0] = np.where(np.abs(du) > step, u0 + np.sign(du) * step, u)
            cmd[:, 5] = np.clip(cmd[:, 5], -lim.max_yaw_rate, lim.max_yaw_rate)
        elif kind == "drive":
            cmd[:, 0] = np.clip(cmd[:, 0], -lim.max_deceleration, lim.max_acceleration)
        self.last = cmd.copy()
        return cmd[0] if one else cmd

    def sent(self, commands: np.ndarray) -> None:
        """The commands actually sent (the safe stop's), the base of the next step's limit."""
        self.last = np.array(commands, dtype=float).reshape(self.last.shape)


def class_reference(cls: VehicleClass) -> str:
    """How the ``vehicle_class`` parameter names ``cls``: the shipped name, or the file it was
    read from."""
    try:
        shipped = load_vehicle_class(cls.name)
    except VehicleClassError:
        shipped = None
    return cls.name if shipped == cls else cls.source


def class_runtime_params(cls: VehicleClass, slots: np.ndarray) -> dict:
    """The follower runtime's parameters of a follower of class ``cls`` at body-frame slots
    ``slots`` ``(n, 2)`` [x, y] (m) of its leader:

    * ``vehicle_class``: the command limits and the safe stop (braking at the class's
      deceleration, resuming at its acceleration; :class:`CommandLimits`);
    * the class's health bounds (:func:`formation_ctrl.vehicle_class.follower_health`) and the
      saturation time scaled by the class's time constant like the gains (a slot that moves
      faster than the follower, behind a robot turning in place, keeps it saturated that long);
    * ``stale_timeout``: ``STALE_PERIODS`` periods of the class's slowest pose rate, at least
      ``MIN_STALE_TIMEOUT`` (a 1 Hz GNSS: 2.5 s); ``max_prediction``: the class's
      dead-reckoning limit (:attr:`VehicleClass.max_extrapolation`, s).
    """
    slots = np.asarray(slots, dtype=float).reshape(-1, 2)
    scale = gain_scaling(cls, float(np.min(np.hypot(slots[:, 0], slots[:, 1]))))
    return {"vehicle_class": class_reference(cls), **follower_health(cls, slots),
            "health.saturation_time": scale.time(SATURATION_TIME),
            "stale_timeout": max(MIN_STALE_TIMEOUT, STALE_PERIODS / cls.pose_rate[0]),
            "max_prediction": cls.max_extrapolation}

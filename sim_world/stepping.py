"""One world step, shared by the DDS world node and the offline simulator (ROS-free).

Step k of a run is: sample the world (:meth:`WorldStepper.sample`: poses, true twists, the
reference poses and, with a range sensor, each follower's detections, in this order, so the
sensor's random draws are the same everywhere), hand the sample to the followers (over DDS or
directly), then :meth:`WorldStepper.advance` with the commands they answered.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_ctrl.runtime.watchdog import ReferenceWatchdog
from formation_ctrl.stamps import dt_to_ns
from sim_world.pose_faults import apply_faults, parse_faults
from sim_world.setup import Setup


@dataclass
class WorldSample:
    """What the world shows at step k (arrays per :mod:`formation_ctrl.pose`, map frame)."""

    k: int
    stamp_ns: int                      # k * round(dt * 1e9): the header stamp of the step
    t: float                           # scenario time (s)
    poses: np.ndarray                  # (n_vehicles, 7) of setup.world_vehicles
    twists: np.ndarray                 # (n_vehicles, 6) true body twists
    references: np.ndarray             # (n_ref, 7) reference poses as published (world or source)
    neighbors: list[np.ndarray] | None  # per follower (m, 3) body-frame detections, or None
    measured: np.ndarray | None = None  # (n_vehicles, 7) poses as published (the scenario's
    #   ``faults`` applied, sim_world.pose_faults); None: the true poses

    @property
    def published(self) -> np.ndarray:
        """The poses the world publishes on ``/<v>/pose`` (``measured``, else the truth)."""
        return self.poses if self.measured is None else self.measured


class WorldStepper:
    """A setup's world and its step arithmetic: :meth:`sample` then :meth:`advance`, per step.

    Args:
        setup: the run.
        sensing: read the range sensor each step (the followers need neighbours); None: when
            the world has one (``Setup.sensing``: the world node publishes what it sees).
    """

    def __init__(self, setup: Setup, sensing: bool | None = False) -> None:
        self.setup = setup
        self.world: Any = setup.make_world()
        self.sensing = setup.sensing if sensing is None else sensing
        self.dt_ns = dt_to_ns(setup.dt)
        names = list(setup.world_vehicles)
        self.follower_rows = [names.index(n) for n in setup.follower_names]
        self.source = setup.reference_source
        self.reference_rows = ([names.index(n) for n in setup.reference_names]
                               if self.source is None else [])
        self.faults = parse_faults(setup.scenario.get("faults"), names)

    def sample(self, k: int) -> WorldSample:
        """The world at step k (call once per step, before :meth:`advance`)."""
        t = self.setup.time(k)
        poses, twists = self.world.poses(), self.world.twists()
        measured = apply_faults(self.faults, t, self.setup.world_vehicles, poses)
        refs = (measured[self.reference_rows] if self.source is None
                else np.asarray(self.source.poses(t), dtype=float))
        seen = self.world.neighbors() if self.sensing else None
        return WorldSample(k, k * self.dt_ns, t, poses, twists, refs, seen,
                           None if measured is poses else measured)

    def advance(self, commands: np.ndarray) -> None:
        """Integrate one step holding ``commands`` ``(n_followers, 6)``."""
        self.world.step(commands)


# the component of each command kind that turns the vehicle (formation_ctrl.commands packing):
# twist yaw rate wz, drive road-wheel steering angle, wrench yaw moment N
TURN_INDEX = {"twist": 5, "drive": 1, "wrench": 5}


class CommandTimeout:
    """What a vehicle does while no new command reaches it (its own failsafe, ROS-free).

    The last command is held for ``hold`` s (a late or lost command of a loaded host costs
    nothing); then the vehicle stops turning and keeps its speed (a turn held blind at the
    controller's full rate swings it across the formation: with the turn held for 0.5 s, five
    0.5 s pauses of every follower brought two vehicles 0.24 m apart offline, straightened 6.8 m,
    as without pauses); after ``lost_after`` s it is lost and brakes to rest
    (:meth:`ReferenceWatchdog.braking`, ``decel`` m/s^2), until a command arrives again.

    Args:
        kind: the command kind (:mod:`formation_ctrl.commands`).
        dt: the world step (s).
    """

    def __init__(self, kind: str, dt: float, hold: float = 0.1, lost_after: float = 0.75,
                 decel: float = 3.0) -> None:
        self.kind, self.dt = kind, dt
        self.hold_steps = round(hold / dt)
        self.lost_steps = max(1, round(lost_after / dt))
        self.brake = ReferenceWatchdog(brake_decel=decel)

    def applied(self, command: np.ndarray, silent_steps: int) -> np.ndarray:
        """The command the vehicle executes over this step, given the newest command received
        ``(6,)`` and the steps since it arrived (0: it is this step's)."""
        if silent_steps >= self.lost_steps:
            return self.brake.braking(self.kind, self.dt)
        out = np.array(command, dtype=float)
        if silent_steps > self.hold_steps:
            out[TURN_INDEX[self.kind]] = 0.0
        self.brake.last = out
        return out

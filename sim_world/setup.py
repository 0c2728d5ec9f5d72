"""The one interface every formation scheme implements, so one offline simulator, one world
node, one follower node and one evaluation serve all of them.

A scheme turns a scenario (a validated YAML mapping) into a :class:`Setup`. The setup builds
the ROS-free :class:`World` (integrates every simulated vehicle) and one :class:`Controller` per
follower. The offline simulator and the DDS runtime call exactly these objects, in the same order
(poses of step k -> every controller -> world.step), so a lockstep DDS run equals an offline run.

Array conventions are those of :mod:`formation_ctrl.pose`: poses ``(7,)`` in ``map``, twists
``(6,)`` in the body frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np


class Controller(Protocol):
    """One follower's formation controller (ROS-free, explicit state)."""

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray) -> np.ndarray:
        """Command for step time t (s, scenario time).

        Args:
            t: scenario time of the poses (s).
            reference_poses: ``(n_ref, 7)`` poses of the references (leader, or vl1 and vl2), map.
            own_pose: ``(7,)`` pose of this follower, map.

        Returns:
            ``(6,)`` body-frame twist command, held by the world over [t, t + dt].
        """

    def status(self) -> dict[str, Any]:
        """Fields of ``msg_defs/FollowerStatus`` for the last step (plain Python/numpy values)."""


class ReferenceSource(Protocol):
    """Motion of the reference points that are not world vehicles (the virtual leaders)."""

    def poses(self, t: float) -> np.ndarray:
        """``(n_ref, 7)`` poses at scenario time t (s)."""


class World(Protocol):
    """Integrates every simulated vehicle of a scenario (leader and followers)."""

    t: float  # current scenario time (s)

    def poses(self) -> np.ndarray:
        """``(n_vehicles, 7)`` poses of ``Setup.world_vehicles``, map frame."""

    def twists(self) -> np.ndarray:
        """``(n_vehicles, 6)`` ground-truth body twists (for odometry and evaluation only)."""

    def step(self, commands: np.ndarray) -> None:
        """Advance by ``Setup.dt`` holding ``commands`` ``(n_followers, 6)`` (body twists)."""


@dataclass
class Setup:
    """Everything a run of one scenario needs, independent of how it is executed."""

    scenario: dict[str, Any]             # the validated scenario mapping (recorded in every bag)
    dt: float                            # control/world step (s)
    t_start: float                       # scenario time of step 0 (s); may be negative (pre-init)
    n_steps: int                         # number of world steps
    world_vehicles: list[str]            # vehicles the world integrates and publishes, in order
    follower_names: list[str]            # subset of world_vehicles that run a controller
    reference_names: list[str]           # poses each follower subscribes to besides its own
    make_world: Callable[[], World]
    make_controller: Callable[[str], Controller]
    controller_params: Callable[[str], dict[str, Any]]  # flat ROS parameters of one follower
    reference_source: ReferenceSource | None = None     # None: references are world vehicles
    command_kind: str = "twist"                          # formation_ctrl.commands.COMMAND_KINDS
    extra: dict[str, Any] = field(default_factory=dict)  # scheme-specific data (e.g. truth)

    def time(self, k: int) -> float:
        """Scenario time of step k (s)."""
        return self.t_start + k * self.dt

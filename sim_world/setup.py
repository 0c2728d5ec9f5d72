"""What a scheme's world builder returns for a scenario: a :class:`Setup`, so one offline
simulator, one world node, one follower node and one evaluation serve every scheme.

The setup builds the ROS-free :class:`World` (integrates every simulated vehicle) and one
controller per follower (the scheme's :class:`formation_ctrl.schemes.contract.Controller`). The
offline simulator and the DDS runtime call exactly these objects, in the same order (poses of
step k -> every controller -> world.step), so a lockstep DDS run equals an offline run.

Array conventions are those of :mod:`formation_ctrl.pose`: poses ``(7,)`` in ``map``, twists
``(6,)`` in the body frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from formation_ctrl.runtime.health import HealthLimits
from formation_ctrl.runtime.limits import CommandLimits
from formation_ctrl.schemes.contract import Controller, Scheme


class ReferenceSource(Protocol):
    """Motion of the reference points that are not world vehicles (the virtual leaders)."""

    def poses(self, t: float) -> np.ndarray:
        """``(n_ref, 7)`` poses at scenario time t (s)."""


class LeaderTrajectory(Protocol):
    """A leader's motion precomputed on the step grid (replayed by the world, see
    :mod:`sim_world.leader_model` and :mod:`sim_world.recorded_leader`)."""

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(state (3,) [x, y, psi], nu (3,) [u, v, r])`` at scenario time t (s)."""


class World(Protocol):
    """Integrates every simulated vehicle of a scenario (leader and followers); with a range
    sensor (``Setup.sensing``) it also offers ``neighbors() -> [(m_i, 3)]`` per follower."""

    t: float  # current scenario time (s)

    def poses(self) -> np.ndarray:
        """``(n_vehicles, 7)`` poses of ``Setup.world_vehicles``, map frame."""

    def twists(self) -> np.ndarray:
        """``(n_vehicles, 6)`` ground-truth body twists (for odometry and evaluation only)."""

    def step(self, commands: np.ndarray) -> None:
        """Advance by ``Setup.dt`` holding ``commands`` ``(n_followers, 6)`` (body twists)."""


@dataclass
class Setup:
    """Everything a run of one scenario needs, independent of how it is executed.

    The fields are what generic code reads (offline, world node, re-run, Monte-Carlo, the
    commands); ``extra`` holds what only the scheme's own world side reads.
    """

    scenario: dict[str, Any]             # the validated scenario mapping (recorded in every bag)
    scheme: Scheme                       # the followers' scheme (vehicle side)
    dt: float                            # control/world step (s)
    t_start: float                       # scenario time of step 0 (s); may be negative (pre-init)
    n_steps: int                         # number of world steps
    world_vehicles: list[str]            # vehicles the world integrates and publishes, in order
    follower_names: list[str]            # subset of world_vehicles that run a controller
    reference_names: list[str]           # poses each follower subscribes to besides its own
    make_world: Callable[[], World]
    make_controller: Callable[[str], Controller]
    controller_params: Callable[[str], dict[str, Any]]  # flat ROS parameters of one follower
    preset: str | None = None            # the controller preset the run uses (None: the scheme has none)
    reference_source: ReferenceSource | None = None     # None: references are world vehicles
    leader_trajectory: LeaderTrajectory | None = None   # a leader the world replays (else None)
    command_kind: str = "twist"                          # formation_ctrl.commands.COMMAND_KINDS
    sensing: bool = False               # the world has a range sensor (World.neighbors())
    extra: dict[str, Any] = field(default_factory=dict)  # scheme-private data (its world side)
    # ROS parameters of every follower's runtime besides its controller's: ``vehicle_class``
    # (its command limits and safe stop) and ``health.*`` bounds (the class's, see
    # formation_ctrl.vehicle_class.follower_health); {} = the runtime's defaults
    runtime_params: dict[str, Any] = field(default_factory=dict)

    @property
    def spec_kind(self) -> str:
        """The FormationSpec kind of the followers' specifications (the scheme's)."""
        return self.scheme.spec_kind

    def runtime_settings(self) -> dict[str, Any]:
        """The :class:`~formation_ctrl.runtime.RuntimeConfig` fields of
        :attr:`runtime_params` (``limits``, ``health``), as a follower node derives them from
        the same parameters."""
        return {"limits": CommandLimits.from_params(self.runtime_params),
                "health": HealthLimits.from_params(self.runtime_params)}

    def time(self, k: int) -> float:
        """Scenario time of step k (s)."""
        return self.t_start + k * self.dt

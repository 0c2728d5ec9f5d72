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

from formation_ctrl.stamps import dt_to_ns
from sim_world.setup import Setup


@dataclass
class WorldSample:
    """What the world shows at step k (arrays per :mod:`formation_ctrl.pose`, map frame)."""

    k: int
    stamp_ns: int                      # k * round(dt * 1e9): the header stamp of the step
    t: float                           # scenario time (s)
    poses: np.ndarray                  # (n_vehicles, 7) of setup.world_vehicles
    twists: np.ndarray                 # (n_vehicles, 6) true body twists
    references: np.ndarray             # (n_ref, 7) reference poses (world vehicles or source)
    neighbors: list[np.ndarray] | None  # per follower (m, 3) body-frame detections, or None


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

    def sample(self, k: int) -> WorldSample:
        """The world at step k (call once per step, before :meth:`advance`)."""
        t = self.setup.time(k)
        poses, twists = self.world.poses(), self.world.twists()
        refs = (poses[self.reference_rows] if self.source is None
                else np.asarray(self.source.poses(t), dtype=float))
        seen = self.world.neighbors() if self.sensing else None
        return WorldSample(k, k * self.dt_ns, t, poses, twists, refs, seen)

    def advance(self, commands: np.ndarray) -> None:
        """Integrate one step holding ``commands`` ``(n_followers, 6)``."""
        self.world.step(commands)

"""What a scheme declares it can run in ``formation-bench``: :class:`BenchDeclaration`.

A scheme's world side (:class:`sim_world.world_side.WorldSide`) carries it in its ``bench``
field. A *task* is a formation problem a suite's case names (``v_shape``, ``line``,
``hexagon``...); the scheme runs it with one of its own scenarios (its controller, vehicles and
gains for that problem) and one column per preset. A world side that declares nothing runs each
of its shipped scenarios as a task of the same name, undisturbed and with its default preset
(:func:`declaration_of`), so a scheme from another package appears in the suites' ``own``
section without any declaration at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

DISTURBANCES = ("none", "pose_noise", "delay", "link", "leader_lost", "follower_restart",
                "slot_change", "late_join")
"""Disturbance kinds of a case (see :mod:`sim_world.bench.cases`)."""


@dataclass(frozen=True)
class BenchTask:
    """A scheme's way of running one task: its scenario (shipped name or path) and presets
    (one column each; None: the scenario's default)."""

    scenario: str
    presets: tuple[str | None, ...] = (None,)


@dataclass(frozen=True)
class BenchDeclaration:
    """The tasks a scheme runs, the disturbances it takes and whether its world replays a
    recorded leader (``leader.recording``: the world leader of
    :func:`sim_world.recorded_leader.world_leader`)."""

    tasks: Mapping[str, BenchTask]
    disturbances: frozenset[str] = frozenset(DISTURBANCES)
    recorded_leader: bool = False

    def refusal(self, task: str, disturbance: str, recorded: bool) -> str | None:
        """Why this scheme does not run a case (None: it does)."""
        if task not in self.tasks:
            return f"no scenario for task {task!r}"
        if disturbance not in self.disturbances:
            return f"disturbance {disturbance!r} not declared"
        if recorded and not self.recorded_leader:
            return "its world cannot replay a recorded leader"
        return None


def declaration_of(declared: BenchDeclaration | None, scenario_dir: Path | None
                   ) -> BenchDeclaration:
    """The declaration of a world side: its own, or each shipped scenario as a task of its name
    (undisturbed, default preset)."""
    if declared is not None:
        return declared
    names = sorted(p.stem for p in scenario_dir.glob("*.yaml")) if scenario_dir else []
    return BenchDeclaration({n: BenchTask(n) for n in names}, frozenset({"none"}))

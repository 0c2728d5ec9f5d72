"""The one contract every formation scheme fulfils (ROS-free).

A scheme is one folder ``formation_ctrl/schemes/<name>/`` (or a module of another installed
package, found through the ``formation_ctrl.schemes`` entry-point group) whose ``__init__``
exposes ``SCHEME``, a :class:`Scheme`. It declares everything the rest of the project needs to
know about it, so nothing else names a scheme:

* vehicle side (what a follower runs): the parameters, the single and batched controller
  factories, which inputs a follower needs besides its own and the reference poses
  (:class:`InputNeeds`), the kind of formation specification it reports;
* simulator side, by dotted name so that the vehicle side never imports the simulator: the world
  builder (scenario mapping -> :class:`sim_world.scheme.Setup`) and the Monte-Carlo hooks.

Array conventions are those of :mod:`formation_ctrl.pose`: poses ``(7,)`` in ``map``, twists
``(6,)`` in the body frame.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from formation_ctrl.params import ParamSpec

# FormationSpec.kind of msg_defs (the kind of specification a follower reports in its status)
SPEC_KINDS = ("distance_bearing", "virtual_leader", "body_offset")


@dataclass(frozen=True)
class InputNeeds:
    """Inputs a follower needs besides its own pose and the reference poses.

    ``neighbors``: ``(m, 3)`` body-frame positions of the vehicles its own range sensor sees
    (``/<f>/neighbors``), for a collision-avoidance filter. ``leader_twist``: the first
    reference's true body twist ``(6,)`` (``/<leader>/odom``), for comparison baselines only.
    """

    neighbors: bool = False
    leader_twist: bool = False

    def keywords(self) -> tuple[str, ...]:
        """Names of the extra keyword arguments of ``Controller.step``."""
        return tuple(k for k in ("neighbors", "leader_twist") if getattr(self, k))


class Controller(Protocol):
    """One follower's formation controller (explicit state, no ROS)."""

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             **inputs: Any) -> np.ndarray:
        """Command ``(6,)`` (body twist, or the scheme's command layout) for scenario time t (s)
        from ``reference_poses (n_ref, 7)`` and ``own_pose (7,)`` (map); ``inputs`` are the
        keywords of :meth:`InputNeeds.keywords`."""

    def status(self) -> dict[str, Any]:
        """Fields of ``msg_defs/FollowerStatus`` for the last step."""

    def update_params(self, changed: Mapping[str, Any]) -> None:
        """Apply a runtime parameter change (raises ParameterError, state unchanged)."""

    # Optional: ``resync() -> None``: the vehicle did not execute the last command as returned
    # (the runtime braked or rate-limited it); a controller with states that assume its
    # commands act replans from the measured state at its next step. ``step``'s ``t`` may also
    # jump by more than one step (real time: missed steps, a pause): a controller integrating
    # per call must use the elapsed time (see the NN controller). :func:`resync` calls it.


def resync(controller: Any, index: int | None = None) -> None:
    """``controller.resync()`` (``resync(index)`` for row ``index`` of a batch) where the
    controller has it (the optional method of :class:`Controller`); nothing otherwise."""
    method = getattr(controller, "resync", None)
    if method is not None:
        method() if index is None else method(index)


class BatchController(Protocol):
    """Several followers of one scheme stepped together (same numbers as one each)."""

    def step(self, t: float, reference_poses: np.ndarray, own_poses: np.ndarray,
             **inputs: Any) -> np.ndarray:
        """Commands ``(n, 6)`` from ``own_poses (n, 7)``; per-follower inputs are lists."""

    def statuses(self) -> list[dict[str, Any]]:
        """One status dict per follower, for the last step."""

    def status_arrays(self) -> dict[str, np.ndarray]:
        """Numeric status fields as ``status.<field>`` arrays ``(n, ...)``."""


def load_object(dotted: str) -> Any:
    """The object named ``"package.module:attribute"`` (imported on use)."""
    module, _, attr = dotted.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class Scheme:
    """What one formation scheme declares (see the module docstring)."""

    name: str
    summary: str                                          # one line, for --help and listings
    spec_kind: str                                        # one of SPEC_KINDS
    parameters: Sequence[ParamSpec]
    controller_from_params: Callable[[Mapping[str, Any]], Controller]
    world: str                                            # "module:build_setup" (simulator side)
    batch_from_params: Callable[[Sequence[Mapping[str, Any]]], BatchController] | None = None
    needs: Callable[[Mapping[str, Any]], InputNeeds] = lambda params: InputNeeds()
    monte_carlo: str | None = None                        # "module:HOOKS" (simulator side)
    scenario_dir: Path | None = None                      # scenarios shipped with the scheme
    scenario_sections: tuple[str, ...] | None = None      # top-level scenario keys it reads
    #   (besides name, scheme, description, dt, t_start, t_end, thresholds); None: not declared,
    #   unknown keys are then not refused

    def __post_init__(self) -> None:
        if self.spec_kind not in SPEC_KINDS:
            raise ValueError(f"scheme {self.name!r}: spec_kind {self.spec_kind!r} is not one "
                             f"of {', '.join(SPEC_KINDS)}")

    @property
    def spec_kind_index(self) -> int:
        """``FormationSpec.kind`` value of this scheme's specification."""
        return SPEC_KINDS.index(self.spec_kind)

    def build_setup(self, scenario: dict[str, Any], preset: str | None = None) -> Any:
        """The run :class:`~sim_world.scheme.Setup` of a validated scenario mapping."""
        return load_object(self.world)(scenario, preset)

    def monte_carlo_hooks(self) -> Any | None:
        """The scheme's Monte-Carlo hooks (see :mod:`sim_world.monte_carlo`), or None."""
        return load_object(self.monte_carlo) if self.monte_carlo else None


def scheme_folder(package: str, name: str, summary: str, spec_kind: str,
                  **declared: Any) -> Scheme:
    """The :class:`Scheme` of a folder laid out by the convention of this package:
    ``controller.py`` defines ``PARAMETERS``, ``controller_from_params`` and optionally
    ``batch_from_params``; ``world.py`` defines ``build_setup``; an optional ``monte_carlo.py``
    defines ``HOOKS``; an optional ``scenarios/`` folder holds its scenarios. ``declared`` gives
    (or overrides) any other field: ``needs``, ``scenario_sections``, ...

    Args:
        package: the folder's package name (``__name__`` in its ``__init__``).
    """
    controller = importlib.import_module(f"{package}.controller")
    folder = Path(sys.modules[package].__file__).parent
    fields: dict[str, Any] = {
        "parameters": controller.PARAMETERS,
        "controller_from_params": controller.controller_from_params,
        "batch_from_params": getattr(controller, "batch_from_params", None),
        "world": f"{package}.world:build_setup",
        "monte_carlo": (f"{package}.monte_carlo:HOOKS"
                        if importlib.util.find_spec(f"{package}.monte_carlo") else None),
        "scenario_dir": folder / "scenarios" if (folder / "scenarios").is_dir() else None}
    return Scheme(name=name, summary=summary, spec_kind=spec_kind, **{**fields, **declared})

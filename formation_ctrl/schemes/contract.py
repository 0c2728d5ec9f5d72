"""The one contract every formation scheme fulfils (vehicle side, ROS-free).

A scheme is one folder ``formation_ctrl/schemes/<name>/`` (or a module of another installed
package, found through the ``formation_ctrl.schemes`` entry-point group) whose ``__init__``
exposes ``SCHEME``, a :class:`Scheme`: everything a follower needs of it, and the only place the
rest of the project learns about it.

* :class:`Controller`: one follower's controller; :class:`BatchController`: several followers
  of one scheme stepped together (same numbers). Both protocols are the whole interface: the
  optional capabilities (a learned state to checkpoint and restore, a parameter update of one
  row of a batch, a resync after a command the vehicle did not execute) are methods of the
  protocol, with the "none" behaviour in :class:`ControllerBase` / :class:`BatchControllerBase`;
  the rest of the project calls them and never asks a controller what it can do.
* :class:`InputNeeds`: the inputs a follower takes besides its own and the reference poses (the
  only route for them).
* :attr:`Scheme.robot_params`: the parameters of one follower on a robot behind a leader of a
  vehicle class (``launch/follower.launch.py``): where its slot goes and the class's follower
  limits; a scheme that does not declare it refuses with a message saying so.
* which parameters may change at run time: each parameter's ``ParamSpec.runtime``, checked by
  :func:`formation_ctrl.params.check_update`.

Array conventions are those of :mod:`formation_ctrl.pose`: poses ``(7,)`` in ``map``, twists
``(6,)`` in the body frame. The simulator's side of a scheme (its world builder, Monte-Carlo
perturbations, scenarios) is the folder of the same name in ``sim_world/schemes/``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from formation_ctrl.params import ParameterError, ParamSpec
from formation_ctrl.slots import kind_value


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
        return tuple(k for k, wanted in (("neighbors", self.neighbors),
                                         ("leader_twist", self.leader_twist)) if wanted)


class Controller(Protocol):
    """One follower's formation controller (explicit state, no ROS)."""

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             **inputs: Any) -> np.ndarray:
        """Command ``(6,)`` (body twist, or the scheme's command layout, see
        :mod:`formation_ctrl.commands`) for scenario time t (s) from ``reference_poses
        (n_ref, 7)`` and ``own_pose (7,)`` (map), held over [t, t + dt]; ``inputs`` are the
        keywords of :meth:`InputNeeds.keywords`."""

    def status(self) -> dict[str, Any]:
        """Fields of ``msg_defs/FollowerStatus`` for the last step."""

    def update_params(self, changed: Mapping[str, Any]) -> None:
        """Apply a runtime parameter change (raises ParameterError, state unchanged)."""

    def learned_state(self) -> dict[str, np.ndarray]:
        """What the controller has learned, for a checkpoint ({}: nothing to keep)."""

    def restore_learned_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Warm start from :meth:`learned_state` of an earlier run (raises ValueError if it
        does not fit)."""

    def resync(self) -> None:
        """The vehicle did not execute the last command as returned (the runtime braked or
        rate-limited it): a controller with states that assume its commands act replans from
        the measured state at its next step. ``step``'s ``t`` may also jump by more than one
        step (real time: missed steps, a pause): a controller integrating per call must use
        the elapsed time (see the NN controller)."""


class ControllerBase:
    """The capabilities of :class:`Controller` a scheme's controller does not have: nothing
    learned (not checkpointed, not restored), no state that assumes its commands act (nothing
    to resync)."""

    def learned_state(self) -> dict[str, np.ndarray]:
        return {}

    def restore_learned_state(self, state: Mapping[str, np.ndarray]) -> None:
        pass

    def resync(self) -> None:
        pass


class ControllerWrapper:
    """A :class:`Controller` that wraps another (``self.inner``) and changes only what it
    overrides (its poses, its parameters at a time, ...): every other method of the protocol
    is the inner controller's."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             **inputs: Any) -> np.ndarray:
        return self.inner.step(t, reference_poses, own_pose, **inputs)

    def status(self) -> dict[str, Any]:
        return self.inner.status()

    def update_params(self, changed: Mapping[str, Any]) -> None:
        self.inner.update_params(changed)

    def learned_state(self) -> dict[str, np.ndarray]:
        return self.inner.learned_state()

    def restore_learned_state(self, state: Mapping[str, np.ndarray]) -> None:
        self.inner.restore_learned_state(state)

    def resync(self) -> None:
        self.inner.resync()


class BatchController(Protocol):
    """Several followers of one scheme stepped together (same numbers as one each)."""

    def step(self, t: float, reference_poses: np.ndarray, own_poses: np.ndarray,
             **inputs: Any) -> np.ndarray:
        """Commands ``(n, 6)`` from ``own_poses (n, 7)``; per-follower inputs are lists."""

    def statuses(self) -> list[dict[str, Any]]:
        """One status dict per follower, for the last step."""

    def status_arrays(self) -> dict[str, np.ndarray]:
        """Numeric status fields as ``status.<field>`` arrays ``(n, ...)``."""

    def update_params(self, changed: Mapping[str, Any], index: int) -> None:
        """Runtime parameter change of follower ``index`` (raises ParameterError, unchanged)."""

    def learned_state(self, index: int) -> dict[str, np.ndarray]:
        """What follower ``index`` has learned ({}: nothing)."""

    def restore_learned_state(self, state: Mapping[str, np.ndarray], index: int) -> None:
        """Warm start of follower ``index``."""

    def resync(self, index: int) -> None:
        """Follower ``index`` did not execute its last command (:meth:`Controller.resync`)."""


class RowUpdateUnsupported(ParameterError):
    """A batch cannot change one follower's parameters in place (its
    :meth:`BatchController.update_params`); the runtime group then rebuilds that follower as a
    controller of its own (:class:`formation_ctrl.runtime.RuntimeGroup`)."""


class BatchControllerBase:
    """The capabilities of :class:`BatchController` a scheme's batch does not have: no
    parameter change of one follower, nothing learned, nothing to resync."""

    def update_params(self, changed: Mapping[str, Any], index: int) -> None:
        raise RowUpdateUnsupported("this scheme's batch cannot change one row's parameters")

    def learned_state(self, index: int) -> dict[str, np.ndarray]:
        return {}

    def restore_learned_state(self, state: Mapping[str, np.ndarray], index: int) -> None:
        pass

    def resync(self, index: int) -> None:
        pass


@dataclass(frozen=True)
class Scheme:
    """What one formation scheme declares (see the module docstring)."""

    name: str
    description: str                                      # one line, for --help and listings
    spec_kind: str                                        # FormationSpec kind (lower case)
    parameters: Sequence[ParamSpec]
    controller_from_params: Callable[[Mapping[str, Any]], Controller]
    batch_from_params: Callable[[Sequence[Mapping[str, Any]]], BatchController] | None = None
    needs: Callable[[Mapping[str, Any]], InputNeeds] = lambda params: InputNeeds()
    # robot_params(vehicle, vehicle_class, offset [x, y] (m, leader frame), slot_kind) -> the
    # scheme's parameters of that follower (formation_ctrl.vehicle_class.VehicleClass)
    robot_params: Callable[[str, Any, Sequence[float], str], dict[str, Any]] = \
        lambda vehicle, vehicle_class, offset, slot_kind: _no_robot_params()

    def __post_init__(self) -> None:
        try:
            kind_value(self.spec_kind)
        except ValueError as err:
            raise ValueError(f"scheme {self.name!r}: {err}") from None

    @property
    def spec_kind_index(self) -> int:
        """``FormationSpec.kind`` value of this scheme's specification."""
        return kind_value(self.spec_kind)


def _no_robot_params() -> dict[str, Any]:
    raise ParameterError("this scheme places no slot from launch arguments; give its "
                         "specification parameters in a parameter file (params_file)")


def check_slot_kind(slot_kind: str, kinds: Sequence[str], scheme: str) -> None:
    """Raise ParameterError unless ``slot_kind`` is one of ``kinds`` (a scheme's robot_params)."""
    if slot_kind not in kinds:
        raise ParameterError(f"slot kind {slot_kind!r}: scheme {scheme} has "
                             f"{', '.join(kinds)} slots")


def scheme_folder(package: str, name: str, description: str, spec_kind: str,
                  **declared: Any) -> Scheme:
    """The :class:`Scheme` of a folder laid out by the convention of this package:
    ``controller.py`` defines ``PARAMETERS``, ``controller_from_params`` and optionally
    ``batch_from_params``. ``declared`` gives (or overrides) any other field (``needs``, ...).

    Args:
        package: the folder's package name (``__name__`` in its ``__init__``).
    """
    controller = importlib.import_module(f"{package}.controller")
    fields: dict[str, Any] = {
        "parameters": controller.PARAMETERS,
        "controller_from_params": controller.controller_from_params,
        "batch_from_params": vars(controller).get("batch_from_params")}
    return Scheme(name=name, description=description, spec_kind=spec_kind,
                  **{**fields, **declared})

"""NN-based adaptive leader–follower formation controller (seed 000 §5.2; spec
NN_ADAPTIVE_LEADER_FOLLOWER §3–§9, §16). ROS-free.

Each follower i tracks ``f = [d, phi_L]`` (distance m, bearing rad: the distance-bearing kind
of :mod:`formation_ctrl.slots`) towards a commanded ``f_c``. The unknown leader term Delta of
``f_dot = B c + Delta`` is estimated by a single-hidden-layer network (N2 hidden sigmoid units,
8 inputs including the constant 1) tuned online with σ- or e-modification; the LOS-frame
velocity command ``c_bar = B^-1 (f_d_dot + k_N e - Delta_hat)`` is inverted to surge speed and
heading [5.6], and the yaw rate comes from filtered differentiation [5.35].

Per step (spec §9, explicit Euler at Ts = ``dt``): measure, build f, e and x̄; Delta_hat, k_N,
c_bar, ū, psi_bar, r̄; limits; update V̂, Ŵ; update f_d; store f, c_bar (unsaturated) as the
delayed inputs; the world holds [ū, 0, r̄] over the step.

Decisions where the spec is silent (control-engineering choices):
  * ``psi_F`` integrates the *clamped* r̄ (it is the commanded vehicle heading); initialised
    with the follower's measured yaw at the first step, so for the kinematic follower psi = psi_F.
  * Pre-initialisation ('continue', §9): while t < 0 f_d is frozen at f of the first step and
    ḟ_d = 0; at the first step with t >= 0 f_d := f(t) and the command filter starts. Weights and
    all other states carry on. A controller whose first step is at t >= 0 (a follower restarted
    mid-run) warms up the same way for ``preinit.time`` from its first step (decision: without
    it a fresh, untrained NN falls behind a 25 m/s leader, spec §14 variant G), and then closes
    in on f_c at no more than REJOIN_SPEED (below).
  * Below ``limits.speed_hold`` (|c̄|) the heading command is held at its last value. With
    ``feedforward.leader`` (preset ``precise``) this is a slot hold: below the hold speed (|c̄|
    or the leader's estimated speed) c̄ has no meaningful direction (errors of a few cm, pose
    noise), so the heading command is the leader's heading and the surge c̄'s component along
    the own heading (zero below half the hold speed): a unicycle behind a standing, creeping
    or in-place turning leader neither turns on the noise nor turns around when a little
    ahead of its slot. The default hold speed (1e-6 m/s) never acts behind the seeds' cars.
  * ``heading_flip`` (divergence alarm, §14) is c̄_1 <= 0 on a step whose slot is not held;
    the zero command of the very first step is not a flip.
  * ``k_N = k1`` for the baselines (true_delta uses law [5.9] with k = k1; no_nn uses Δ̂ = 0).
  * ``true_delta`` needs the leader's true body velocity [u_L, v_L, r_L]: it is passed as the
    extra ``leader_velocity`` / ``leader_twist`` argument. That breaks the measurement
    assumption of §2 and exists *for comparison only*.
  * Every follower controller initialises V̂ from ``nn.seed`` (same seed -> same V̂ for every
    follower, so a batch and single controllers agree); the batch accepts per-row seeds.
  * The adaptation is bounded by projection onto Frobenius balls (``nn.weight_bound_V``,
    ``nn.weight_bound_W``, 100 by default: the shipped presets stay below 13 and 11, so the
    projection never acts in them and their results are unchanged). Without it, absurd but
    allowed gains (G = F = 1e6) drive V_hat to 1e94 and the command to NaN in 5 s.
  * G, F are scalar gains (the spec also allows SPD matrices; scalars keep the ROS
    parameters flat).
  * A step more than one Ts after the previous one (real time: the follower missed steps, was
    paused, or braked for a stale reference; its vehicle drove on meanwhile) first
    re-synchronises the states that assume one Ts per step: psi_F := the measured heading (the
    vehicle turned for the whole gap, psi_F only for one step) and f(t-Ts) is interpolated
    between the last step and now (a hole of n steps would otherwise look to the NN like n
    steps of leader motion in one); the command filter advances over the missed steps. After a
    gap longer than BLIND_GAP (0.1 s: the vehicle drove blind, and stopped turning after its
    0.1 s command hold) the recovery is planned from where the vehicle is: the command filter
    restarts at f (f_d := f, as at a start) and closes in on f_c at no more than REJOIN_SPEED
    (5 m/s, distance and bearing times distance) until it is within that rate, and the weights
    are held for one T_c and until the command is no longer saturated (the formation errors of
    the recovery come from the blind drive, not from the leader; adapting on them wound
    Delta_hat up: offline, five 0.5 s pauses of every follower tripped f2 and f3 on heading
    flips; with the resync and the hold, none). Contiguous steps (lockstep, offline) are
    unchanged.

Preset ``precise`` (``feedforward.leader``): the leader's motion estimated from its stamped
poses is fed forward and the NN learns the residual, the yaw-lag of [5.35] is inverted and the
speed is aimed at the middle of the held step; :mod:`.precise` has the math and the margins.
With ``feedforward.leader`` off every other preset runs exactly the code above.

Arrays carry a leading batch axis B (followers and/or Monte-Carlo runs).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.leader_path import SLOT_KINDS, path_step
from formation_ctrl.params import ParameterError
from formation_ctrl.pose import planar
from formation_ctrl.schemes.contract import BatchControllerBase, ControllerBase, check_slot_kind
from formation_ctrl.schemes.nn_leader_follower.core import (  # noqa: F401 (re-exported)
    BLIND_GAP,
    N_IN,
    REJOIN_SPEED,
    NNAdaptiveBatch,
    _project,
)
from formation_ctrl.schemes.nn_leader_follower.params import (  # noqa: F401 (re-exported)
    PARAM_NAMES,
    PARAMETERS,
    PRESETS,
    class_parameters,
    resolve_params,
)
from formation_ctrl.slots import DISTANCE_BEARING, PATH_OFFSET


def _specs(c: NNAdaptiveBatch) -> dict[str, tuple[int, np.ndarray, np.ndarray]]:
    """The commanded, desired and measured specifications of every row after the last step:
    name -> (kind, ``(B, 2)`` [d (m), phi (rad)], ``(B, 3)`` offset (m)). Rigid slots:
    DISTANCE_BEARING f_c, f_d, f; path slots: PATH_OFFSET, the offsets in the path's axes at
    the slot (:meth:`NNAdaptiveBatch.path_spec_offsets`; d, phi those of the offset)."""
    if c.paths is None:
        zero = np.zeros((c.batch, 3))
        return {"commanded": (DISTANCE_BEARING, c.f_c, zero),
                "desired": (DISTANCE_BEARING, c.f_d, zero),
                "measured": (DISTANCE_BEARING, c.f, zero)}
    out = {}
    for name, o in zip(("commanded", "desired", "measured"), c.path_spec_offsets()):
        polar = np.column_stack([np.hypot(o[:, 0], o[:, 1]), np.arctan2(-o[:, 1], -o[:, 0])])
        out[name] = (PATH_OFFSET, polar, np.column_stack([o, np.zeros(c.batch)]))
    return out


def _spec_dict(reference: str, kind: int, polar: np.ndarray, offset: np.ndarray
               ) -> dict[str, Any]:
    return {"kind": kind, "reference": reference, "distance": float(polar[0]),
            "bearing": float(polar[1]), "elevation": 0.0,
            "offset": [float(v) for v in offset]}


class NNAdaptiveController(ControllerBase):
    """One follower's controller (the :class:`~formation_ctrl.schemes.contract.Controller`
    protocol): a thin wrapper of :class:`NNAdaptiveBatch` with B = 1, so both give identical
    numbers."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.core = NNAdaptiveBatch(params)
        self._cmd = np.zeros(6)

    @property
    def params(self) -> dict[str, Any]:
        return self.core.params

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             leader_twist: np.ndarray | None = None) -> np.ndarray:
        """Body twist ``(6,)`` [u, 0, 0, 0, 0, r] for scenario time t (s).

        Args:
            reference_poses: ``(n_ref, 7)``; row 0 is the leader (map).
            own_pose: ``(7,)`` own pose (map).
            leader_twist: ``(6,)`` true leader body twist, for the ``true_delta`` comparison
                baseline only (a real follower does not measure it).
        """
        xy = planar(np.stack([np.asarray(reference_poses, dtype=float).reshape(-1, 7)[0],
                              np.asarray(own_pose, dtype=float)]))
        nu = None
        if leader_twist is not None:
            tw = np.asarray(leader_twist, dtype=float)
            nu = np.array([[tw[0], tw[1], tw[5]]])
        u, r = self.core.step(t, xy[0:1], xy[1:2], nu)
        cmd = np.zeros(6)
        cmd[0] = u[0]
        cmd[5] = r[0]
        self._cmd = cmd
        return cmd

    def update_params(self, changed: Mapping[str, Any]) -> None:
        """See :meth:`NNAdaptiveBatch.update_params`."""
        self.core.update_params(changed)

    def resync(self) -> None:
        """See :meth:`NNAdaptiveBatch.resync`."""
        self.core.resync()

    def learned_state(self) -> dict[str, np.ndarray]:
        """What the controller has learned (the NN weights), for a checkpoint."""
        return {"V": self.core.V.copy(), "W": self.core.W.copy()}

    def restore_learned_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Warm start from :meth:`learned_state` of an earlier run of the same follower.

        Raises:
            ValueError: the shapes do not match this controller (other parameters).
        """
        V, W = np.asarray(state["V"], float), np.asarray(state["W"], float)
        if V.shape != self.core.V.shape or W.shape != self.core.W.shape:
            raise ValueError(f"checkpoint weights {V.shape}/{W.shape} do not fit this "
                             f"controller {self.core.V.shape}/{self.core.W.shape}")
        if not (np.all(np.isfinite(V)) and np.all(np.isfinite(W))):
            raise ValueError("checkpoint weights are not finite")
        self.core.V[...], self.core.W[...] = V, W

    def status(self) -> dict[str, Any]:
        """FollowerStatus fields of the last step (see msg_defs/msg/FollowerStatus.msg)."""
        return status_row(self.core, 0, self.core.params["vehicle"])


def status_row(c: NNAdaptiveBatch, i: int, vehicle: str) -> dict[str, Any]:
    """FollowerStatus fields of row ``i`` of a batch after its last step."""
    p = c.params
    ref = p["spec.reference"]
    specs = {name: _spec_dict(ref, kind, polar[i], offset[i])
             for name, (kind, polar, offset) in _specs(c).items()}
    return {
        "vehicle": vehicle,
        "controller": "nn_adaptive/" + p["preset"],
        **specs,
        "formation_error": c.e[i].tolist(),
        "position_error": float(c.position_error[i]),
        "leader_term_estimate": c.delta_hat[i].tolist(),
        "leader_term_true": (c.delta_hat[i].tolist() if c.law == "true_delta"
                             else [math.nan, math.nan]),
        "adaptive_gain": float(c.k_n[i]),
        "reference_motion_estimate": (c.precision.motion_row(i) if c.precision is not None
                                      else []),
        "commanded_speed": float(c.u[i]),
        "commanded_heading": float(c.psi_bar[i]),
        "commanded_yaw_rate": float(c.r[i]),
        "speed_saturated": bool(c.u_sat[i]),
        "yaw_rate_saturated": bool(c.r_sat[i]),
        "distance_clamped": bool(c.d_clamped[i]),
        "heading_flip": bool(c.flip[i]),
    }


# The class scenarios' choice (v_shape_diff_drive, v_shape_car): the precise preset with the
# NN's adaptation off (the leader's estimated motion fed forward; the NN winds up behind the
# classes' leaders, which start, stop and turn in place).
ROBOT_PRESET = {"preset": "precise", "nn.F": 0.0, "nn.G": 0.0}


def robot_params(vehicle: str, vehicle_class: Any, offset: Sequence[float],
                 slot_kind: str) -> dict[str, Any]:
    """Parameters of follower ``vehicle`` behind the leader on a robot: the distance-bearing
    specification of the slot ``offset`` [x, y] (m, leader frame; on the leader's travelled
    path for ``slot_kind`` path, points 7 sigma of the class's pose noise apart), the class
    scenarios' preset (:data:`ROBOT_PRESET`) and gains scaled to the class and the slot's
    distance (:func:`class_parameters`, as a simulated formation of the class gets them), the
    control step of its fastest pose rate."""
    check_slot_kind(slot_kind, SLOT_KINDS, "nn_leader_follower")
    x, y = (float(v) for v in offset)
    distance = math.hypot(x, y)
    return {**ROBOT_PRESET, **class_parameters(vehicle_class, distance), "vehicle": vehicle,
            "slot.kind": slot_kind, "slot.path_step": path_step(vehicle_class.pose_noise_position),
            "spec.reference": "leader", "spec.distance": distance,
            "spec.bearing": math.atan2(-y, -x), "limits.speed_min": 0.0,
            "dt": 1.0 / vehicle_class.pose_rate[1]}


def controller_from_params(params: Mapping[str, Any]) -> NNAdaptiveController:
    """Controller from a flat parameter dict (the follower node's ROS parameters)."""
    return NNAdaptiveController(params)


class NNAdaptivePoseBatch(BatchControllerBase):
    """All followers of one leader in one :class:`NNAdaptiveBatch` (a
    :class:`~formation_ctrl.schemes.contract.BatchController`).

    ``step`` takes poses like the per-follower controllers and returns ``(n, 6)`` twists;
    :meth:`status_arrays` gives the numeric status fields as ``(n, ...)`` arrays under the
    flattened names ``status.<field>[.<sub>]`` (the offline simulator's batched path).
    """

    def __init__(self, params_list: Sequence[Mapping[str, Any]]) -> None:
        base = [{k: v for k, v in p.items() if k not in ("vehicle", "spec.distance",
                                                         "spec.bearing")}
                for p in (resolve_params(q) for q in params_list)]
        if any(b != base[0] for b in base[1:]):
            raise ParameterError("batched followers must share all parameters but the spec")
        specs = [[p["spec.distance"], p["spec.bearing"]] for p in params_list]
        self.core = NNAdaptiveBatch(params_list[0], specs=np.array(specs, dtype=float))
        self.vehicles = [str(p.get("vehicle", "")) for p in params_list]

    def statuses(self) -> list[dict[str, Any]]:
        """FollowerStatus fields of every row after the last step."""
        return [status_row(self.core, i, v) for i, v in enumerate(self.vehicles)]

    def resync(self, index: int) -> None:
        """Row ``index`` did not execute its last command (:meth:`NNAdaptiveBatch.resync`)."""
        self.core.resync(index)

    def learned_state(self, index: int) -> dict[str, np.ndarray]:
        """Row ``index``'s NN weights (as :meth:`NNAdaptiveController.learned_state`)."""
        return {"V": self.core.V[index:index + 1].copy(), "W": self.core.W[index:index + 1].copy()}

    def restore_learned_state(self, state: Mapping[str, np.ndarray], index: int) -> None:
        """Row ``index``'s weights from :meth:`learned_state` (ValueError: shapes differ)."""
        V, W = np.asarray(state["V"], float), np.asarray(state["W"], float)
        if V.shape != (1,) + self.core.V.shape[1:] or W.shape != (1,) + self.core.W.shape[1:]:
            raise ValueError(f"weights {V.shape}/{W.shape} do not fit row {index}")
        self.core.V[index], self.core.W[index] = V[0], W[0]

    def step(self, t: float, reference_poses: np.ndarray, own_poses: np.ndarray,
             leader_twist: np.ndarray | None = None) -> np.ndarray:
        """``(n, 6)`` twists for own poses ``(n, 7)``; reference row 0 is the leader."""
        n = self.core.batch
        xy = planar(np.concatenate([np.asarray(reference_poses, float).reshape(-1, 7)[0:1],
                                    np.asarray(own_poses, float).reshape(n, 7)]))
        nu = None
        if leader_twist is not None:
            tw = np.asarray(leader_twist, dtype=float)
            nu = np.tile([tw[0], tw[1], tw[5]], (n, 1))
        u, r = self.core.step(t, np.repeat(xy[0:1], n, axis=0), xy[1:], nu)
        cmd = np.zeros((n, 6))
        cmd[:, 0], cmd[:, 5] = u, r
        return cmd

    def status_arrays(self) -> dict[str, np.ndarray]:
        c = self.core
        n = c.batch
        out: dict[str, np.ndarray] = {}
        for name, (kind, f, offset) in _specs(c).items():
            out[f"status.{name}.kind"] = np.full(n, kind)
            out[f"status.{name}.distance"] = f[:, 0].copy()
            out[f"status.{name}.bearing"] = f[:, 1].copy()
            out[f"status.{name}.elevation"] = np.zeros(n)
            out[f"status.{name}.offset"] = offset.copy()
        true = c.delta_hat.copy() if c.law == "true_delta" else np.full((n, 2), np.nan)
        out.update({
            "status.formation_error": c.e.copy(), "status.position_error": c.position_error,
            "status.leader_term_estimate": c.delta_hat.copy(), "status.leader_term_true": true,
            "status.adaptive_gain": c.k_n.copy(), "status.commanded_speed": c.u.copy(),
            "status.reference_motion_estimate": (c.precision.motion_rows() if c.precision
                                                 is not None else np.zeros((n, 0))),
            "status.commanded_heading": c.psi_bar.copy(), "status.commanded_yaw_rate": c.r.copy(),
            "status.speed_saturated": c.u_sat.copy(), "status.yaw_rate_saturated": c.r_sat.copy(),
            "status.distance_clamped": c.d_clamped.copy(), "status.heading_flip": c.flip.copy(),
        })
        return out


def batch_from_params(params_list: Sequence[Mapping[str, Any]]) -> NNAdaptivePoseBatch:
    """One batched controller for followers that share every parameter but their spec
    (several followers in one process; same numbers as one controller each).

    Raises:
        ParameterError: the followers' parameters differ beyond the spec.
    """
    return NNAdaptivePoseBatch(list(params_list))

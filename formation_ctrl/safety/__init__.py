"""Decentralized collision-avoidance safety filter (control barrier functions), ROS-free.

Modules: :mod:`~formation_ctrl.safety.tracker` (the neighbour tracks),
:mod:`~formation_ctrl.safety.qp` (the constraints and the QP), :mod:`~formation_ctrl.safety.filter`
(the filter, the ``safety.*`` parameters and the controller wrapper).

Each follower runs its own filter on its own range-sensor detections (relative positions of the
nearby vehicles in its body frame, see ``sim_world.range_sensor``) and its own pose; it never
uses another follower's topics. The filter minimally modifies the nominal formation command
``mu_nom = [a, r]`` (forward acceleration m/s^2, yaw rate rad/s) of the speed-state unicycle
(``x' = u cos psi``, ``y' = u sin psi``, ``psi' = r``, ``u' = a``).

Barrier (per detected neighbour j, inertial frame): ``p = p_i - p_j``, ``v = v_i - v_j``,

    h = |p|^2 - d_s^2,   h' = 2 p.v,   h'' = 2|v|^2 + 2 p.(acc_i - acc_j),
    acc_i = a t + u r n   (t = [cos psi, sin psi], n = S t: body x and y axes in map).

h has relative degree 2 in mu, so the filter uses the exponential (high-order) CBF with both
poles at ``-gamma``: ``h'' + 2 gamma h' + gamma^2 h >= 0``, which keeps h >= 0 (continuous time,
exact inputs) if it starts with ``h >= 0`` and ``h' + gamma h >= 0``.

Unknown neighbour motion (decisions):

* Neighbour *velocity*: estimated, not assumed. Detections are unlabelled, so each follower
  keeps tracks (:class:`NeighborTracker`): detections are moved to the map frame with its own
  pose, associated greedily to the predicted tracks (nearest first, gated), and filtered by a
  constant-velocity alpha-beta filter; the first velocity of a track is the difference of its
  first two detections. A track not seen for ``tracker.timeout`` is dropped (dropout gaps are
  bridged by prediction). A track seen once (no velocity yet) is treated as a stationary
  obstacle for that step. Bounding the velocity instead (|v_j| <= V) would make the filter
  active whenever ``gamma^2 h < 4 gamma |p| V``, i.e. everywhere in the hexagon for V = 10 m/s.
* Neighbour *acceleration*: the constraint is split reciprocally (Wang, Ames, Egerstedt 2017):
  with ``R = -2|v|^2 - 2 gamma h' - gamma^2 h`` vehicle i enforces
  ``2 p.acc_i >= share * R + 2 |p| neighbor_acceleration``. If every vehicle runs the filter
  with share = 1/2 the two halves add up to the full constraint, so no acceleration of the other
  vehicle is needed; ``neighbor_acceleration`` (m/s^2, default 0) is a bounded-disturbance
  margin for a neighbour that does not (fully) do its part, share = 1 makes a vehicle take all
  of the responsibility.

QP (per vehicle, variables mu = [a, r]):

    min (mu - mu_nom)^T W (mu - mu_nom),  W = diag(1, max(|u|, weight_speed)^2)
    s.t. L_j mu >= b_j (each neighbour j),  |a| <= a_max,  |r| <= r_max.

W measures the change of the inertial acceleration (the lateral acceleration is u r), so the
filter is the acceleration-space projection. The nominal is first clipped into the box.
Solution: closed form when a single constraint is active (projection onto the half-plane, or
onto the segment of its line inside the box; a single-constraint optimum that satisfies all
other constraints is the global optimum), otherwise the Clarabel interior-point solver on the QP;
if that is infeasible (input limits), the QP with one exact-penalty slack per neighbour
(``penalty`` per unit of normalised violation) gives the least-violating command.

Only the 2-D speed-state unicycle is supported. The input box is ``safety.max_acceleration``/
``safety.max_yaw_rate`` where > 0, else the nominal controller's ``limits.acceleration``/
``limits.yaw_rate`` where > 0, else unbounded.
"""

from __future__ import annotations

from formation_ctrl.safety.filter import (
                                          SAFETY_NAMES,
                                          SAFETY_PARAMETERS,
                                          SafeController,
                                          SafetyFilter,
                                          SpeedStateController,
                                          safety_params,
                                          wrap_safety,
)
from formation_ctrl.safety.qp import ClarabelQP, cbf_rows, single_constraint, solve_filter
from formation_ctrl.safety.tracker import NeighborTracker

__all__ = ["SAFETY_NAMES", "SAFETY_PARAMETERS", "ClarabelQP", "NeighborTracker",
           "SafeController", "SafetyFilter", "SpeedStateController", "cbf_rows",
           "safety_params", "single_constraint", "solve_filter", "wrap_safety"]

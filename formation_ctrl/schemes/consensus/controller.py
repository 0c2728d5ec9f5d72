"""Distributed consensus formation control of unicycles, Robotarium style (comparison baseline).
ROS-free, vehicle side.

Each follower i has a slot ``s_i = p_L + R(psi_L) d_i`` given by its offset ``d_i`` (m) in the
leader's body frame (x forward, y left). The law is designed for single integrators and mapped
to the unicycle through the near-identity diffeomorphism (Robotarium's
``create_si_to_uni_dynamics``): the *projected point* ``q_i = p_i + l h(theta_i)``,
``h = [cos, sin]``, ``l`` = ``projection_distance`` (m), obeys ``q_dot = u`` exactly for

    v = h(theta)^T u,   omega = h_perp(theta)^T u / l,   h_perp = [-sin, cos]

and the unicycle gets ``[v, 0, 0, 0, 0, omega]`` (body twist). With ``e_k = q_k - (p_L + R(psi_L)
(d_k + [l, 0]))`` the projected-point error of vehicle k (computed from its pose), follower i
commands

    u_i = ff_i - k_L e_i + k_c sum_{j in N_i} (e_j - e_i)

so that, with an exact feed-forward ``ff_i`` (the velocity of the own projected slot), the
errors obey ``e_dot = -(k_L I + k_c L) e`` (L the Laplacian of the neighbour graph): each mode
of L decays at ``k_L + k_c lambda`` (1/s); the agreement mode (all errors equal) at k_L alone.

Decisions (the comparison baseline's choices, all parameters):
  * Graph: ``graph.neighbors`` lists the followers i listens to (a_ij = 1, unweighted; the
    scenario's builder makes it symmetric, e.g. a chain). Every follower sees the leader
    (its offsets live in the leader's frame) and is pinned to it with ``gain.leader`` k_L
    (0 = not pinned: then some follower of its component must be, or the formation drifts).
    Defaults k_c = 1.0 1/s, k_L = 0.5 1/s: the consensus pulls neighbours together twice as
    fast as the leader pulls the formation.
  * Formation knowledge: ``graph.offsets`` holds the offsets of every follower row of
    ``graph.references`` (the formation all members share); the own entry is not used,
    ``spec.offset`` is (so a runtime change of the own slot takes effect at once, the
    neighbours keep the old value until they are told).
  * Projected slot: the projected point is steered to the slot shifted forward by l along the
    *leader's* heading (``d_i + [l, 0]``), so a follower aligned with the leader has its own
    position in the slot (no steady offset l on straight lines; on a curve a residual of about
    ``l`` times the angle between the slot's velocity and the leader heading stays).
  * Feed-forward: the follower only sees poses, so the leader's planar velocity
    ``[x_dot, y_dot, psi_dot]`` (map) is estimated by a backward difference of successive leader
    poses over the scenario time between them, filtered first order with
    ``feedforward.time_constant`` tau (s; 0 = raw difference), and
    ``ff_i = v_L + psi_dot_L J R(psi_L) (d_i + [l, 0])``. No estimate at the first step (ff = 0).
    ``feedforward = false`` drops it (then a moving leader leaves a lag of about |v_L| / k_L).
  * Limits: ``limits.speed`` |v| (m/s) and ``limits.yaw_rate`` |omega| (rad/s). When either is
    exceeded (v, omega) are scaled down *together* (like Robotarium's wheel-speed threshold),
    so the unicycle keeps the path curvature; reversing is allowed (v < 0).
  * Slot kind (``slot.kind``): ``rigid`` (default) is the body-offset slot above; ``path``
    puts each offset ``[x, y]`` on the leader's travelled path instead
    (:mod:`formation_ctrl.leader_path`, FormationSpec PATH_OFFSET): ``-x`` metres behind the
    leader along its path, ``y`` to the left of it, as a convoy takes a corner. Every follower
    builds the same path from the leader's poses, so the neighbours' slots agree. The projected
    slot is shifted by l along the path's direction there, and the feed-forward is the velocity
    of the own projected slot, a filtered backward difference over the step (tau as above). A
    path slot moves at the leader's speed along the path (plus |y| times the path's turn
    rate), never at ``|x| r`` as a rigid slot behind a robot turning in place does.
  * Neighbours use the same ``projection_distance`` (their projected points are computed from
    their poses with the own l).

Status (``msg_defs/FollowerStatus`` fields): ``commanded``/``desired``/``measured`` BODY_OFFSET
specs (PATH_OFFSET for path slots; d_i, d_i, the measured offset R^T (p_i - p_L), for a path slot
d_i plus the own position's coordinates in the path's axes at the slot), ``formation_error`` = d_i - measured
offset (m, leader axes), ``position_error`` = |p_i - s_i| (m), ``leader_term_estimate`` = the
leader velocity estimate [x_dot, y_dot, psi_dot] (m/s, m/s, rad/s, map), ``commanded_speed``,
``commanded_heading`` (direction of u, rad, map), ``commanded_yaw_rate``, the saturation flags
and ``input_rejected`` (a non-finite input pose: the last command is held).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.geometry import wrap
from formation_ctrl.leader_path import SLOT_KINDS, SLOT_PARAMETERS, LeaderPath, path_step
from formation_ctrl.params import MAX_VEHICLE_SPEED, ParameterError, ParamSpec, check_update, validate_params
from formation_ctrl.pose import planar
from formation_ctrl.schemes.contract import ControllerBase, check_slot_kind
from formation_ctrl.slots import BODY_OFFSET, PATH_OFFSET, body_offset_slot
from formation_ctrl.vehicle_class import VehicleClass, gain_scaling

CONTROLLER_NAME = "consensus"

PARAMETERS: list[ParamSpec] = [
    ParamSpec("vehicle", "f1", "name of the controlled vehicle (its row in graph.references)"),
    ParamSpec("dt", 0.02, "control step (s), equals the scenario time step", 1e-4, 1.0),
    ParamSpec("graph.references", "leader,f1", "comma-separated names of the reference pose "
              "rows in order: the leader first, then the followers (the own vehicle included)"),
    ParamSpec("graph.neighbors", "", "comma-separated followers this one listens to "
              "(a_ij = 1; subset of graph.references without the leader and itself)"),
    ParamSpec("graph.offsets", [-2.0, 0.0], "offsets [x, y] (m, leader body frame) of every "
              "follower row of graph.references, in that order (the own entry is not used)",
              -1e4, 1e4, runtime=True),
    ParamSpec("spec.offset", [-2.0, 0.0, 0.0], "commanded offset d_i [x, y, z] (m) of this "
              "follower in the leader's body frame (x forward, y left; z ignored)", -1e4, 1e4,
              length=3, runtime=True),
    ParamSpec("gain.consensus", 1.0, "consensus gain k_c (1/s)", 0.0, 1e3, runtime=True),
    ParamSpec("gain.leader", 0.5, "leader-tracking (pinning) gain k_L (1/s)", 0.0, 1e3, runtime=True),
    ParamSpec("projection_distance", 0.2, "projection distance l of the near-identity "
              "diffeomorphism (m)", 1e-3, 100.0, runtime=True),
    ParamSpec("feedforward", True, "add the estimated velocity of the own projected slot", runtime=True),
    ParamSpec("feedforward.time_constant", 0.1, "first-order filter of the leader velocity "
              "estimate (s; 0 = raw backward difference)", 0.0, 100.0, runtime=True),
    *SLOT_PARAMETERS,
    ParamSpec("limits.speed", 2.0, "speed limit |v| (m/s)", 1e-3, MAX_VEHICLE_SPEED, runtime=True),
    ParamSpec("limits.yaw_rate", 2.0, "yaw-rate limit |omega| (rad/s)", 1e-3, 1e3, runtime=True),
]


def names_of(text: str) -> list[str]:
    """Names of a comma-separated parameter (blanks dropped)."""
    return [n.strip() for n in text.split(",") if n.strip()]


def _check_consistency(p: Mapping[str, Any]) -> tuple[list[str], list[int], np.ndarray]:
    """(reference names, neighbour rows, offsets ``(n_ref, 2)``, row 0 = leader = 0) of
    validated parameters.

    Raises:
        ParameterError: the graph does not fit the reference rows.
    """
    refs = names_of(p["graph.references"])
    if len(refs) < 2 or len(set(refs)) != len(refs):
        raise ParameterError("parameter 'graph.references': needs the leader and at least "
                             f"one follower, no repeats; got {p['graph.references']!r}")
    if p["vehicle"] not in refs[1:]:
        raise ParameterError(f"parameter 'vehicle': {p['vehicle']!r} is not a follower row of "
                             f"graph.references ({', '.join(refs[1:])})")
    flat = list(p["graph.offsets"])
    if len(flat) != 2 * (len(refs) - 1):
        raise ParameterError(f"parameter 'graph.offsets': expected {2 * (len(refs) - 1)} values "
                             f"([x, y] per follower of graph.references), got {len(flat)}")
    rows = []
    for n in names_of(p["graph.neighbors"]):
        if n not in refs[1:] or n == p["vehicle"]:
            raise ParameterError(f"parameter 'graph.neighbors': {n!r} is not another follower "
                                 f"of graph.references ({', '.join(refs[1:])})")
        rows.append(refs.index(n))
    offsets = np.vstack([np.zeros(2), np.reshape(np.asarray(flat, float), (-1, 2))])
    return refs, sorted(set(rows)), offsets


def resolve_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """Defaults overlaid with ``params``, validated and checked for consistency.

    Raises:
        ParameterError: unknown name, wrong type, out of range, or an inconsistent graph.
    """
    p = validate_params(PARAMETERS, params)
    _check_consistency(p)
    return p


def controller_from_params(params: Mapping[str, Any]) -> "ConsensusController":
    """A controller from a flat parameter dict (defaults for missing names).

    Raises:
        ParameterError: see :func:`resolve_params`.
    """
    return ConsensusController(resolve_params(params))


_CLASS_DEFAULTS = {s.name: s.default for s in PARAMETERS}
REFERENCE_SPACING = 2.0     # m: consensus_line's followers 2 m behind a 1 m/s car (the design)
REFERENCE_SPEED = 1.0       # m/s


def class_parameters(cls: VehicleClass, spacing: float) -> dict[str, Any]:
    """Parameters of followers of class ``cls`` with slots ``spacing`` (m) behind the leader,
    scaled from the ``consensus_line`` design (2 m behind a 1 m/s car, tau 2 s) by the rule of
    :func:`formation_ctrl.vehicle_class.gain_scaling`: the gains (1/s) by tau_ref / tau, the
    feed-forward filter (s) by tau / tau_ref, the projection distance (m) by the spacing ratio;
    the class's follower speed and yaw-rate limits."""
    tau = gain_scaling(cls, spacing).time_constant
    ratio = (REFERENCE_SPACING / REFERENCE_SPEED) / tau
    return {"gain.consensus": _CLASS_DEFAULTS["gain.consensus"] * ratio,
            "gain.leader": _CLASS_DEFAULTS["gain.leader"] * ratio,
            "feedforward.time_constant": _CLASS_DEFAULTS["feedforward.time_constant"] / ratio,
            "projection_distance": _CLASS_DEFAULTS["projection_distance"] * spacing
            / REFERENCE_SPACING,
            "limits.speed": cls.follower_max_speed(),
            "limits.yaw_rate": cls.follower_max_yaw_rate()}


def class_spacing(offsets: Sequence[Sequence[float]]) -> float:
    """The spacing (m) :func:`class_parameters` scales to, of body-frame slots ``offsets``
    [[x, y], ...] (m): the smallest distance behind the leader, |x| (|[x, y]| for a slot
    abreast, x = 0)."""
    return min(abs(x) if abs(x) > 1e-3 else math.hypot(x, y) for x, y, *_ in offsets)


def robot_params(vehicle: str, vehicle_class: Any, offset: Sequence[float],
                 slot_kind: str) -> dict[str, Any]:
    """Parameters of follower ``vehicle`` alone behind the leader on a robot: its slot
    ``offset`` [x, y] (m, leader frame; or on the leader's path, ``slot_kind`` path), gains and
    limits scaled to the class and the slot's distance behind the leader (:func:`class_spacing`,
    :func:`class_parameters`, as a simulated formation of the class gets them), path points 7
    pose-noise sigmas apart, the control step of its fastest pose rate."""
    check_slot_kind(slot_kind, SLOT_KINDS, CONTROLLER_NAME)
    x, y = (float(v) for v in offset)
    return {**class_parameters(vehicle_class, class_spacing([(x, y)])), "vehicle": vehicle,
            "graph.references": f"leader,{vehicle}", "graph.neighbors": "",
            "graph.offsets": [x, y], "spec.offset": [x, y, 0.0], "slot.kind": slot_kind,
            "slot.path_step": path_step(vehicle_class.pose_noise_position),
            "dt": 1.0 / vehicle_class.pose_rate[1]}


def rot(psi: float) -> np.ndarray:
    """``(2, 2)`` rotation by psi (rad): body -> map."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def projected_points(states: np.ndarray, distance: float) -> np.ndarray:
    """``(n, 2)`` projected points ``p + l h(theta)`` (m, map) of planar states ``(n, 3)``."""
    states = np.asarray(states, float).reshape(-1, 3)
    return states[:, :2] + distance * np.stack([np.cos(states[:, 2]),
                                                np.sin(states[:, 2])], axis=-1)


def si_to_unicycle(u: np.ndarray, theta: float, distance: float) -> tuple[float, float]:
    """Surge speed v (m/s) and yaw rate omega (rad/s) that move the projected point of a unicycle
    with heading theta (rad) at the single-integrator velocity ``u (2,)`` (m/s, map)."""
    c, s = math.cos(theta), math.sin(theta)
    return float(c * u[0] + s * u[1]), float((-s * u[0] + c * u[1]) / distance)


def limit(v: float, omega: float, v_max: float, omega_max: float) -> tuple[float, float, bool,
                                                                            bool]:
    """(v, omega) scaled together so that |v| <= v_max and |omega| <= omega_max, and which limit
    was active (speed, yaw rate)."""
    sv = v_max / abs(v) if abs(v) > v_max else 1.0
    sw = omega_max / abs(omega) if abs(omega) > omega_max else 1.0
    scale = min(sv, sw)
    return v * scale, omega * scale, sv < 1.0 and sv <= sw, sw < 1.0 and sw <= sv


class LeaderVelocityEstimate:
    """Leader planar velocity ``[x_dot, y_dot, psi_dot]`` (map; m/s, rad/s) from successive
    poses: backward difference over the time between them, first-order filter tau (s)."""

    def __init__(self, tau: float) -> None:
        self.tau = float(tau)
        self.last: tuple[float, np.ndarray] | None = None
        self.value: np.ndarray | None = None

    def update(self, t: float, leader: np.ndarray) -> np.ndarray:
        """Estimate after the leader's planar state ``(3,)`` at time t (s); zeros before two
        poses. A repeated time changes nothing; a time going back starts the estimate anew."""
        if self.last is not None and t < self.last[0]:
            self.last, self.value = None, None
        if self.last is not None and t - self.last[0] > 1e-9:
            h = t - self.last[0]
            raw = np.array([(leader[0] - self.last[1][0]) / h, (leader[1] - self.last[1][1]) / h,
                            float(wrap(leader[2] - self.last[1][2])) / h])
            if self.value is None:
                self.value = raw
            else:
                self.value = self.value + h / (self.tau + h) * (raw - self.value)
        if self.last is None or t - self.last[0] > 1e-9:
            self.last = (float(t), np.array(leader[:3], float))
        return np.zeros(3) if self.value is None else self.value.copy()


class ConsensusController(ControllerBase):
    """One follower's consensus formation law (see the module docstring)."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        p = resolve_params(params)
        self.estimate = LeaderVelocityEstimate(p["feedforward.time_constant"])
        self.path: LeaderPath | None = None
        if p["slot.kind"] == "path":
            self.path = LeaderPath(p["slot.path_step"])
            self.slot_velocity = LeaderVelocityEstimate(p["feedforward.time_constant"])
        self.slot_rate = np.zeros(3)        # path: velocity of the own projected slot (m/s)
        self._apply(p)
        self.command = np.zeros(6)
        self._status: dict[str, Any] = self._base_status()
        self.rejected = 0

    def _apply(self, p: dict[str, Any]) -> None:
        self.params = p
        self.refs, self.neighbor_rows, offsets = _check_consistency(p)
        self.own_row = self.refs.index(p["vehicle"])
        offsets[self.own_row] = p["spec.offset"][:2]
        self.offsets = offsets                                  # (n_ref, 2), row 0 unused
        self.estimate.tau = p["feedforward.time_constant"]
        if self.path is not None:
            self.path.keep = float(np.max(-offsets[:, 0])) + 2.0 * p["slot.path_smoothing"] + 1.0
            self.slot_velocity.tau = p["feedforward.time_constant"]

    def update_params(self, changed: Mapping[str, Any]) -> None:
        """Change ``runtime`` parameters; all-or-nothing.

        Raises:
            ParameterError: unknown or fixed name, invalid value; the controller is unchanged.
        """
        check_update(PARAMETERS, self.params, changed)
        self._apply(resolve_params({**self.params, **changed}))

    def projected_errors(self, states: np.ndarray) -> np.ndarray:
        """``(n_ref, 2)`` projected-point errors e_k (m, map) of planar states ``(n_ref, 3)``
        (row 0 = leader, whose entry is 0)."""
        err = projected_points(states, self.params["projection_distance"]) \
            - self.projected_slots(states[0])
        err[0] = 0.0
        return err

    def projected_slots(self, leader: np.ndarray) -> np.ndarray:
        """``(n_ref, 2)`` slots of every row shifted by l along the leader's heading (rigid) or
        the path's direction at the slot (path) (m, map; row 0 is the leader's own)."""
        l = self.params["projection_distance"]
        if self.path is None:
            return body_offset_slot(leader, self.offsets + [l, 0.0])
        slots, tangent = self.path.slots(self.offsets, self.params["slot.path_smoothing"])
        return slots + l * tangent

    def velocity(self, states: np.ndarray, leader_velocity: np.ndarray) -> np.ndarray:
        """Single-integrator command ``u_i (2,)`` (m/s, map) of the own projected point from
        planar states ``(n_ref, 3)`` (own row already the own pose) and the leader velocity
        ``[x_dot, y_dot, psi_dot]``."""
        p = self.params
        e = self.projected_errors(states)
        i = self.own_row
        u = -p["gain.leader"] * e[i]
        for j in self.neighbor_rows:
            u = u + p["gain.consensus"] * (e[j] - e[i])
        if p["feedforward"] and self.path is not None:
            u = u + self.slot_rate[:2]
        elif p["feedforward"]:
            arm = rot(states[0, 2]) @ (self.offsets[i] + [p["projection_distance"], 0.0])
            u = u + leader_velocity[:2] + leader_velocity[2] * np.array([-arm[1], arm[0]])
        return u

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray) -> np.ndarray:
        """Twist command ``[v, 0, 0, 0, 0, omega]`` for [t, t + dt] from the reference poses
        ``(n_ref, 7)`` (rows of ``graph.references``; the own row is replaced by ``own_pose``)."""
        refs = np.asarray(reference_poses, float).reshape(-1, 7)
        own = np.asarray(own_pose, float).reshape(7)
        if len(refs) != len(self.refs):
            raise ValueError(f"{len(refs)} reference poses, graph.references has "
                             f"{len(self.refs)}")
        if not (np.all(np.isfinite(refs[[0, *self.neighbor_rows]])) and np.all(np.isfinite(own))):
            self.rejected += 1
            self._status.update(input_rejected=True, missed_inputs=self.rejected)
            return self.command.copy()
        states = planar(refs)
        states[self.own_row] = planar(own)
        lead_vel = self.estimate.update(t, states[0])
        if self.path is not None:
            self.path.update(states[0])
            own_slot = self.projected_slots(states[0])[self.own_row]
            self.slot_rate = self.slot_velocity.update(t, np.array([*own_slot, 0.0]))
        u = self.velocity(states, lead_vel)
        p = self.params
        theta = states[self.own_row, 2]
        v, omega = si_to_unicycle(u, theta, p["projection_distance"])
        v, omega, sat_v, sat_w = limit(v, omega, p["limits.speed"], p["limits.yaw_rate"])
        self.command = np.array([v, 0.0, 0.0, 0.0, 0.0, omega])
        self._status = self._step_status(states, lead_vel, u, sat_v, sat_w)
        return self.command.copy()

    # ----------------------------------------------------------------- status
    def _spec(self, offset: np.ndarray) -> dict[str, Any]:
        d = np.asarray(offset, float)[:2]
        return {"kind": BODY_OFFSET if self.path is None else PATH_OFFSET, "reference": ",".join(self.refs),
                "distance": float(np.hypot(d[0], d[1])),
                "bearing": float(math.atan2(-d[1], -d[0])),
                "offset": [float(d[0]), float(d[1]), 0.0]}

    def _base_status(self) -> dict[str, Any]:
        nan = math.nan
        d = self.offsets[self.own_row]
        return {"controller": CONTROLLER_NAME, "commanded": self._spec(d), "desired": self._spec(d),
                "measured": self._spec(np.full(2, nan)), "formation_error": [nan, nan],
                "position_error": nan, "leader_term_estimate": [nan] * 3,
                "leader_term_true": [nan] * 3, "adaptive_gain": 0.0, "commanded_speed": 0.0,
                "commanded_heading": 0.0, "commanded_yaw_rate": 0.0,
                "commanded_acceleration": 0.0, "commanded_steering": 0.0,
                "speed_saturated": False, "yaw_rate_saturated": False, "input_rejected": False,
                "missed_inputs": 0}

    def _step_status(self, states: np.ndarray, lead_vel: np.ndarray, u: np.ndarray,
                     sat_v: bool, sat_w: bool) -> dict[str, Any]:
        lead, own = states[0], states[self.own_row]
        d = self.offsets[self.own_row]
        if self.path is None:
            measured = rot(lead[2]).T @ (own[:2] - lead[:2])
        else:       # the offset of the own position in the path's axes at the slot
            slot, tangent = (a[0] for a in self.path.slots(d[None, :],
                                                           self.params["slot.path_smoothing"]))
            rel = own[:2] - slot
            measured = d + [float(rel @ tangent), float(tangent[0] * rel[1] - tangent[1] * rel[0])]
        st = self._base_status()
        st.update(measured=self._spec(measured), formation_error=(d - measured).tolist(),
                  position_error=float(np.hypot(*(d - measured))),
                  leader_term_estimate=[float(v) for v in lead_vel],
                  commanded_speed=float(self.command[0]),
                  commanded_heading=float(math.atan2(u[1], u[0])),
                  commanded_yaw_rate=float(self.command[5]), speed_saturated=bool(sat_v),
                  yaw_rate_saturated=bool(sat_w), missed_inputs=self.rejected)
        return st

    def status(self) -> dict[str, Any]:
        """FollowerStatus fields of the last step (see the module docstring)."""
        return dict(self._status)

"""Parameters of the NN adaptive leader-follower controller (:mod:`.controller`): their
descriptors (names, defaults, ranges, which may change at run time), the presets and the
resolution defaults < preset < given values."""

from __future__ import annotations

import math
from typing import Any, Mapping

from formation_ctrl.leader_path import SLOT_PARAMETERS
from formation_ctrl.params import MAX_VEHICLE_SPEED, ParameterError, ParamSpec, validate_params
from formation_ctrl.vehicle_class import VehicleClass, gain_scaling

PI = math.pi


PARAMETERS: list[ParamSpec] = [
    ParamSpec("vehicle", "", "name of the controlled vehicle (status only)"),
    ParamSpec("preset", "literal", "parameter preset the other values default to "
              "(literal: seed values; engineered: spec §16 / R1; precise: engineered with the "
              "leader-motion feed-forward and the yaw-lag inverse; true_delta, no_nn: baselines)",
              choices=("literal", "engineered", "precise", "true_delta", "no_nn")),
    ParamSpec("law", "nn", "leader-term estimate: nn (adaptive NN), true_delta (law [5.9] with "
              "the leader's true velocity, comparison only), no_nn (Delta_hat = 0)",
              choices=("nn", "true_delta", "no_nn")),
    ParamSpec("dt", 0.01, "control step Ts (s), equals the scenario time step", 1e-4, 1.0),
    ParamSpec("spec.reference", "leader", "name of the reference (leader) vehicle"),
    ParamSpec("spec.distance", 10.0, "commanded follower->leader distance d_c (m)", 0.5, 1e4, runtime=True),
    ParamSpec("spec.bearing", 0.0, "commanded bearing phi_c of the LOS from the leader heading "
              "(rad; 0 behind, >0 behind-right, <0 behind-left)", -PI, PI, runtime=True),
    ParamSpec("gain.k1", 3.0, "constant part k1 of the gain k_N (1/s)", 1e-6, 1e3, runtime=True),
    ParamSpec("gain.k2", 1e-3, "k2 of k_N (weights ||x||^2 ||W^T s'||_F^2)", 0.0, 1e6, runtime=True),
    ParamSpec("gain.k3", 1e-3, "k3 of k_N (weights ||s' V^T x||^2)", 0.0, 1e6, runtime=True),
    ParamSpec("nn.hidden", 10, "number N2 of hidden units", 1, 1000),
    ParamSpec("nn.G", 100.0, "adaptation gain G of the input weights V_hat", 0.0, 1e6, runtime=True),
    ParamSpec("nn.F", 2.0, "adaptation gain F of the output weights W_hat", 0.0, 1e6, runtime=True),
    ParamSpec("nn.kV", 0.3, "leakage k_V of the V_hat law", 0.0, 1e3, runtime=True),
    ParamSpec("nn.kW", 0.3, "leakage k_W of the W_hat law", 0.0, 1e3, runtime=True),
    ParamSpec("nn.modification", "sigma", "leakage type: sigma (k V) or e (k ||e|| V)",
              choices=("sigma", "e"), runtime=True),
    ParamSpec("nn.init", "zero", "initial V_hat: zero, or uniform in +-nn.init_range "
              "(W_hat starts at 0 in both)", choices=("zero", "uniform")),
    ParamSpec("nn.init_range", 0.1, "half width of the uniform V_hat initialisation", 0.0, 10.0),
    ParamSpec("nn.seed", 0, "seed of the V_hat initialisation (numpy default_rng)", 0, 2**31 - 1),
    ParamSpec("nn.input_scale_distance", 1.0, "NN inputs d(t), d(t-Ts) are divided by this (m)",
              1e-6, 1e6),
    ParamSpec("nn.input_scale_cbar", 1.0, "NN inputs c_bar(t-Ts) are divided by this (m/s)",
              1e-6, 1e6),
    ParamSpec("nn.weight_bound_V", 100.0, "projection: V_hat is kept inside the Frobenius ball of "
              "this radius (robust adaptation; 0 = no bound)", 0.0, 1e6, runtime=True),
    ParamSpec("nn.weight_bound_W", 100.0, "projection: W_hat is kept inside the Frobenius ball of "
              "this radius (robust adaptation; 0 = no bound)", 0.0, 1e6, runtime=True),
    ParamSpec("nn.freeze_on_saturation", False, "hold V_hat, W_hat while u or r is clamped "
              "(anti-windup)", runtime=True),
    ParamSpec("filter.command_time_constant", 0.5, "command filter time constant T_c (s)",
              1e-4, 1e4, runtime=True),
    ParamSpec("filter.yaw_time_constant", 0.1, "yaw-rate filtered differentiation T_d (s)",
              1e-4, 1e2, runtime=True),
    ParamSpec("limits.speed_min", 0.0, "lower surge limit (m/s)", 0.0, MAX_VEHICLE_SPEED, runtime=True),
    ParamSpec("limits.speed_max", 60.0, "upper surge limit (m/s)", 0.0, MAX_VEHICLE_SPEED, runtime=True),
    ParamSpec("limits.yaw_rate_max", 1.0, "yaw-rate clamp |r| (rad/s)", 1e-6, 1e3, runtime=True),
    ParamSpec("limits.distance_min", 0.5, "d is clamped to >= this inside B^-1 (m)", 1e-6, 1e3, runtime=True),
    ParamSpec("limits.reverse_speed", 0.0, "with feedforward.leader: a follower holding its "
              "slot (below limits.speed_hold) that is ahead of it backs up at up to this (m/s; "
              "0: it waits for the slot to come back)", 0.0, MAX_VEHICLE_SPEED, runtime=True),
    ParamSpec("limits.speed_hold", 1e-6, "below this |c_bar| (m/s) the heading command is held; "
              "with feedforward.leader (also below this estimated leader speed) the slot is "
              "held: heading command = the leader's heading, surge = c_bar along the own "
              "heading (zero below half of this)",
              0.0, 1e3, runtime=True),
    ParamSpec("feedforward.leader", False, "estimate the leader's motion from its poses "
              "(Kalman filter, leader_motion) and feed its leader term forward; the NN learns "
              "the residual and the law sees the filtered leader pose"),
    ParamSpec("feedforward.mid_step", False, "aim the speed command at the middle of the held "
              "step (law evaluated on the poses predicted to t + dt/2; needs feedforward.leader)",
              runtime=True),
    ParamSpec("feedforward.heading_rate", False, "yaw-lag inverse: add the rate of the heading "
              "command (predicted over the step) to the yaw rate (needs feedforward.leader)", runtime=True),
    ParamSpec("filter.heading_correction", 0.0, "with feedforward.leader: psi_F of the yaw "
              "filter [5.35] is advanced over the actual time since the previous step and pulled "
              "to the measured own heading with this time constant (s; an observer of the own "
              "heading); 0 = psi_F is the integral of the command over dt per step", 0.0, 1e3, runtime=True),
    ParamSpec("estimator.position_order", 4, "leader-motion filter: model order of x, y "
              "(2 constant velocity, 3 constant acceleration, 4 constant jerk)", 2, 4),
    ParamSpec("estimator.yaw_order", 3, "leader-motion filter: model order of psi", 2, 4),
    ParamSpec("estimator.position_noise", 0.01, "leader-motion filter: position noise std (m; "
              "the start value with estimator.adaptive_noise)", 1e-9, 10.0, runtime=True),
    ParamSpec("estimator.yaw_noise", 0.002, "leader-motion filter: yaw noise std (rad)",
              1e-12, 1.0, runtime=True),
    ParamSpec("estimator.position_density", 10.0, "leader-motion filter: density of the white "
              "top derivative of x, y (m/s^order/sqrt(Hz))", 1e-9, 1e9, runtime=True),
    ParamSpec("estimator.yaw_density", 0.1, "leader-motion filter: density of the white top "
              "derivative of psi (rad/s^order/sqrt(Hz))", 1e-9, 1e9, runtime=True),
    ParamSpec("estimator.adaptive_noise", True, "leader-motion filter: estimate the pose noise "
              "from the stream (the noise parameters are then its start value)"),
    ParamSpec("estimator.noise_floor_position", 1e-4, "leader-motion filter: the adaptive "
              "position noise estimate never goes below this (m): the localisation noise the "
              "leader's vehicle class declares", 1e-9, 10.0),
    ParamSpec("estimator.noise_floor_yaw", 1e-5, "leader-motion filter: the same for the yaw "
              "noise (rad)", 1e-12, 1.0),
    ParamSpec("estimator.along_heading", False, "the leader moves along its heading (a ground "
              "vehicle or a boat without drift): its estimated velocity is projected on the "
              "estimated heading, the surge clipped to [-estimator.reverse_max, "
              "estimator.speed_max], the yaw rate to +-estimator.yaw_rate_max", runtime=True),
    ParamSpec("estimator.speed_max", 1e3, "with estimator.along_heading: the leader's top speed "
              "(m/s)", 0.0, 1e4, runtime=True),
    ParamSpec("estimator.reverse_max", 1e3, "with estimator.along_heading: the leader's top "
              "reverse speed (m/s; 0: never backs up)", 0.0, 1e4, runtime=True),
    ParamSpec("estimator.yaw_rate_max", 1e3, "with estimator.along_heading: the leader's top "
              "yaw rate (rad/s)", 0.0, 1e4, runtime=True),
    *SLOT_PARAMETERS,
    ParamSpec("slot.path_lead", 0.0, "path slots: the law follows a virtual leader this far "
              "ahead of the slot along the path (m; 0: the slot's distance spec.distance)",
              0.0, 1e4),
    ParamSpec("preinit.time", 0.5, "NN warm-up before t = 0 (s); the scheme starts the run at "
              "t = -preinit.time, the controller freezes f_d while t < 0", 0.0, 100.0),
]
PARAM_NAMES = frozenset(p.name for p in PARAMETERS)

PRESETS: dict[str, dict[str, Any]] = {
    "literal": {"law": "nn"},
    "engineered": {"law": "nn", "nn.input_scale_distance": 20.0, "nn.input_scale_cbar": 30.0,
                   "nn.init": "uniform", "nn.init_range": 0.1, "nn.seed": 0,
                   "nn.kV": 1e-4, "nn.kW": 1e-4, "nn.modification": "sigma"},
    "precise": {"law": "nn", "nn.input_scale_distance": 20.0, "nn.input_scale_cbar": 30.0,
                "nn.init": "uniform", "nn.init_range": 0.1, "nn.seed": 0,
                "nn.F": 0.5, "nn.G": 10.0, "nn.kV": 0.1, "nn.kW": 0.1,
                "nn.modification": "sigma", "filter.heading_correction": 0.3,
                "feedforward.leader": True, "feedforward.mid_step": True,
                "feedforward.heading_rate": True},
    "true_delta": {"law": "true_delta"},
    "no_nn": {"law": "no_nn"},
}

def resolve_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """Full validated parameter dict: defaults < ``PRESETS[params['preset']]`` < ``params``.

    Raises:
        ParameterError: unknown name, wrong type or value out of range.
    """
    preset = params.get("preset", "literal")
    if preset not in PRESETS:
        raise ParameterError(f"parameter 'preset': {preset!r} is not one of {', '.join(PRESETS)}")
    values = validate_params(PARAMETERS, {**PRESETS[preset], **dict(params)})
    if values["limits.speed_min"] > values["limits.speed_max"]:
        raise ParameterError("parameter 'limits.speed_min' must be <= 'limits.speed_max'")
    return values


# --- followers of a vehicle class ------------------------------------------------------------

SPECS = {p.name: p for p in PARAMETERS}
HOLD_FRACTION = 0.2     # of the class's top speed: below ("not moving"), the slot is held


def class_parameters(cls: VehicleClass, spacing: float) -> dict[str, Any]:
    """The controller parameters of followers of class ``cls`` with f1 ``spacing`` (m) behind
    the leader, scaled from the seeds' car by :func:`formation_ctrl.vehicle_class.
    gain_scaling`: rate gains by tau_ref / tau (k1), time constants by tau / tau_ref (the
    command filter; the yaw differentiation by the heading time constant), lengths by the
    spacing ratio (NN distance scale, distance clamp), speeds by the top-speed ratio (NN speed
    scale, estimator density); the class's follower speed and yaw-rate limits and its pose
    noise (the estimator's start value and floor: an interpolated or smoothed stream looks
    quieter than the localisation is, and a filter that believes it follows the noise); the
    leader's estimated motion bounded by the class (along its heading, within its speeds and
    yaw rate: a stop is not estimated as a reversal); the slot is held (heading = the leader's, surge along
    the own heading) below HOLD_FRACTION of the top speed: a follower behind a standing,
    creeping or slowly starting leader does not turn on the pose noise."""
    g = gain_scaling(cls, spacing)
    length = spacing / 10.0
    noise = (max(cls.pose_noise_position, 1e-4), max(cls.pose_noise_yaw, 1e-5))
    return {"gain.k1": g.gain(SPECS["gain.k1"].default),
            "filter.command_time_constant": g.time(SPECS["filter.command_time_constant"].default),
            "filter.yaw_time_constant": SPECS["filter.yaw_time_constant"].default
            * g.heading_time_constant / g.reference_time_constant,
            "nn.input_scale_distance": 20.0 * length, "nn.input_scale_cbar": g.speed(30.0),
            "limits.distance_min": SPECS["limits.distance_min"].default * length,
            "limits.speed_max": cls.follower_max_speed(),
            "limits.yaw_rate_max": cls.follower_max_yaw_rate(),
            "limits.speed_hold": HOLD_FRACTION * cls.max_speed,
            "limits.reverse_speed": cls.max_reverse_speed, "slot.path_lead": 0.5 * spacing,
            "estimator.position_noise": noise[0], "estimator.yaw_noise": noise[1],
            "estimator.noise_floor_position": noise[0], "estimator.noise_floor_yaw": noise[1],
            "estimator.along_heading": True, "estimator.speed_max": cls.max_speed,
            "estimator.reverse_max": cls.max_reverse_speed,
            "estimator.yaw_rate_max": cls.max_yaw_rate,
            "estimator.position_density": g.speed(SPECS["estimator.position_density"].default)}

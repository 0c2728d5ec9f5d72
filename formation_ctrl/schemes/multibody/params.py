"""Parameters of the multibody follower (:data:`PARAMETERS`: ROS parameters of the follower
node, ``runtime`` where a parameter update may change them) and their consistency checks.
"""

from __future__ import annotations

from typing import Any

from formation_ctrl.params import ParameterError, ParamSpec
from formation_ctrl.schemes.multibody.car import DesignModel

VARIANTS = ("underactuated", "fully_actuated")
LATERAL_LAWS = ("exact", "steady_state")
FEEDFORWARD = ("estimate", "truth", "truth_no_accel")

_VEHICLE = DesignModel()
PARAMETERS: list[ParamSpec] = [
    ParamSpec("variant", "underactuated", "follower model: underactuated car (F_x, delta) or "
              "fully actuated body (X, Y, N)", choices=VARIANTS),
    ParamSpec("dt", 0.01, "control step (s); also the leader-truth integration step", 1e-4, 1.0),
    ParamSpec("control_start", 0.0, "scenario time (s) of the first control step; before it the "
              "follower only feeds its estimators and holds speed", -1e6, 1e6),
    ParamSpec("initial_speed", -1.0, "own surge speed at the first sample (m/s, odometer); < 0: "
              "unknown (first command holds resistance at u = 0)", -1.0, 100.0),
    ParamSpec("spec.reference", "leader", "name of the leader vehicle"),
    ParamSpec("spec.offset", [-10.0, 0.0, 0.0], "commanded offset l_c of P in the leader's body "
              "frame [x fwd, y left, z] (m); z ignored", -1e3, 1e3, length=3, runtime=True),
    ParamSpec("gains.kp", 1.0, "Baumgarte K_p (1/s^2)", 1e-6, 1e4, runtime=True),
    ParamSpec("gains.kd", 2.0, "Baumgarte K_d (1/s)", 1e-6, 1e3, runtime=True),
    ParamSpec("filter.omega_c", 1.0, "command-filter bandwidth omega_c (rad/s); 0: no filter "
              "(l = l_c)", 0.0, 100.0, runtime=True),
    ParamSpec("lookahead", 0.0, "ell: constrained point ahead of the CG (m); must be > -l_r and "
              "> -I_z/(m l_f)", -10.0, 20.0),
    ParamSpec("lateral_law", "exact", "car lateral inversion: exact LPV front-tyre inversion "
              "(§6.2) or steady-state LPV gain (§6.4, comparison)", choices=LATERAL_LAWS, runtime=True),
    ParamSpec("zoh_compensation", True, "aim the held command at the middle of [t, t + dt] "
              "(model-based half-step prediction); removes the O(dt) hold bias"),
    ParamSpec("leader_feedforward", "estimate", "leader velocity/acceleration: own Kalman "
              "estimate from poses, or (baseline) the truth with/without acceleration",
              choices=FEEDFORWARD),
    ParamSpec("vehicle.m", _VEHICLE.m, "design mass (kg)", 1.0, 1e5),
    ParamSpec("vehicle.iz", _VEHICLE.iz, "design yaw inertia (kg m^2)", 1.0, 1e6),
    ParamSpec("vehicle.lf", _VEHICLE.lf, "CG to front axle (m)", 0.05, 10.0),
    ParamSpec("vehicle.lr", _VEHICLE.lr, "CG to rear axle (m)", 0.05, 10.0),
    ParamSpec("vehicle.cf", _VEHICLE.cf, "front axle cornering stiffness (N/rad)", 1.0, 1e7),
    ParamSpec("vehicle.cr", _VEHICLE.cr, "rear axle cornering stiffness (N/rad)", 1.0, 1e7),
    ParamSpec("vehicle.ca", _VEHICLE.ca, "aerodynamic drag coefficient 1/2 rho C_d A (N s^2/m^2)",
              0.0, 100.0),
    ParamSpec("vehicle.fr", _VEHICLE.fr, "rolling-resistance coefficient", 0.0, 1.0),
    ParamSpec("vehicle.g", _VEHICLE.g, "gravity (m/s^2)", 0.1, 100.0),
    ParamSpec("limits.delta_max", 0.5, "steering angle limit |delta| (rad)", 0.0, 1.5, runtime=True),
    ParamSpec("limits.delta_rate_max", 1.0, "steering rate limit |delta'| (rad/s)", 0.0, 100.0, runtime=True),
    ParamSpec("limits.accel_min", -8.0, "lower limit of a_x = F_x/m (m/s^2)", -50.0, 0.0, runtime=True),
    ParamSpec("limits.accel_max", 5.0, "upper limit of a_x = F_x/m (m/s^2)", 0.0, 50.0, runtime=True),
    ParamSpec("limits.u_min", 5.0, "speed floor of the LPV scheduling (m/s)", 0.1, 100.0, runtime=True),
    ParamSpec("estimator.position_noise", 0.01, "leader KF: position measurement std (m)", 1e-9, 10.0),
    ParamSpec("estimator.yaw_noise", 0.001, "leader KF: yaw measurement std (rad)", 1e-12, 1.0),
    ParamSpec("estimator.snap_density", 30.0, "leader KF: white-snap density (m/s^4/sqrt(Hz))",
              1e-6, 1e6),
    ParamSpec("estimator.yaw_snap_density", 3.0, "leader KF: yaw white-snap density "
              "(rad/s^4/sqrt(Hz))", 1e-6, 1e6),
    ParamSpec("estimator.adaptive_noise", True, "leader KF: estimate the pose noise from the "
              "stream (the noise parameters are then its start value)"),
    ParamSpec("leader.speed_mean", 30.0, "truth baseline: leader speed programme mean (m/s)", 0.0, 100.0),
    ParamSpec("leader.speed_amplitude", 5.0, "truth baseline: u_L = mean - amplitude cos(2 pi t/T) "
              "(m/s)", -100.0, 100.0),
    ParamSpec("leader.speed_period", 20.0, "truth baseline: speed programme period T (s)", 1e-3, 1e6),
    ParamSpec("leader.steer_t0", [2.0, 12.0], "truth baseline: steering pulse starts (s)"),
    ParamSpec("leader.steer_t1", [12.0, 22.0], "truth baseline: steering pulse ends (s)"),
    ParamSpec("leader.steer_amplitude", [-0.03, 0.02], "truth baseline: sin^2 pulse amplitudes (rad)"),
    ParamSpec("leader.substeps", 2, "truth baseline: RK4 sub-steps per dt (as the world)", 1, 1000),
]


def check_consistency(p: dict[str, Any]) -> None:
    """Refuse values that are each in range but do not fit together.

    Raises:
        ParameterError: naming the parameters.
    """
    model = model_from(p)
    ell = p["lookahead"]
    if p["variant"] == "underactuated" and not (ell > -model.lr and ell > -model.iz / (model.m * model.lf)):
        raise ParameterError(f"parameter 'lookahead': {ell} makes the zero dynamics unstable "
                             f"(need > {-min(model.lr, model.iz / (model.m * model.lf)):.3f} m)")
    if p["limits.accel_min"] >= p["limits.accel_max"]:
        raise ParameterError("parameter 'limits.accel_min' must be < 'limits.accel_max'")
    if not (len(p["leader.steer_t0"]) == len(p["leader.steer_t1"]) == len(p["leader.steer_amplitude"])):
        raise ParameterError("parameters 'leader.steer_t0/t1/amplitude' need equal lengths")


def model_from(p: dict[str, Any]) -> DesignModel:
    """The design model of validated parameters (``vehicle.*``)."""
    return DesignModel(**{k: p[f"vehicle.{k}"] for k in ("m", "iz", "lf", "lr", "cf", "cr", "ca", "fr", "g")})

# Parameters of the follower node f3 of the V-shape scenario (real time), for running it by hand:
#   .venv/bin/follower --ros-args -r __ns:=/f3 -r __node:=follower \
#       --params-file formation_ctrl/config/follower_v_shape_f3.yaml
# (on a ROS 2 install: ros2 run formation_ctrl follower --ros-args ...).
# formation-run writes one such file per follower from the scenario; every name is documented in
# the node's parameter descriptors (formation_ctrl/schemes/nn_leader_follower/controller.py PARAMETERS).
/f3/follower:
  ros__parameters:
    command_kind: twist
    dt: 0.01
    estimator.adaptive_noise: true
    estimator.position_density: 10.0
    estimator.position_noise: 0.01
    estimator.position_order: 4
    estimator.yaw_density: 0.1
    estimator.yaw_noise: 0.002
    estimator.yaw_order: 3
    feedforward.heading_rate: true
    feedforward.leader: true
    feedforward.mid_step: true
    filter.command_time_constant: 0.5
    filter.heading_correction: 0.3
    filter.yaw_time_constant: 0.1
    gain.k1: 3.0
    gain.k2: 0.001
    gain.k3: 0.001
    law: nn
    limits.distance_min: 0.5
    limits.speed_hold: 1.0e-06
    limits.speed_max: 60.0
    limits.speed_min: 0.0
    limits.yaw_rate_max: 1.0
    nn.F: 0.5
    nn.G: 10.0
    nn.freeze_on_saturation: false
    nn.hidden: 10
    nn.init: uniform
    nn.init_range: 0.1
    nn.input_scale_cbar: 30.0
    nn.input_scale_distance: 20.0
    nn.kV: 0.1
    nn.kW: 0.1
    nn.modification: sigma
    nn.seed: 0
    nn.weight_bound_V: 100.0
    nn.weight_bound_W: 100.0
    preinit.time: 0.5
    preset: precise
    qos_reliability: reliable
    references:
    - leader
    scheme: nn_leader_follower
    spec.bearing: 0.3197323422364007
    spec.distance: 15.74785538942102
    spec.reference: leader
    sync: latest
    t_start: -0.5
    use_sim_time: true
    vehicle: f3

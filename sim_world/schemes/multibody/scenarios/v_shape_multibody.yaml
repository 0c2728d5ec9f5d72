name: v_shape_multibody
scheme: multibody
description: >
  V-shape of three dynamic single-track cars behind a leader at 25-35 m/s (seed 000 section 5.3,
  spec MULTIBODY_CONSTRAINT_FORMATION section 7). The followers are underactuated cars (F_x,
  steering); preset fully_actuated swaps in free-force bodies. The follower sees only poses and
  estimates the leader's velocity/acceleration itself; presets *_truth feed the true leader
  state (comparison baseline). 1 s pre-init (t < 0): everybody drives straight, estimators warm up.
dt: 0.01
t_start: -1.0
t_end: 25.0

world:
  substeps: 2            # RK4 at 200 Hz

vehicle:                 # nominal/design car (spec section 3.4)
  m: 1500.0
  iz: 2500.0
  lf: 1.2
  lr: 1.5
  cf: 80000.0
  cr: 100000.0
  ca: 0.40
  fr: 0.015

plant:                   # follower plants (robustness perturbations; nominal = linear model)
  tyre: linear
  cf_scale: 1.0
  cr_scale: 1.0
  steer_lag: 0.0

leader:
  name: leader
  speed: {mean: 30.0, amplitude: 5.0, period: 20.0}     # u_L = 30 - 5 cos(2 pi t / 20) m/s
  steering:                                             # sin^2 pulses (rad)
    - {t0: 2.0, t1: 12.0, amplitude: -0.030}
    - {t0: 12.0, t1: 22.0, amplitude: 0.020}

followers:               # offset: slot in the leader frame (m); initial_error at t = 0 (m)
  - {name: f1, offset: [-10.0, 0.0], initial_error: [-3.0, 1.5], initial_speed: 27.0}
  - {name: f2, offset: [-14.949747, 4.949747], initial_error: [-2.0, 2.0], initial_speed: 25.0}
  - {name: f3, offset: [-14.949747, -4.949747], initial_error: [1.0, -3.0], initial_speed: 24.0}

controller:              # formation_ctrl.multibody.PARAMETERS (every follower)
  variant: underactuated
  gains: {kp: 1.0, kd: 2.0}
  filter: {omega_c: 1.0}
  lookahead: 0.0
  lateral_law: exact
  leader_feedforward: estimate

default_preset: underactuated
presets:                 # controller overrides; every preset names its variant
  underactuated: {variant: underactuated}
  underactuated_truth: {variant: underactuated, leader_feedforward: truth}
  underactuated_no_accel: {variant: underactuated, leader_feedforward: truth_no_accel}
  underactuated_lookahead5: {variant: underactuated, lookahead: 5.0}
  underactuated_steady_state_map: {variant: underactuated, lateral_law: steady_state}
  fully_actuated: {variant: fully_actuated}
  fully_actuated_truth: {variant: fully_actuated, leader_feedforward: truth}
  fully_actuated_no_accel: {variant: fully_actuated, leader_feedforward: truth_no_accel}

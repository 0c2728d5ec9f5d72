# Line abreast of four unicycles behind a slow car by distributed consensus (Robotarium-style
# comparison baseline; formation_ctrl/schemes/consensus).
name: consensus_line
scheme: consensus
description: >-
  Four kinematic unicycle followers keep a line abreast 2 m behind a single-track car (1 m/s)
  that drives straight, turns gently left (steering 0.15 rad, yaw rate about 0.06 rad/s) from
  t = 4 s and straightens again from t = 12 s. Each follower hears the leader and its line
  neighbours (chain graph) and steers its projected point (0.2 m ahead) by single-integrator
  consensus with a leader-tracking term and the leader's estimated velocity as feed-forward.
dt: 0.02          # s, control step and world step
t_start: 0.0      # s
t_end: 20.0       # s

leader:
  name: leader
  initial: {x: 0.0, y: 0.0, psi: 0.0, u: 1.0}     # at t = 0 (m, m, rad, m/s)
  integration_step: 0.001                         # s, RK4
  steering_rate:                                  # rad/s road-wheel steering rate
    - {start: 4.0, end: 6.0, value: 0.1, edge: 0.5}     # delta -> +0.15 rad (left curve)
    - {start: 12.0, end: 14.0, value: -0.1, edge: 0.5}  # delta -> 0 (straight)

graph: chain        # f1 - f2 - f3 - f4: each follower hears its neighbours in the line

followers:          # offset: slot in the leader's body frame (m, x forward, y left);
                    # initial: start in the leader's axes (m) and yaw relative to it (rad)
  - {name: f1, offset: [-2.0, 2.25], initial: {x: -3.5, y: 3.5, heading: 0.4}}
  - {name: f2, offset: [-2.0, 0.75], initial: {x: -4.0, y: 0.5, heading: -0.3}}
  - {name: f3, offset: [-2.0, -0.75], initial: {x: -2.5, y: -1.5, heading: 0.2}}
  - {name: f4, offset: [-2.0, -2.25], initial: {x: -5.0, y: -3.0, heading: -0.5}}

controller:
  overrides: {}     # formation_ctrl.schemes.consensus.controller.PARAMETERS names, every follower

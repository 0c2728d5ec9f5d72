# V formation behind a maneuvering car (seed 000 §5.2.3; spec NN_ADAPTIVE_LEADER_FOLLOWER §10-§11).
name: v_shape
scheme: nn_leader_follower
description: >-
  Three kinematic unicycle followers keep a V (f1 10 m behind the leader, f2/f3 7 m behind f1 on
  the 45 deg rear diagonals) behind a single-track car with Pacejka tyres that accelerates
  25 -> 34.9 m/s through a right turn and a counter-turn, then decelerates to 27.1 m/s and drives
  straight from t = 21 s. NN adaptive leader-follower control; 0.5 s closed-loop NN warm-up on a
  straight line before t = 0.
dt: 0.01          # s, control step Ts and world step
t_start: -0.5     # s, NN pre-initialisation (leader straight at u(0), f_d frozen)
t_end: 25.0       # s

leader:
  name: leader
  initial: {x: 0.0, y: 0.0, psi: 0.0, u: 25.0}     # at t = 0 (m, m, rad, m/s)
  integration_step: 0.001                          # s, RK4
  vehicle:
    mass: 1500.0                       # kg
    yaw_inertia: 2500.0                # kg m^2
    lf: 1.2                            # m
    lr: 1.4                            # m
    mu: 1.0
    cornering_stiffness_front: 1.0e+5  # N/rad
    cornering_stiffness_rear: 1.2e+5   # N/rad
    pacejka_C: 1.3
    pacejka_E: -0.5
    gravity: 9.81                      # m/s^2
  surge_acceleration:                  # m/s^2, raised-cosine edges inside [start, end]
    - {start: 2.0, end: 8.0, value: 1.8, edge: 0.5}     # 25 -> 34.9 m/s
    - {start: 14.0, end: 21.0, value: -1.2, edge: 0.5}  # 34.9 -> 27.1 m/s
  steering_rate:                       # rad/s road-wheel steering rate
    - {start: 3.0, end: 4.0, value: -0.021, edge: 0.1}  # delta -> -1.08 deg (right turn)
    - {start: 8.0, end: 9.0, value: 0.031, edge: 0.1}   # delta -> +0.52 deg (counter-turn)
    - {start: 14.0, end: 15.0, value: -0.010, edge: 0.1}  # delta -> 0 (straight)

formation:
  type: v_shape     # followers in order: behind, rear-left (phi < 0), rear-right (phi > 0)
  d1: 10.0          # m, f1 straight behind the leader
  d2: 7.0           # m, f2/f3 from f1 on the 45 deg rear diagonals

followers:          # initial positions in leader axes at t_start (m), pointing at the leader
  - {name: f1, initial: {x: -14.0, y: 0.0, heading: at_leader}}
  - {name: f2, initial: {x: -22.0, y: 14.0, heading: at_leader}}
  - {name: f3, initial: {x: -22.0, y: -14.0, heading: at_leader}}

controller:
  preset: precise      # literal | engineered | precise | true_delta | no_nn
  overrides: {}        # formation_ctrl.nn_adaptive.PARAMETERS names applied to every follower

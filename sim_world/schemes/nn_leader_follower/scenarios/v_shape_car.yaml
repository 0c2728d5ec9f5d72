# V formation of road cars behind a car in town traffic.
name: v_shape_car
scheme: nn_leader_follower
vehicle_class: car          # limits, safe stop, health bounds and gains of every follower
description: >-
  Three car followers (kinematic unicycles with the car class's limits) keep a V (f1 10 m
  behind the leader, f2/f3 7 m behind f1 on the 45 deg rear diagonals) behind the car model
  leader: from rest to 15 m/s on a gentle curve (the class's 'start_from_rest' regime, 10 Hz
  poses). NN adaptive leader-follower control, gains scaled to the class; 0.5 s warm-up behind
  the standing leader.
dt: 0.02          # s
t_start: -0.5     # s, NN pre-initialisation at the leader's speed at t = 0 (at rest)
t_end: 30.0       # s

leader:
  name: leader
  regime: start_from_rest
  initial: {x: 0.0, y: 0.0, psi: 0.0}

formation:
  type: v_shape
  d1: 10.0
  d2: 7.0

followers:          # at their slots, at rest, facing the leader's heading
  - {name: f1, initial: {x: -10.0, y: 0.0, heading: 0.0}}
  - {name: f2, initial: {x: -14.95, y: 4.95, heading: 0.0}}
  - {name: f3, initial: {x: -14.95, y: -4.95, heading: 0.0}}

controller:
  preset: precise
  overrides: {nn.F: 0.0, nn.G: 0.0}   # adaptation off: the leader's estimated motion fed forward (the NN winds up behind the class's leaders)

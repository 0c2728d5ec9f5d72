# V formation of differential-drive robots (TurtleBot class) behind a nav2-driven robot.
name: v_shape_diff_drive
scheme: nn_leader_follower
vehicle_class: diff_drive   # limits, safe stop, health bounds and gains of every follower
description: >-
  Three differential-drive followers keep a V (f1 1.0 m behind the leader, f2/f3 0.7 m behind
  f1 on the 45 deg rear diagonals) behind the diff_drive model leader: it stands 3 s, then accelerates
  to 0.5 m/s on a gentle curve (the class's 'start_from_rest' regime, 50 Hz poses; the other
  regimes: formation-run --leader-bag, docs/vehicle_classes.md). NN adaptive
  leader-follower control, gains scaled to the class; 0.5 s warm-up behind the standing leader.
dt: 0.02          # s, control step and world step (50 Hz: the class's fastest odometry)
t_start: -0.5     # s, NN pre-initialisation at the leader's speed at t = 0 (at rest)
t_end: 30.0       # s

leader:
  name: leader
  regime: start_from_rest                         # the class's model leader
  initial: {x: 0.0, y: 0.0, psi: 0.0}             # at t = 0 (m, m, rad)

formation:
  type: v_shape     # followers in order: behind, rear-left, rear-right
  d1: 1.0           # m, f1 straight behind the leader
  d2: 0.7           # m, f2/f3 from f1 on the 45 deg rear diagonals

followers:          # at their slots, at rest, facing the leader's heading
  - {name: f1, initial: {x: -1.0, y: 0.0, heading: 0.0}}
  - {name: f2, initial: {x: -1.495, y: 0.495, heading: 0.0}}
  - {name: f3, initial: {x: -1.495, y: -0.495, heading: 0.0}}

controller:
  preset: precise
  overrides:
    nn.F: 0.0         # adaptation off: the leader's estimated motion fed forward (the NN winds up behind the class's leaders)
    nn.G: 0.0
    slot.kind: path   # slots on the leader's travelled path: a robot turning in place leaves them standing (a rigid slot 1.5 m behind sweeps at 1.5 m/s)

# A V of three diff-drive robots on path slots behind a TurtleBot-class leader (consensus scheme,
# slot.kind path): the scenario of the README's recorded-leader figure, run behind a recording:
#   .venv/bin/formation-run docs/figures/recorded_leader/v_path_diff_drive.yaml \
#       --leader-bag bags/dd_drive --leader-topic /odom
# Without --leader-bag its own leader is a slow model car (the section below).
name: v_path_diff_drive
scheme: consensus
description: >-
  Three unicycle followers with diff_drive limits (0.925 m/s, 1.85 rad/s) hold a V on the
  leader's travelled path: f1 1.0 m behind, f2 / f3 1.5 m behind and 0.5 m to either side.
dt: 0.02          # s, 50 Hz (the class's fastest pose rate)
t_start: 0.0
t_end: 60.0

leader:
  name: leader
  initial: {x: 0.0, y: 0.0, psi: 0.0, u: 0.3}
  integration_step: 0.001
  steering_rate: []

graph: chain

followers:
  - {name: f1, offset: [-1.0, 0.0], initial: {x: -1.0, y: 0.0}}
  - {name: f2, offset: [-1.5, 0.5], initial: {x: -1.5, y: 0.5}}
  - {name: f3, offset: [-1.5, -0.5], initial: {x: -1.5, y: -0.5}}

controller:
  overrides:
    slot.kind: path
    limits.speed: 0.925
    limits.yaw_rate: 1.85
    gain.leader: 1.0

# Line abreast of four differential-drive robots behind a nav2-driven robot, by consensus.
name: consensus_line_diff_drive
scheme: consensus
vehicle_class: diff_drive   # limits, safe stop, health bounds and gains of every follower
description: >-
  Four differential-drive followers keep a line abreast 1.0 m behind the diff_drive model
  leader (0.5 m apart: slots at y = +-0.25, +-0.75 m), chain graph; the leader drives the
  class's 'drive' regime (from rest, curve, 90 deg corner at 0.5 m/s, stop, standing, turn in
  place, creep, backing up, stop-and-go; 50 Hz poses). Gains scaled to the class.
dt: 0.02          # s
t_start: 0.0      # s
t_end: 60.0       # s

leader:
  name: leader
  regime: drive
  initial: {x: 0.0, y: 0.0, psi: 0.0}

graph: chain

followers:          # offset: slot in the leader's body frame (m); initial: at the slot, at rest
  - {name: f1, offset: [-1.0, 0.75], initial: {x: -1.0, y: 0.75, heading: 0.0}}
  - {name: f2, offset: [-1.0, 0.25], initial: {x: -1.0, y: 0.25, heading: 0.0}}
  - {name: f3, offset: [-1.0, -0.25], initial: {x: -1.0, y: -0.25, heading: 0.0}}
  - {name: f4, offset: [-1.0, -0.75], initial: {x: -1.0, y: -0.75, heading: 0.0}}

controller:
  overrides: {}

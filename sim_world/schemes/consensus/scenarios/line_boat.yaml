# Line of four boats 10 m apart behind a survey boat, by consensus.
name: line_boat
scheme: consensus
vehicle_class: boat         # limits, safe stop, health bounds and gains of every follower
description: >-
  Four boat followers (kinematic unicycles with the boat class's limits) keep a line abreast
  10 m behind the boat model leader, 10 m apart (slots at y = +-5, +-15 m), chain graph; the
  leader drives the class's 'start_from_rest' regime (stands 3 s, then to 3 m/s on a gentle
  curve; 1 Hz GNSS poses). Gains scaled to the class.
dt: 0.05          # s
t_start: 0.0      # s
t_end: 60.0       # s

leader:
  name: leader
  regime: start_from_rest
  initial: {x: 0.0, y: 0.0, psi: 0.0}

graph: chain

followers:          # offset: slot in the leader's body frame (m); initial: at the slot, at rest
  - {name: f1, offset: [-10.0, 15.0], initial: {x: -10.0, y: 15.0, heading: 0.0}}
  - {name: f2, offset: [-10.0, 5.0], initial: {x: -10.0, y: 5.0, heading: 0.0}}
  - {name: f3, offset: [-10.0, -5.0], initial: {x: -10.0, y: -5.0, heading: 0.0}}
  - {name: f4, offset: [-10.0, -15.0], initial: {x: -10.0, y: -15.0, heading: 0.0}}

controller:
  overrides: {}

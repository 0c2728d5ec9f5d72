name: hexagon_3d
scheme: virtual_leader
description: >-
  3-D variant of seed 001 (spec VIRTUAL_LEADER_FORMATION §7, §8.7): six kinematic UUVs (z up) form a
  regular octahedron of circumradius 10 m centred on VL1 (slots d = 10 m, theta of the hexagon,
  elevation +-35.26 deg alternating). VL1 descends at 0.02 rad; VL2 stays level with it.
  Default preset: rigid VS (t < 0.1 m at 17.6 s, < 0.01 m at 22.7 s).
dt: 0.01
t_start: 0.0
t_end: 60.0
dimension: 3
virtual_leaders:
  motion: rigid
  vl1:
    position: [-10.0, -20.0, -10.0]
    heading: 1.5707963267948966
    pitch: -0.02                 # flight-path angle, nose-up positive (descends)
    speed: 1.0
    yaw_rate: {bias: 0.0, amplitude: 0.05, frequency: 0.1, phase: 0.0}
  vl2:
    position: [0.0, -20.0, -10.0]
    heading: 1.5707963267948966
    speed: 2.0
  baumgarte: [1.0, 2.0]
  kappa: 1.0
controller:
  omega_n: 0.5                   # J = 0.25 I, K = 1.0 I
  zeta: 1.0
  inverse_eps: 0.05
  limits: {pitch: 1.3, cos_min: 0.05}
followers:
  x: [10.0, -13.0, 12.0, 4.0, 32.0, 23.0]
  y: [-48.0, -56.0, -56.0, -37.0, -48.0, -32.0]
  z: [-2.0, -4.0, -6.0, -8.0, -10.0, -12.0]
  heading: [-1.5707963267948966, 1.2, -0.7, 1.2, 2.2, 0.6]
  pitch: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  speed: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  distance: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  bearing_deg: [30.0, 90.0, 150.0, -150.0, -90.0, -30.0]
  elevation_deg: [35.26438968275466, -35.26438968275466, 35.26438968275466,
                  -35.26438968275466, 35.26438968275466, -35.26438968275466]
default_preset: rigid
presets:
  rigid: {}
  literal: {virtual_leaders.motion: literal, virtual_leaders.vl1.yaw_rate.amplitude: 0.1}

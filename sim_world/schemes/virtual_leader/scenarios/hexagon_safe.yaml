name: hexagon_safe
scheme: virtual_leader
description: >-
  The seed 001 hexagon (scenario hexagon, spec VIRTUAL_LEADER_FORMATION §7) with decentralized
  collision avoidance: every USV senses the others within 20 m with its own range sensor (body
  frame, 2 cm noise, 5 % dropout) and runs the CBF safety filter (formation_ctrl.safety,
  d_s = 2.5 m = 2 m + 0.5 m margin) on its formation command. Same presets as hexagon; the
  filter matters most in literal_P / rigid_P (unfiltered V1-V5 at 0.39 m) and rigid_C (0.71 m).
dt: 0.01
t_start: 0.0
t_end: 60.0
dimension: 2
virtual_leaders:
  motion: literal                # literal (§6.1) | rigid (§6.2)
  vl1:
    position: [-10.0, -20.0]
    heading: 1.5707963267948966  # pi/2 [R-6]
    speed: 1.0
    yaw_rate: {bias: 0.0, amplitude: 0.1, frequency: 0.1, phase: 0.0}   # [R-7]
  vl2:
    position: [0.0, -20.0]
    heading: 1.5707963267948966  # pi/2, g'(0) = 0 [R-6]
    speed: 2.0
  baumgarte: [1.0, 2.0]          # k_b0, k_b1 of rule (21)
  kappa: 1.0                     # rigid VS: phi_B' = kappa r_1v
controller:
  law: cartesian                 # cartesian (Law C) | polar (Law P)
  omega_n: 0.5                   # k0 = omega_n^2, k1 = 2 zeta omega_n [R-9]
  zeta: 1.0
  inverse_eps: 0.05              # m/s; below the literal VS's minimum desired speed 0.068 m/s
  rho_min: 0.5                   # Law P: Law C fallback within 0.5 m of VL1
followers:                       # Table 1 (x0, y0, psi0, u0) and Table 2 (d, theta)
  x: [10.0, -13.0, 12.0, 4.0, 32.0, 23.0]
  y: [-48.0, -56.0, -56.0, -37.0, -48.0, -32.0]
  heading: [-1.5707963267948966, 1.2, -0.7, 1.2, 2.2, 0.6]   # psi_1 = -pi/2 [R-4], +1.2 [R-5]
  speed: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  distance: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  bearing_deg: [30.0, 90.0, 150.0, -150.0, -90.0, -30.0]    # [R-3]
default_preset: literal_C
presets:
  literal_C: {}
  literal_P: {controller.law: polar}
  rigid_C: {virtual_leaders.motion: rigid, virtual_leaders.vl1.yaw_rate.amplitude: 0.05,
            controller.inverse_eps: 0.2}
  rigid_P: {virtual_leaders.motion: rigid, virtual_leaders.vl1.yaw_rate.amplitude: 0.05,
            controller.law: polar, controller.inverse_eps: 0.2}
safety:                          # formation_ctrl.safety (safety.* parameters of every follower)
  enabled: true
  distance: 2.5                  # m: 2 m required + 0.5 m margin (noise, sampling, tracking lag)
  gamma: 4.0                     # 1/s: poles of h'' + 2 g h' + g^2 h >= 0
  share: 0.5                     # reciprocal: every vehicle enforces half of each pair constraint
  solver: auto                   # closed form for one active constraint, Clarabel QP for several
sensing:                         # sim_world.range_sensor, one per vehicle
  radius: 20.0                   # m
  noise_std: 0.02                # m per body axis
  dropout: 0.05                  # probability a detection is lost
  seed: 1

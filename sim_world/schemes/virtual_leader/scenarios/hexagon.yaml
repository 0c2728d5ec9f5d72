name: hexagon
scheme: virtual_leader
description: >-
  Seed 001 Tables 1-2 (spec VIRTUAL_LEADER_FORMATION §7): six USVs (speed-state unicycles) form a
  regular hexagon of circumradius 10 m about VL1, steered by two virtual leaders. Default preset:
  seed-literal VS with Law C (spec §8.1 row 1: errors < 0.1 m at 17.7 s, < 0.01 m at 22.7 s).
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

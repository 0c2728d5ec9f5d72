# Vehicle class: a differential-drive ground robot of the TurtleBot class, driven by nav2.
# Copy this file and edit it for your own robot; formation-run --vehicle-class FILE uses it.
# Units: m, s, rad. Every value says where it comes from.
name: diff_drive
description: differential-drive ground robot (TurtleBot class) driven by nav2
max_speed: 0.5                  # m/s: a nav2-driven leader reaches 0.5 m/s (nav2's velocity_smoother default max_velocity x)
max_reverse_speed: 0.05         # m/s: nav2's BackUp behaviour (default behaviour tree: backup_speed 0.05)
min_speed: 0.0                  # m/s: steers at any speed (wheel speeds set the yaw rate directly)
max_acceleration: 2.5           # m/s^2: nav2 velocity_smoother default max_accel x
max_deceleration: 2.5           # m/s^2: nav2 velocity_smoother default max_decel x
max_yaw_rate: 1.0               # rad/s: a nav2-driven leader turns at up to 1 rad/s
max_yaw_acceleration: 3.2       # rad/s^2: nav2 velocity_smoother default max_accel theta
min_turn_radius: 0.0            # m: a differential drive turns in place
max_lateral_acceleration: 0.3   # m/s^2: nav2 Regulated Pure Pursuit slows below 0.5 m/s on curves tighter than 0.9 m (u r <= 0.28); the 1 rad/s is turning in place
footprint_radius: 0.15          # m: the 0.3 m footprint of a TurtleBot-class robot (a TurtleBot 4 is 0.34 m across)
pose_rate: [20.0, 50.0]         # Hz: wheel odometry / EKF of such robots publishes at 20-50 Hz
pose_noise_position: 0.02       # m: localisation noise (AMCL-like), per axis
pose_noise_yaw: 0.01            # rad: heading noise
follower_headroom: 1.85         # followers 0.925 m/s, 1.85 rad/s: the outer slot of the default V on the leader's path needs 0.80 m/s (0.5 m/s + 0.495 m x 0.6 rad/s), plus 15 % to catch up
spacing: 1.0                    # m: f1 1.0 m behind the leader (v_shape_diff_drive)
diagonal_spacing: 0.7           # m: f2/f3 0.7 m behind f1 on the 45 deg diagonals
turns_in_place: true
stands_still: true

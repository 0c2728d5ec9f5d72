# Vehicle class: a road car in town traffic (ground-truth or RTK poses at 10 Hz).
# Copy this file and edit it for your own vehicle; formation-run --vehicle-class FILE uses it.
# Units: m, s, rad. Every value says where it comes from.
name: car
description: road car in town traffic (front-wheel steering, stops, 90 deg corners)
max_speed: 15.0                 # m/s: 54 km/h, above a 50 km/h town limit (a recorded town drive: 12.9 m/s top, 8.2 median)
max_reverse_speed: 2.0          # m/s: parking manoeuvres, about 7 km/h
min_speed: 0.0                  # m/s: creeps in traffic, steers at any speed while rolling
max_acceleration: 2.5           # m/s^2: brisk town driving (0-100 km/h in 11 s)
max_deceleration: 4.0           # m/s^2: firm service braking (comfortable <= 3, emergency 8-9)
max_yaw_rate: 0.8               # rad/s: a 90 deg town corner at 5 m/s on a 6-8 m radius turns at 0.6-0.8 rad/s
max_yaw_acceleration: 1.0       # rad/s^2: steering wheel at ~1 turn/s (road wheel ~0.4 rad/s) at 5 m/s, 2.7 m wheelbase: u delta_dot / L = 0.7
min_turn_radius: 5.0            # m: a compact car's 10-11 m turning circle
max_lateral_acceleration: 4.0   # m/s^2: normal driving stays below 0.4 g (tyres hold ~0.9 g)
footprint_radius: 2.5           # m: the disc around a 4.6 m x 1.8 m car
pose_rate: [10.0, 10.0]         # Hz: ground-truth / RTK-INS poses of a recorded drive at 10 Hz
pose_noise_position: 0.02       # m: RTK GNSS, per axis
pose_noise_yaw: 0.01            # rad: INS heading
follower_headroom: 1.3          # followers 19.5 m/s, 1.04 rad/s: the outer slot of the default V on the leader's path needs 16.3 m/s at top speed (15 + 4.95 m x 0.27 rad/s), plus 15 %
spacing: 10.0                   # m: f1 10 m behind the leader (v_shape_car)
diagonal_spacing: 7.0           # m: f2/f3 7 m behind f1 on the 45 deg diagonals
turns_in_place: false
stands_still: true

# Vehicle class: a small surface vessel (5-6 m survey boat / USV) with GNSS at 1-5 Hz.
# Copy this file and edit it for your own vessel; formation-run --vehicle-class FILE uses it.
# Units: m, s, rad. Every value says where it comes from.
name: boat
description: small surface vessel (5-6 m survey boat or USV) with GNSS poses at 1-5 Hz
max_speed: 3.0                  # m/s: about 6 kn, survey speed of such a boat
max_reverse_speed: 0.0          # m/s: does not back up under way (astern thrust only to stop)
min_speed: 0.5                  # m/s: steerage way; slower, the rudder / thrust vectoring cannot turn it (no turning at standstill)
max_acceleration: 0.3           # m/s^2: thrust over displacement of a small boat (0 -> 3 m/s in 10 s)
max_deceleration: 0.3           # m/s^2: no brakes: hull drag plus astern thrust
max_yaw_rate: 0.15              # rad/s: about 9 deg/s, a slow-yawing hull
max_yaw_acceleration: 0.1       # rad/s^2: the yaw rate builds up in 1.5 s (hull inertia)
min_turn_radius: 8.0            # m: about 1.5 hull lengths
max_lateral_acceleration: 0.5   # m/s^2: a displacement hull skids / heels beyond ~0.05 g
footprint_radius: 3.0           # m: the disc around a 6 m hull
pose_rate: [1.0, 5.0]           # Hz: GNSS receivers report at 1-5 Hz
pose_noise_position: 0.02       # m: RTK GNSS, per axis
pose_noise_yaw: 0.01            # rad: dual-antenna GNSS heading
follower_headroom: 1.45         # followers 4.35 m/s, 0.22 rad/s: the outer slot of the default V on the leader's path needs 3.74 m/s (3 + 4.95 m x 0.15 rad/s), plus 15 %
spacing: 10.0                   # m: boats 10 m apart in a line (line_boat)
diagonal_spacing: 7.0           # m: f2/f3 7 m behind f1 on the 45 deg diagonals of a V
turns_in_place: false
stands_still: true

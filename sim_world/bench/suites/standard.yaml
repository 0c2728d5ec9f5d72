# formation-bench standard suite: every shipped scheme on the seeds' tasks, under disturbances,
# at run-time formation changes and behind synthetic recordings of real-vehicle regimes.
# Copy it and extend it (format: sim_world/bench/suite.py); cite it by name and version.
name: standard
version: 2
description: >-
  The seeds' tasks at their full length; the V of unicycles (v_shape, 15 s) and the line of
  unicycles (line, 20 s) under pose noise, a 1-step measurement delay, a delayed lossy link,
  the leader lost for 2 s, a follower restarted, a slot change and a late joiner; the hexagon
  behind a lossy link and with its virtual leaders lost; the line and the V behind synthetic
  leader recordings (diff-drive and car regimes). Two seeds per cell (initial poses drawn
  around the scenario's, 0.3 m / 0.02 rad, where the scheme randomizes them).
seeds: 2
randomize: {initial_pose: {position_std: 0.3, heading_std: 0.02}}
separation: 0.5
sections:
  - name: seeds
    description: the seeds' tasks, undisturbed, full length (hexagons cut to 30-35 s)
    cases:
      - {task: v_shape, window: [15.0, null], gates: {max_error: 0.25, max_settle_time: 20.0},
         limits: {speed: 60.0, yaw_rate: 1.0}}
      - {task: v_shape_cars, window: [15.0, null], gates: {max_error: 0.1}}
      - {task: hexagon, t_end: 30.0, window: [25.0, null],
         gates: {max_error: 0.05, min_separation: 0.5}}
      - {task: hexagon_3d, t_end: 30.0, window: [25.0, null], gates: {max_error: 0.05}}
      - {task: hexagon_safe, t_end: 35.0, window: [30.0, null],
         gates: {max_error: 0.1, min_separation: 2.0}}
      - {task: line, window: [10.0, null], gates: {max_error: 0.3, min_separation: 0.5},
         limits: {speed: 2.0, yaw_rate: 2.0}}
  - name: disturbances
    description: >-
      the V (15 s, window 10-15 s) and the line (20 s, window 10-20 s) under each disturbance;
      the hexagon (30 s) behind a link and without its virtual leaders for 2 s
    cases:
      - {task: v_shape, t_end: 15.0, window: [10.0, null], gates: {max_error: 0.5},
         disturbance: {kind: pose_noise, position_std: 0.02, yaw_std: 0.002}}
      - {task: v_shape, t_end: 15.0, window: [10.0, null], gates: {max_error: 0.5},
         disturbance: {kind: delay, steps: 1}}
      - {task: v_shape, t_end: 15.0, window: [10.0, null], gates: {max_error: 0.5},
         disturbance: {kind: link, down_steps: 5, up_steps: 5, loss: 0.1}}
      - {task: v_shape, t_end: 15.0, window: [10.0, null], gates: {max_error: 0.5},
         disturbance: {kind: leader_lost, t: 6.0, duration: 2.0}}
      - {task: v_shape, t_end: 15.0, window: [10.0, null], gates: {max_error: 0.5},
         disturbance: {kind: follower_restart, follower: 0, t: 6.0, duration: 0.5}}
      - {task: v_shape, t_end: 15.0, window: [10.0, null], gates: {max_error: 0.5},
         disturbance: {kind: slot_change, follower: 0, t: 6.0, scale: 1.2}}
      - {task: v_shape, t_end: 15.0, window: [10.0, null], gates: {max_error: 0.5},
         disturbance: {kind: late_join, follower: -1, t: 3.0}}
      - {task: line, window: [10.0, null], gates: {max_error: 0.3},
         disturbance: {kind: pose_noise, position_std: 0.02, yaw_std: 0.002}}
      - {task: line, window: [10.0, null], gates: {max_error: 0.3},
         disturbance: {kind: delay, steps: 1}}
      - {task: line, window: [10.0, null], gates: {max_error: 0.3},
         disturbance: {kind: link, down_steps: 5, up_steps: 5, loss: 0.1}}
      - {task: line, window: [10.0, null], gates: {max_error: 0.3},
         disturbance: {kind: leader_lost, t: 6.0, duration: 2.0}}
      - {task: line, window: [10.0, null], gates: {max_error: 0.3},
         disturbance: {kind: follower_restart, follower: 0, t: 6.0, duration: 0.5}}
      - {task: line, window: [10.0, null], gates: {max_error: 0.3},
         disturbance: {kind: slot_change, follower: 0, t: 6.0, scale: 1.2}}
      - {task: line, window: [10.0, null], gates: {max_error: 0.3},
         disturbance: {kind: late_join, follower: -1, t: 3.0}}
      - {task: hexagon, t_end: 30.0, window: [25.0, null], gates: {max_error: 0.05},
         disturbance: {kind: link, down_steps: 5, up_steps: 5, loss: 0.1}}
      - {task: hexagon, t_end: 30.0, window: [25.0, null], gates: {max_error: 0.05},
         disturbance: {kind: leader_lost, t: 10.0, duration: 2.0}}
  - name: recorded_leaders
    description: >-
      the line behind synthetic diff-drive recordings (10 Hz, class noise, jittered stamps) and
      the V behind a car's sharp corners; the seeds' gains are not tuned for these regimes
    cases:
      - {task: line, t_end: 16.0, window: [8.0, null], gates: {max_error: 0.5},
         leader_recording: {vehicle_class: diff_drive, regime: start_from_rest, rate: 10.0}}
      - {task: line, t_end: 11.0, window: [3.0, null], gates: {max_error: 0.5},
         leader_recording: {vehicle_class: diff_drive, regime: turn_in_place, rate: 10.0}}
      - {task: line, t_end: 20.0, window: [5.0, null], gates: {max_error: 0.5},
         leader_recording: {vehicle_class: diff_drive, regime: stop_and_go, rate: 10.0}}
      - {task: line, t_end: 12.0, window: [4.0, null], gates: {max_error: 0.5},
         leader_recording: {vehicle_class: diff_drive, regime: corner, rate: 10.0}}
      - {task: v_shape, t_end: 12.0, window: [6.0, null], gates: {max_error: 1.0},
         leader_recording: {vehicle_class: car, regime: corner, rate: 20.0}}
  - name: vehicle_classes
    description: >-
      the class scenarios (formation_ctrl/config/vehicle_classes) behind their model leaders,
      at their full length, gated by the class gates of docs/vehicle_classes.md: no pair closer
      than 0.35 m (diff_drive), 3 m (car), 5 m (boat); the worst slot error in the window at most
      0.3 m, 3 m, 5 m
      (initial poses drawn at a tenth of the suite's spread for the 1 m spacings of diff_drive)
    cases:
      - {task: v_diff_drive, window: [10.0, null], gates: {max_error: 0.3, min_separation: 0.35},
         randomize: {initial_pose: {position_std: 0.03, heading_std: 0.02}}}
      - {task: line_diff_drive, window: [10.0, null],
         gates: {max_error: 0.3, min_separation: 0.35},
         randomize: {initial_pose: {position_std: 0.03, heading_std: 0.02}}}
      - {task: v_car, window: [10.0, null], gates: {max_error: 3.0, min_separation: 3.0}}
      - {task: line_boat, window: [20.0, null], gates: {max_error: 5.0, min_separation: 5.0}}
  - name: own
    description: each task a scheme declares that no case above names (its own scenarios)
    auto: {t_end: 20.0}

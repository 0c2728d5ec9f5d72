# formation-bench quick suite: every shipped scheme on short runs (a smoke test of the benchmark,
# seconds per run; its numbers are not the standard suite's). Copy and extend: see
# sim_world/bench/suite.py for the format.
name: quick
version: 1
description: >-
  Short runs (2-5 s) of each shipped task, one seed, one noisy and one lossy-link case; the
  gates are loose (a transient is still decaying at the end of such short runs).
seeds: 1
randomize: {initial_pose: {position_std: 0.2, heading_std: 0.02}}
separation: 0.5
sections:
  - name: seeds
    description: the seeds' tasks, undisturbed, cut short
    cases:
      - {task: v_shape, t_end: 4.0, window: [3.0, null], gates: {max_error: 5.0}}
      - {task: v_shape_cars, t_end: 2.0, window: [1.0, null], gates: {max_error: 5.0}}
      - {task: hexagon, t_end: 3.0, window: [2.0, null], gates: {min_separation: 0.1}}
      - {task: line, t_end: 5.0, window: [3.0, null], gates: {max_error: 2.0},
         limits: {speed: 2.0, yaw_rate: 2.0}}
  - name: disturbances
    description: the line under pose noise and behind a delayed, lossy link
    cases:
      - {task: line, t_end: 5.0, window: [3.0, null], gates: {max_error: 2.0},
         disturbance: {kind: pose_noise, position_std: 0.02, yaw_std: 0.002}}
      - {task: line, t_end: 5.0, window: [3.0, null], gates: {max_error: 2.0},
         disturbance: {kind: link, down_steps: 2, up_steps: 2, loss: 0.1}}
  - name: own
    description: each task a scheme declares that no case above names (its own scenarios)
    auto: {t_end: 3.0, window: [2.0, null], gates: {min_separation: 0.1}}

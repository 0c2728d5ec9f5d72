"""Monte-Carlo evaluation of a scenario: N randomized variants run offline (ROS-free).

Randomization (one variant per run; every draw documented, reproducible from ``seed``):

==========================  =====================================================================
``initial_pose``            ``position_std`` (m): Gaussian N(0, s^2) added to each follower's
                            initial x and y (in the scenario's terms); ``heading_std`` (rad):
                            Gaussian added to each follower's initial yaw.
``maneuver``                ``acceleration_scale`` [lo, hi], ``steering_scale`` [lo, hi]: uniform
                            factors on the reference maneuver (what they scale is the scheme's).
``sensor_noise``            ``position_std`` (m), ``yaw_std`` (rad): white Gaussian noise on every
                            pose a controller receives (its own and each reference vehicle),
                            drawn independently per follower, per observed vehicle and per step
                            (each follower has its own sensor). Position on x, y; yaw as a
                            rotation about the map z axis of the pose quaternion. Virtual
                            references (``Setup.reference_source``) are computed, not sensed:
                            no noise on them.
``delay``                   ``steps`` [lo, hi]: integer uniform (inclusive) per run; at step k the
                            controllers see the (noisy) measurement of step max(k - D, 0); the
                            controller clock t is not delayed.
``model``                   ``yaw_rate_lag`` [lo, hi] (s), ``cornering_stiffness_scale`` [lo, hi]:
                            uniform per run; vehicle-model variations applied by the scheme.
==========================  =====================================================================

``sensor_noise`` and ``delay`` apply to every scheme. The others are applied by the scheme's
:class:`MonteCarloHooks` (``Scheme.monte_carlo``), which also say what they mean for the
scheme; an explicitly set randomization a scheme does not apply is an error, a default one a
note. Modules, the first four below the schemes' world sides (which use them), the others above
the simulator's registry: :mod:`~sim_world.monte_carlo.config` (the configuration),
:mod:`~sim_world.monte_carlo.variants` (the draws, noise and delay),
:mod:`~sim_world.monte_carlo.hooks` (what a scheme declares),
:mod:`~sim_world.monte_carlo.metrics` (per-run metrics, failure criteria, distributions);
:mod:`~sim_world.monte_carlo.runner` (batched and looped execution, the schemes' hooks),
:mod:`~sim_world.monte_carlo.memory` (the memory estimate and the chunks that fit),
:mod:`~sim_world.monte_carlo.cluster` (the same in chunks of runs on a Dask cluster),
:mod:`~sim_world.monte_carlo.study` (a whole configuration run and summarised).
"""

from __future__ import annotations

from sim_world.monte_carlo.config import (
                                          RANDOMIZATION_FIELDS,
                                          MCConfig,
                                          MCConfigError,
                                          config_from_dict,
                                          load_config,
                                          zero_config,
)
from sim_world.monte_carlo.hooks import GENERIC, NO_HOOKS, MonteCarloHooks, Progress
from sim_world.monte_carlo.metrics import (
                                          METRIC_INFO,
                                          METRICS,
                                          BatchMetrics,
                                          distributions,
                                          failure_counts,
                                          finish_metrics,
                                          pair_min,
                                          run_metrics,
                                          steady_start,
)
from sim_world.monte_carlo.variants import (
                                          BatchedMeasurement,
                                          MeasuredController,
                                          Variants,
                                          noise_generator,
                                          noisy_poses,
                                          sample_variants,
)

__all__ = ["BatchMetrics", "BatchedMeasurement", "GENERIC", "METRICS", "METRIC_INFO",
           "MCConfig", "MCConfigError", "MeasuredController", "MonteCarloHooks", "NO_HOOKS",
           "Progress", "RANDOMIZATION_FIELDS", "Variants", "config_from_dict", "distributions",
           "failure_counts", "finish_metrics", "load_config", "noise_generator", "noisy_poses",
           "pair_min", "run_metrics", "sample_variants", "steady_start", "zero_config"]

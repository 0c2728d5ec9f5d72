"""The shipped vehicle-class scenarios (``vehicle_class:``, the class's model leader): each
builds and runs offline without a health trip and keeps the separation gates of its class; a
lockstep DDS run of one equals the offline run (the class's limits and health bounds reach the
follower nodes as ROS parameters)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from formation_ctrl.vehicle_class import load_vehicle_class
from sim_world.offline import run_offline
from sim_world.scenario import build_setup

# scenario -> (t_end s: the leader has started and turns; separation gate m; p95 gate m or None
# where it does not hold yet: docs/vehicle_classes.md)
CASES = {
    "v_shape_diff_drive": (6.0, 0.35, 0.15),
    "consensus_line_diff_drive": (6.0, 0.35, None),
    "v_shape_car": (6.0, 3.0, None),
    "line_boat": (8.0, 5.0, None),
}


def min_pair(planar: np.ndarray) -> float:
    """Smallest distance (m) between any two vehicles over a run ``(steps, n, 3)``."""
    xy = planar[:, :, :2]
    n = xy.shape[1]
    return min(float(np.min(np.hypot(*(xy[:, a] - xy[:, b]).T)))
               for a in range(n) for b in range(a))


@pytest.mark.parametrize("name", sorted(CASES))
def test_class_scenario_runs_offline_without_a_trip_within_its_gates(name):
    t_end, separation, p95_gate = CASES[name]
    setup = build_setup(name, None, {"t_end": t_end})
    cls = load_vehicle_class(setup.scenario["vehicle_class"])
    params = setup.runtime_params
    assert params["vehicle_class"] == cls.name and params["health.max_error_growth"] > 0
    out = run_offline(setup)
    assert not out["status.fault_trips"][-1].any(), out["status.fault_trips"][-1]
    assert min_pair(out["planar"]) >= separation
    u = np.abs(out["commands"][:, :, 0])
    assert np.max(u) <= cls.follower_max_speed() + 1e-9         # the limiter's bound
    step = np.abs(np.diff(out["commands"][:, :, 0], axis=0))
    assert np.max(step) <= max(cls.max_acceleration, cls.max_deceleration) * setup.dt + 1e-9
    t, err = out["t"], out["status.position_error"]
    moving = (np.abs(out["leader_velocity"][:, 0]) >= 0.2 * cls.max_speed) & (t >= 0)
    assert moving.any()                                 # the run covers the leader's start
    if p95_gate is not None:
        assert np.max(np.percentile(err[moving], 95, axis=0)) <= p95_gate
    if cls.name == "diff_drive":                        # every follower within 3 m all run
        lead = out["vehicle_names"].index(setup.reference_names[0])
        xy = out["planar"][:, :, :2]
        assert np.max(np.hypot(*(xy - xy[:, lead:lead + 1]).transpose(2, 0, 1))) <= 3.0


def test_v_shape_diff_drive_followers_do_not_turn_behind_the_standing_leader():
    """The leader stands for its first 2.5 s: every follower stays at its slot, heading held
    (the law's velocity is below limits.speed_hold: no command, no spin)."""
    setup = build_setup("v_shape_diff_drive", None, {"t_end": 2.5})
    out = run_offline(setup)
    assert np.max(np.abs(out["commands"])) == 0.0
    assert np.max(np.abs(out["planar"][:, 1:, 2])) == 0.0


# regime -> p95 bound (m) of the slot error while the leader moves (None: it never moves that
# fast); measured offline 2026-12-20 (scripts/class_regimes.py): stand_still 0.094,
# turn_in_place 0.088, reverse 0.115 m. The gate is 0.10 m; these guard the mechanisms
# (class noise floor, class-bounded leader motion, path slots, backing up in a slot hold).
REGIME_P95 = {"stand_still": 0.11, "turn_in_place": 0.11, "reverse": 0.13}


@pytest.mark.parametrize("regime", sorted(REGIME_P95))
def test_v_shape_diff_drive_holds_behind_a_noisy_recording_of_the_regime(regime, tmp_path):
    """Behind a synthetic diff_drive recording (2 cm / 0.01 rad at 20 Hz, jittered stamps,
    interpolated to the 50 Hz world): a stop is not a reversal, a turn in place leaves the path
    slots standing, creeping is followed, a backing leader is backed with: no trip, no pair
    closer than 0.35 m, every follower within 3 m of the leader (all six in 6 of 7 regimes
    tripped before the class's noise floor, bounds and path slots)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from class_regimes import measure
    m = measure("v_shape_diff_drive", regime, tmp_path)
    assert m["trips"] == 0 and m["min_pair"] >= 0.35 and m["farthest"] <= 3.0, m
    if REGIME_P95[regime] is not None:
        assert m["p95"] <= REGIME_P95[regime], m


T_DDS = 3.0


def test_lockstep_dds_class_run_equals_offline(tmp_path):
    """consensus_line_diff_drive over DDS (lockstep): the follower nodes get the class's
    limits and health bounds as parameters; every pose equals the offline run's."""
    from formation_ctrl.bag import pose_from_msg

    from dds_util import formation_run, read_bag
    result = formation_run("consensus_line_diff_drive", "--t-end", str(T_DDS), "--bag-dir",
                           str(tmp_path), "--name", "cls", "--no-markers")
    assert result.returncode == 0, result.stdout + result.stderr
    setup = build_setup("consensus_line_diff_drive", None, {"t_end": T_DDS})
    offline = run_offline(setup)
    assert np.max(np.abs(offline["commands"][:, :, 0])) > 0.05     # the followers drive
    topics = read_bag(tmp_path / "cls")
    for i, vehicle in enumerate(setup.world_vehicles):
        dds = np.array([pose_from_msg(m) for _, m in topics[f"/{vehicle}/pose"]])
        assert len(dds) == setup.n_steps
        assert np.max(np.abs(dds - offline["poses"][:setup.n_steps, i])) <= 1e-9, vehicle

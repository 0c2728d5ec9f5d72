"""Every shipped scheme over DDS in lockstep equals its offline run, step by step (its own file so
that pytest-xdist's ``--dist loadfile`` can run it beside the other DDS tests)."""

from __future__ import annotations

import numpy as np
import pytest

from formation_ctrl.bag import pose_from_msg
from sim_world.offline import run_offline
from sim_world.scenario import build_setup

from dds_util import formation_run, read_bag


@pytest.mark.parametrize("scenario,per_process", [
    ("hexagon", 3), ("hexagon_3d", 1), ("v_shape_multibody", 1),
    ("v_shape_multibody_fully_actuated", 3), ("hexagon_safe", 2)])
def test_lockstep_dds_run_equals_offline_every_scheme(scenario, per_process, tmp_path):
    t_end = 2.0
    result = formation_run(scenario, "--t-end", str(t_end), "--bag-dir", str(tmp_path),
                           "--name", scenario, "--followers-per-process", str(per_process),
                           "--no-markers")      # one process less; markers: test_markers.py
    assert result.returncode == 0, result.stdout + result.stderr
    setup = build_setup(scenario, None, {"t_end": t_end})
    offline = run_offline(setup)
    topics = read_bag(tmp_path / scenario)
    for reference in setup.reference_names:
        assert len(topics[f"/{reference}/pose"]) == setup.n_steps
    for i, vehicle in enumerate(setup.world_vehicles):
        dds = np.array([pose_from_msg(m) for _, m in topics[f"/{vehicle}/pose"]])
        assert len(dds) == setup.n_steps
        assert np.max(np.abs(dds - offline["poses"][:setup.n_steps, i])) <= 1e-9, vehicle

"""Leader reference of spec §11: motion ranges, pulses, pre-run and caching."""

from __future__ import annotations

import numpy as np
import pytest

from sim_world.leader_model import Pulse, leader_config, leader_trajectory, simulate_leader
from sim_world.scenario import load_scenario


@pytest.fixture(scope="module")
def section() -> dict:
    sec = dict(load_scenario("v_shape")["leader"])
    sec.pop("name", None)
    return sec


def test_pulse_area_and_edges() -> None:
    p = Pulse(2.0, 8.0, 1.8, 0.5)
    t = np.linspace(0, 10, 200001)
    assert np.trapezoid(p(t), t) == pytest.approx(1.8 * 5.5, rel=1e-6)
    assert p(np.array([2.0, 2.25, 5.0, 8.0]))[[0, 1, 2, 3]] == pytest.approx([0, 0.9, 1.8, 0])


def test_leader_ranges_match_spec(section: dict) -> None:
    tr = simulate_leader(leader_config(section), 0.01, 25.0)
    x, y = tr.state[:, 0], tr.state[:, 1]
    u, v, r = tr.nu.T
    assert (x.min(), x.max()) == pytest.approx((0.0, 726.0), abs=0.5)
    assert (y.min(), y.max()) == pytest.approx((-208.5, 0.0), abs=0.3)
    assert (u.min(), u.max()) == pytest.approx((25.0, 34.9), abs=1e-6)
    assert u[-1] == pytest.approx(27.1, abs=1e-6)
    assert np.abs(v).max() == pytest.approx(0.72, abs=0.01)
    assert np.degrees(np.abs(np.arctan2(v, u))).max() == pytest.approx(1.18, abs=0.01)
    assert (r.min(), r.max()) == pytest.approx((-0.124, 0.070), abs=1e-3)
    assert np.abs(tr.lateral_acc).max() == pytest.approx(4.1, abs=0.1)
    assert np.degrees(tr.delta.min()) == pytest.approx(-1.08, abs=0.01)
    assert abs(tr.delta[-1]) < 1e-12
    late = tr.t > 21.5                                 # straight at constant speed after 21 s
    assert np.abs(r[late]).max() < 1e-3 and np.ptp(u[late]) < 1e-9


def test_prerun_and_cache(section: dict) -> None:
    tr = leader_trajectory(section, 0.01, 25.0)
    assert leader_trajectory(section, 0.01, 25.0) is tr
    s, nu = tr.sample(-0.5)
    np.testing.assert_allclose(s, [-12.5, 0.0, 0.0])
    np.testing.assert_allclose(nu, [25.0, 0.0, 0.0])
    np.testing.assert_allclose(tr.sample(-1e-12)[0], tr.sample(0.0)[0], atol=1e-9)
    np.testing.assert_allclose(tr.sample(10.0)[0], tr.state[1000])


@pytest.mark.parametrize("bad", [
    {"initial": {"u": 0.0}},
    {"vehicle": {"mass": -1.0}},
    {"vehicle": {"wheels": 4}},
    {"steering_rate": [{"start": 1.0, "end": 0.5, "value": 0.1}]},
    {"surge_acceleration": [{"start": 1.0, "value": 0.1}]},
])
def test_invalid_config_raises(bad: dict) -> None:
    with pytest.raises(ValueError, match="leader"):
        leader_config(bad)

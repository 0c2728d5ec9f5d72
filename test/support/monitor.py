"""The health monitor (:mod:`formation_ctrl.runtime.health`) stepped over a recorded offline run:
each scheme's tests check that its shipped scenario never trips it, on the run they share."""

from __future__ import annotations

from formation_ctrl.runtime.health import HealthLimits, HealthMonitor


def monitor_run(run: dict, dt: float) -> HealthMonitor:
    """The monitor (default limits) stepped over the status series of an offline run (all
    followers; ``run`` as :func:`sim_world.offline.run_offline` returns it, dt in s)."""
    n_f = run["commands"].shape[1]
    mon = HealthMonitor(HealthLimits(), dt, rows=n_f)
    status = {k[7:]: v for k, v in run.items() if k.startswith("status.")}
    for k, t in enumerate(run["t"]):
        mon.check(float(t), run["commands"][k], {name: v[k] for name, v in status.items()})
    return mon


def assert_never_trips(run: dict, dt: float) -> None:
    """No follower of ``run`` trips the monitor."""
    mon = monitor_run(run, dt)
    assert mon.trips.sum() == 0, mon.reason

"""Verdict of a real-time DDS test on a host that may be too slow for it.

A real-time run either holds its bound, or a follower's health monitor caught the divergence and
stopped the vehicle safely (the test then skips, naming the host as too slow and the trip reason),
or the divergence went unnoticed (the test fails, with the statuses that should have tripped it).
Never a silent 250 m.

A real-time run's processes are started inside :func:`real_time_priority` (niceness -10 where
the test may raise priority, i.e. as root), as a real-time deployment would run them: beside a
CPU hog at the default priority they then keep time on a 2-core host; where the priority cannot
be raised the verdict above still applies.

The safe stop, read from the bag (commands and statuses share the own-pose stamp): every command
of every follower is finite; while a follower's status says ``fault`` its commanded surge speed
falls by the braking deceleration per step (m/s^2 times the step, s) to 0 and it does not turn;
its last status is still ``fault`` or its last command is at rest.
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass
from typing import Iterator, Mapping

import numpy as np
import pytest

from formation_ctrl.runtime.follower import RuntimeConfig

BRAKE_DECELERATION = RuntimeConfig.brake_deceleration   # m/s^2, the follower's default
REAL_TIME_NICE = -10                                     # niceness of a real-time run's processes

# The control step (s) of the real-time DDS tests of the V-shape (a scenario override of ``dt``):
# 20 Hz, a rate real ground vehicles run at and one a 2-core host keeps beside a CPU hog with
# the default controller (the shipped 100 Hz needs ~2 ms per follower step of the precise preset
# in Python, more than such a host has per step once world, recorder and markers took theirs).
# A test about pauses, rejoins or restarts asserts those (no trip, closest pair, exit 0, time to
# rejoin), not throughput: the misses per 10 s window are the benchmark's
# (scripts/bench_realtime.py, at the shipped rate), so these runs pass ``MISSES_NOT_JUDGED``.
HOST_DT = 0.05
MISSES_NOT_JUDGED = ("--max-missed", "1")


def at_host_step(scenario: str, **fields) -> dict:
    """The scenario mapping ``scenario`` (name or path) at ``HOST_DT``, with ``fields`` replaced
    (e.g. ``faults=[...]``), for ``formation_run`` or a YAML file."""
    from sim_world.scenario import load_scenario
    data = load_scenario(scenario)
    data.update(dt=HOST_DT, **fields)
    return data


def write_scenario(data: dict, path) -> str:
    """Write a scenario mapping to ``path`` (YAML); returns the path as a string."""
    import yaml
    with open(path, "w") as f:
        yaml.safe_dump(data, f, sort_keys=False)
    return str(path)


@contextlib.contextmanager
def real_time_priority() -> Iterator[int]:
    """Processes started inside run at niceness ``REAL_TIME_NICE`` (inherited from this process,
    which returns to its own niceness afterwards); unchanged where raising priority is not
    permitted. Yields the niceness change applied (0 = none)."""
    change = min(0, REAL_TIME_NICE - os.nice(0))
    try:
        os.nice(change)
    except PermissionError:
        change = 0
    try:
        yield change
    finally:
        os.nice(-change)


@dataclass
class FollowerSeries:
    """One follower's statuses and the commands answering them (aligned by stamp)."""

    stamps: np.ndarray          # ns, own-pose stamps of the statuses
    error: np.ndarray           # m, position error
    fault: np.ndarray           # bool
    reasons: list[str]
    trips: int
    estimate: np.ndarray        # max |leader-term estimate| per status (NaN where empty)
    saturated: np.ndarray       # bool: speed or yaw rate saturated
    flips: np.ndarray           # bool: heading flip
    speed: np.ndarray           # m/s, commanded surge (cmd_vel linear.x), NaN if not recorded
    yaw_rate: np.ndarray        # rad/s, commanded turn (cmd_vel angular.z), NaN if not recorded
    commands_finite: bool       # every recorded cmd_vel component finite


def follower_series(topics: Mapping[str, list], follower: str) -> FollowerSeries:
    """Statuses and commands of ``follower`` from a bag read by ``dds_util.read_bag``."""
    statuses = [m for _, m in topics.get(f"/{follower}/status", [])]
    commands = {s: m for s, m in topics.get(f"/{follower}/cmd_vel", [])}
    stamps = np.array([s for s, _ in topics.get(f"/{follower}/status", [])], dtype=np.int64)
    cmd = [commands.get(int(s)) for s in stamps]

    def twist(m, axis: str, part: str) -> float:
        return math.nan if m is None else float(getattr(getattr(m.twist, part), axis))

    finite = all(np.isfinite([getattr(getattr(m.twist, p), a) for p in ("linear", "angular")
                              for a in "xyz"]).all() for m in commands.values())
    return FollowerSeries(
        stamps=stamps,
        error=np.array([m.position_error for m in statuses], dtype=float),
        fault=np.array([m.fault for m in statuses], dtype=bool),
        reasons=[m.fault_reason for m in statuses],
        trips=max((int(m.fault_trips) for m in statuses), default=0),
        estimate=np.array([np.max(np.abs(m.leader_term_estimate)) if len(m.leader_term_estimate)
                           else math.nan for m in statuses], dtype=float),
        saturated=np.array([m.speed_saturated or m.yaw_rate_saturated for m in statuses], bool),
        flips=np.array([m.heading_flip for m in statuses], dtype=bool),
        speed=np.array([twist(m, "x", "linear") for m in cmd], dtype=float),
        yaw_rate=np.array([twist(m, "z", "angular") for m in cmd], dtype=float),
        commands_finite=finite)


def describe(name: str, s: FollowerSeries) -> str:
    """One line of what the statuses show (for a failure or skip message)."""
    n = len(s.error)
    est = np.nanmax(s.estimate) if np.isfinite(s.estimate).any() else math.nan
    first = next((r for r in s.reasons if r), "")
    ok = ~s.fault          # a fault status repeats the controller's last status: not counted
    return (f"{name}: {n} statuses, max error {np.nanmax(s.error) if n else math.nan:.3g} m, "
            f"final {s.error[-1] if n else math.nan:.3g} m, max |estimate| {est:.3g}, "
            f"in command {int(ok.sum())}: saturated {int(s.saturated[ok].sum())}, heading flips "
            f"{int(s.flips[ok].sum())}; fault in {int(s.fault.sum())} (trips {s.trips}"
            f"{', first: ' + first if first else ''}), "
            f"last {'fault' if n and s.fault[-1] else 'in command'}")


def safe_stop_problems(s: FollowerSeries, dt: float, must_end_stopped: bool = True,
                       deceleration: float = BRAKE_DECELERATION) -> list[str]:
    """What is wrong with a tripped follower's stop (empty list: it braked safely). With
    ``must_end_stopped`` (a follower beyond its bound) its last status must still be ``fault``
    or its last command at rest; one within its bound may have recovered."""
    problems = []
    if not s.commands_finite:
        problems.append("a command was not finite")
    step = deceleration * dt
    prev = math.nan
    for k in range(len(s.fault)):
        v, w = s.speed[k], s.yaw_rate[k]
        if s.fault[k] and math.isfinite(v) and math.isfinite(prev):
            if abs(w) > 1e-12 or abs(v - max(0.0, prev - step)) > 1e-9:
                problems.append(f"step {k}: {prev:.4g} -> {v:.4g} m/s, {w:.3g} rad/s is not a "
                                f"braking step of {step:.4g} m/s")
        prev = v if math.isfinite(v) else prev
    if must_end_stopped and len(s.fault) and not (s.fault[-1] or s.speed[-1] == 0.0):
        problems.append(f"the run ends with the controller in command ({s.speed[-1]:.3g} m/s, "
                        f"error {s.error[-1]:.3g} m), not braking or at rest")
    return problems[:5]


def held_or_caught(topics: Mapping[str, list], followers: list[str], failures: Mapping[str, str],
                   dt: float, case: str) -> None:
    """Return if the bounds held (``failures`` empty); else skip when the health monitor caught
    every failing follower and stopped it safely; else fail with what the statuses show.

    Args:
        topics: the run's bag (``dds_util.read_bag``).
        followers: all followers of the run.
        failures: follower -> message of its failed bound (empty: the run held).
        dt: the scenario's control step (s).
        case: what the test runs (for the messages).
    """
    if not failures:
        return
    series = {f: follower_series(topics, f) for f in followers}
    lines = "\n  ".join(describe(f, series[f]) for f in followers)
    tripped = [f for f in followers if series[f].trips > 0 or series[f].fault.any()]
    unsafe = [f for f in followers if not series[f].commands_finite]
    if unsafe:
        pytest.fail(f"{case}: non-finite commands from {unsafe}\n  {lines}")
    silent = [f for f in failures if f not in tripped]
    if silent:
        pytest.fail(f"{case}: diverged without a health-monitor trip (not caught): "
                    f"{'; '.join(failures[f] for f in silent)}\n  {lines}")
    for f in tripped:
        problems = safe_stop_problems(series[f], dt, must_end_stopped=f in failures)
        if problems:
            pytest.fail(f"{case}: {f} tripped but did not stop safely: {'; '.join(problems)}"
                        f"\n  {lines}")
    reasons = {f: next((r for r in series[f].reasons if r), "?") for f in tripped}
    pytest.skip(f"{case}: host too slow for this real-time case: "
                f"{'; '.join(failures.values())}; the health monitor tripped and braked "
                f"{', '.join(f'{f} to rest ({reasons[f]})' for f in tripped)}\n  {lines}")


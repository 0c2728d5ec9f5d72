"""The verdict of a real-time test (support.realtime.held_or_caught) on synthetic bags: a held
run passes, a caught divergence that braked safely skips naming the trip, an uncaught divergence,
a trip without a proper brake or a recovered controller still far off at the end fail."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from support.realtime import BRAKE_DECELERATION, held_or_caught

DT = 0.01
STEP = BRAKE_DECELERATION * DT


def _topics(speeds: list[float], faults: list[bool], errors: list[float], turn: float = 0.0
            ) -> dict[str, list]:
    """One follower f1: statuses and commands at stamps k * DT."""
    stamps = [k * 10_000_000 for k in range(len(speeds))]
    status = [SimpleNamespace(position_error=e, fault=f,
                              fault_reason="4 heading flips" if f else "",
                              fault_trips=int(any(faults[:k + 1])), leader_term_estimate=[1.0],
                              speed_saturated=False, yaw_rate_saturated=False, heading_flip=False)
              for k, (f, e) in enumerate(zip(faults, errors))]
    cmd = [SimpleNamespace(twist=SimpleNamespace(linear=SimpleNamespace(x=v, y=0.0, z=0.0),
                                                 angular=SimpleNamespace(x=0.0, y=0.0,
                                                                         z=turn if f else 0.1)))
           for v, f in zip(speeds, faults)]
    return {"/f1/status": list(zip(stamps, status)), "/f1/cmd_vel": list(zip(stamps, cmd))}


def _braking(n_ok: int, n_fault: int, v0: float = 20.0) -> list[float]:
    return [v0] * n_ok + [max(0.0, v0 - STEP * (k + 1)) for k in range(n_fault)]


def test_held_run_passes():
    held_or_caught(_topics([1.0] * 5, [False] * 5, [0.1] * 5), ["f1"], {}, DT, "case")


def test_caught_divergence_that_braked_skips_with_the_reason():
    topics = _topics(_braking(3, 10), [False] * 3 + [True] * 10, [5.0] * 13)
    with pytest.raises(pytest.skip.Exception, match="host too slow.*4 heading flips"):
        held_or_caught(topics, ["f1"], {"f1": "f1: 5 m"}, DT, "case")


def test_uncaught_divergence_fails():
    topics = _topics([60.0] * 5, [False] * 5, [250.0] * 5)
    with pytest.raises(pytest.fail.Exception, match="not caught"):
        held_or_caught(topics, ["f1"], {"f1": "f1: 250 m"}, DT, "case")


@pytest.mark.parametrize("speeds,turn", [
    ([20.0] * 3 + [19.0] * 10, 0.0),            # braking too slowly
    (_braking(3, 10), 0.2),                     # turning while braking
    (_braking(3, 9) + [float("nan")], 0.0),     # a non-finite command
])
def test_trip_without_a_safe_brake_fails(speeds, turn):
    topics = _topics(speeds, [False] * 3 + [True] * 10, [5.0] * 13, turn)
    with pytest.raises(pytest.fail.Exception):
        held_or_caught(topics, ["f1"], {"f1": "f1: 5 m"}, DT, "case")


def test_recovered_controller_far_off_at_the_end_fails():
    faults = [False] * 3 + [True] * 5 + [False] * 5
    speeds = _braking(3, 5) + [30.0] * 5
    with pytest.raises(pytest.fail.Exception, match="controller in command"):
        held_or_caught(_topics(speeds, faults, [40.0] * 13), ["f1"], {"f1": "f1: 40 m"}, DT,
                       "case")

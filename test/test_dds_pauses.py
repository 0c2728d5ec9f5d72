"""Pauses over DDS in real time (offline counterparts: test_pauses.py): the V-shape with every
follower process, or the world process, frozen (SIGSTOP / SIGCONT, as a garbage-collection
pause, a busy host or a Wi-Fi hiccup freezes a computer) five times, the first two in the
transient; and a follower rejoining after a 1 s NaN burst on the leader's pose.

The pauses start at scenario times read from the run's own ``/clock`` (support.pauses), so they
land at the same point of the scenario on a fast or a loaded host. Each run lasts 9.5 s of
scenario time at the step of ``support.realtime.HOST_DT`` (20 Hz, a scenario override: a rate
the 2-core host keeps beside a CPU hog); what is asserted is what a pause must not do (a trip, a
lost follower, two vehicles closer than without pauses, exit 1), not the share of commands in
time: the pauses take up to a quarter of them, and the misses per 10 s window are judged by
scripts/bench_realtime.py at the shipped rate."""

from __future__ import annotations

import functools
import subprocess

import numpy as np
import pytest

from formation_ctrl.evaluation import evaluate
from sim_world.offline import run_over_link
from sim_world.scenario import build_setup

from dds_util import BIN, private_env, read_bag
from support.pauses import pause_run
from support.realtime import HOST_DT, MISSES_NOT_JUDGED, at_host_step, real_time_priority, write_scenario

T_END = 9.5
PAUSES = (1.0, 2.0, 3.5, 5.0, 6.5)      # s, scenario time


@functools.lru_cache(maxsize=1)
def _nominal_closest() -> float:
    """The closest pair (m) of the same run without pauses (offline, the real-time runtime;
    one run for the module's four cases)."""
    run = run_over_link(build_setup("v_shape", None, {"t_end": T_END, "dt": HOST_DT}), 0, 0)
    p = run["planar"][:, :, :2]
    return min(float(np.min(np.linalg.norm(p[:, i] - p[:, j], axis=1)))
               for i in range(p.shape[1]) for j in range(i + 1, p.shape[1]))


def _run(tmp_path, scenario: str, pauses: list[tuple[float, float]], target: str,
         t_end: float = T_END, *extra: str):
    """formation-run in real time with ``pauses`` of ``target``: (exit code, output, bag,
    pauses made). Without the markers node: nothing here is about markers (test_markers.py)."""
    env = private_env()
    with real_time_priority():
        proc = subprocess.Popen([str(BIN / "formation-run"), scenario, "--mode", "realtime",
                                 "--t-end", str(t_end), "--bag-dir", str(tmp_path), "--name",
                                 "run", "--quiet", "--no-markers", *MISSES_NOT_JUDGED, *extra],
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, start_new_session=True)
        try:
            made = pause_run(proc, env, build_setup(scenario).t_start, pauses, target)
            out, _ = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return proc.returncode, out, tmp_path / "run", made


@pytest.mark.realtime
@pytest.mark.parametrize("target", ["followers", "world"])
@pytest.mark.parametrize("duration", [0.3, 0.5])
def test_realtime_v_shape_holds_through_five_pauses(tmp_path, target, duration):
    """Five pauses of every follower process (or of the world): exit 0, no trip, nobody lost,
    the closest pair as without pauses (within 0.5 m of the offline run's)."""
    scenario = write_scenario(at_host_step("v_shape"), tmp_path / "v_shape.yaml")
    code, out, bag, made = _run(tmp_path, scenario, [(t, duration) for t in PAUSES], target)
    assert len(made) == len(PAUSES), f"{made}\n{out[-2000:]}"
    said = f"pauses {[(round(p.t, 2), round(p.duration, 3)) for p in made]}\n{out[-2500:]}"
    assert code == 0, said
    topics = read_bag(bag)
    for f in ("f1", "f2", "f3"):
        assert not any(m.fault for _, m in topics[f"/{f}/status"]), f"{f} tripped\n{said}"
    closest = evaluate(bag).report["formation"]["min_separation"]["distance"]
    assert closest > _nominal_closest() - 0.5, said


@pytest.mark.realtime
def test_realtime_follower_rejoins_after_a_nan_burst_on_the_leader_pose(tmp_path):
    """1 s of NaN leader poses (the scenario's ``faults``): the followers reject them, brake
    for the stale reference and, once healthy poses return, rejoin their slots within 10 s
    (< 1 m); the run ends with exit 0 and the summary says how long each was out."""
    path = write_scenario(at_host_step("v_shape", faults=[
        {"vehicle": "leader", "start": 2.0, "end": 3.0, "pose": "nan"}]), tmp_path / "nan.yaml")
    code, out, bag, _ = _run(tmp_path, path, [], "followers", 13.0)
    assert code == 0, out[-2500:]
    for f in ("f1", "f2", "f3"):
        assert f"follower {f} out of command" in out and "back in command" in out, out[-2500:]
    report = evaluate(bag).report
    for f, fr in report["followers"].items():
        assert 0.3 < fr["outage"]["stale_s"] < 1.5 and fr["outage"]["ended_in_command"], (f, fr)
        assert fr["final"]["position_error"] < 1.0, (f, fr["final"])

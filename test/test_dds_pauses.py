"""Pauses over DDS in real time (offline counterparts: test_pauses.py): the V-shape with every
follower process, or the world process, frozen (SIGSTOP / SIGCONT, as a garbage-collection
pause, a busy host or a Wi-Fi hiccup freezes a computer) five times, the first two in the
transient; and a follower rejoining after a 1 s NaN burst on the leader's pose.

The pauses start at scenario times read from the run's own ``/clock`` (support.pauses), so they
land at the same point of the scenario on a fast or a loaded host. Each run lasts 9.5 s of
scenario time; the pauses take up to a quarter of the followers' commands, which is what
``--max-missed 0.4`` allows (the default 20 % judges a run without pauses)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import yaml

from formation_ctrl.evaluation import evaluate
from sim_world.offline import run_over_link
from sim_world.scenario import build_setup, load_scenario

from dds_util import BIN, private_env, read_bag
from support.pauses import pause_run
from support.realtime import real_time_priority

T_END = 9.5
PAUSES = (1.0, 2.0, 3.5, 5.0, 6.5)      # s, scenario time


def _nominal_closest() -> float:
    """The closest pair (m) of the same run without pauses (offline, the real-time runtime)."""
    run = run_over_link(build_setup("v_shape", None, {"t_end": T_END}), 0, 0)
    p = run["planar"][:, :, :2]
    return min(float(np.min(np.linalg.norm(p[:, i] - p[:, j], axis=1)))
               for i in range(p.shape[1]) for j in range(i + 1, p.shape[1]))


def _run(tmp_path, scenario: str, pauses: list[tuple[float, float]], target: str,
         t_end: float = T_END, *extra: str):
    """formation-run in real time with ``pauses`` of ``target``: (exit code, output, bag,
    pauses made)."""
    env = private_env()
    with real_time_priority():
        proc = subprocess.Popen([str(BIN / "formation-run"), scenario, "--mode", "realtime",
                                 "--t-end", str(t_end), "--bag-dir", str(tmp_path), "--name",
                                 "run", "--quiet", "--max-missed", "0.4", *extra],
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
    code, out, bag, made = _run(tmp_path, "v_shape", [(t, duration) for t in PAUSES], target)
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
    scenario = load_scenario("v_shape")
    scenario["faults"] = [{"vehicle": "leader", "start": 2.0, "end": 3.0, "pose": "nan"}]
    path = tmp_path / "nan_burst.yaml"
    path.write_text(yaml.safe_dump(scenario, sort_keys=False))
    code, out, bag, _ = _run(tmp_path, str(path), [], "followers", 13.0)
    assert code == 0, out[-2500:]
    for f in ("f1", "f2", "f3"):
        assert f"follower {f} out of command" in out and "back in command" in out, out[-2500:]
    report = evaluate(bag).report
    for f, fr in report["followers"].items():
        assert 0.3 < fr["outage"]["stale_s"] < 1.5 and fr["outage"]["ended_in_command"], (f, fr)
        assert fr["final"]["position_error"] < 1.0, (f, fr["final"])

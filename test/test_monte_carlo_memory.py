"""Monte-Carlo memory (sim_world/monte_carlo/memory.py): the estimate against the RSS of a real
batch, chunks sized to a budget, refusals with the estimate, a MemoryError as one line."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from sim_world import monte_carlo as mc
from sim_world.cli.mc import main as mc_main
from sim_world.monte_carlo import memory, runner, study
from sim_world.monte_carlo.memory import ChunkPlan, MemoryEstimate, MemoryRefused, plan_chunks
from sim_world.scenario import build_setup

from support.mc_cases import all_randomizations, short_v_shape

# one batch of N runs in a fresh interpreter; prints the estimate and what the batch adds to
# the peak RSS (the peak, VmHWM, reset to the current RSS just before: /proc/self/clear_refs)
_BATCH_RSS = r"""
import sys
from sim_world import monte_carlo as mc
from sim_world.monte_carlo import memory, runner, study
from sim_world.scenario import build_setup, load_scenario

def status(key):
    line = next(ln for ln in open("/proc/self/status") if ln.startswith(key + ":"))
    return int(line.split()[1]) * 1024

n, t_end = int(sys.argv[1]), float(sys.argv[2])
scenario = load_scenario("v_shape")
scenario["t_end"] = t_end
setup = build_setup(scenario)
cfg = mc.MCConfig(runs=n)
var = mc.sample_variants(cfg, len(setup.follower_names))
estimate = runner.estimate_memory(setup, cfg, True).chunk_bytes(n)
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
before = status("VmRSS")
runner.run_batched(setup, cfg, var)
print(estimate, status("VmHWM") - before)
"""


def test_estimate_is_the_rss_of_a_batch():
    """A batch of 600 runs of 151 steps with the default randomization (the state: noise
    block, controllers, 41 kB per run; per step a leader trajectory per run, 17 kB): the
    estimate against the peak RSS it adds (measured 35.2 MB estimated, 34.8 MB taken)."""
    out = subprocess.run([sys.executable, "-c", _BATCH_RSS, "600", "1.0"],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    estimate, grown = map(float, out.split())
    assert grown > 20e6          # the batch is large beside the interpreter's own noise
    assert 0.8 * grown <= estimate <= 1.35 * grown, (estimate, grown)


def test_estimate_terms():
    setup = build_setup(short_v_shape(2.0))
    cfg = all_randomizations(100)
    est = runner.estimate_memory(setup, cfg, True)
    assert est.n_steps == setup.n_steps + 1
    assert est.per_step == 8 * 14        # own leader per run (maneuver randomized) + error
    longer = runner.estimate_memory(build_setup(short_v_shape(4.0)), cfg, True)
    assert longer.per_run - est.per_run == pytest.approx(est.per_step * 200)
    fixed_leader = dataclasses.replace(cfg, acceleration_scale=(1.0, 1.0),
                                       steering_scale=(1.0, 1.0),
                                       cornering_stiffness_scale=(1.0, 1.0))
    assert runner.estimate_memory(setup, fixed_leader, True).per_step == 8
    quiet = dataclasses.replace(cfg, noise_position_std=0.0, noise_yaw_std=0.0)
    noise = est.state - runner.estimate_memory(setup, quiet, True).state
    assert noise == 2 * 100 * 3 * 2 * 3 * 8 + 1024     # two noise blocks of 100 steps
    assert est.result == 2 * (59 + 8 * (3 * 3 + 6))     # metrics and draws, while joined
    looped = runner.estimate_memory(setup, cfg, False)
    assert looped.per_step == 0 and looped.fixed > 0   # one run at a time


def _estimate(runs: int, per_run: float) -> MemoryEstimate:
    return MemoryEstimate(runs, 100, per_run, 0.0, 0.0, 200.0)


def test_chunks_fit_the_budget():
    est = _estimate(10_000_000, 100e3)
    plan = plan_chunks(est, 2**30, threads=2)
    assert plan.chunk_runs * 100e3 <= 2**30 < (plan.chunk_runs + 1) * 100e3 * 1.01
    spans = plan.spans()
    assert len(spans) == plan.n_chunks == 932
    assert spans[0] == (0, plan.chunk_runs) and sum(c for _, c in spans) == 10_000_000
    assert all(a + n == b for (a, n), (b, _) in zip(spans, spans[1:]))     # contiguous
    assert max(c for _, c in spans) - min(c for _, c in spans) <= 1
    # what fits stays one chunk per worker thread, or the chunks asked for
    assert plan_chunks(_estimate(1000, 100e3), 2**30, threads=2).n_chunks == 2
    assert plan_chunks(_estimate(1000, 100e3), 2**30, threads=2, chunks=5).n_chunks == 5
    assert plan_chunks(_estimate(3, 100e3), 2**30, threads=8).n_chunks == 3
    assert ChunkPlan(7, 3, 1.0).spans() == [(0, 3), (3, 2), (5, 2)]


def test_chunks_that_cannot_fit_are_refused():
    with pytest.raises(MemoryRefused, match=r"--chunks 2: a chunk of 5000000 runs .* use at "
                                            r"least 932 chunks"):
        plan_chunks(_estimate(10_000_000, 100e3), 2**30, threads=2, chunks=2)
    with pytest.raises(MemoryRefused, match=r"one run needs about 97.7 kiB .* more than the "
                                            r"50.0 kiB a chunk may take"):
        plan_chunks(_estimate(10, 100e3), 50 * 1024, threads=2)


def test_results_that_do_not_fit_here_are_refused():
    est = _estimate(10_000_000, 100e3)
    memory.check_results_fit(est, available=5e9)            # 2 GB of results, 5 GB free
    with pytest.raises(MemoryRefused, match=r"10000000 runs need about 1.9 GiB in this "
                                            r"process .*\(200 B per run\); 3.0 GiB available "
                                            r"here: at most 8053063 runs"):
        memory.check_results_fit(est, available=2**30 * 3)


def test_huge_run_count_refused_up_front(capsys):
    assert mc_main(["v_shape", "-n", "1000000000", "--no-plots"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("formation-mc: error: 1000000000 runs need about ") and "GiB" in err
    assert "at most" in err and len(err.splitlines()) == 1, err
    assert "starting a local Dask cluster" not in err       # refused before anything started


def test_chunks_in_process_equal_one_batch():
    sc = short_v_shape(1.0)
    setup = build_setup(sc)
    cfg = all_randomizations(5)
    one = study.monte_carlo(sc, setup, cfg)
    three = study.monte_carlo(sc, setup, cfg, chunks=3)
    assert one["plan"].n_chunks == 1 and three["plan"].n_chunks == 3
    for key in mc.METRICS:
        np.testing.assert_array_equal(one["per_run"][key], three["per_run"][key])
    np.testing.assert_array_equal(one["variants"].position_offset,
                                  three["variants"].position_offset)
    np.testing.assert_array_equal(three["variants"].ids, np.arange(5))
    later = mc.sample_variants(cfg, 3, runs=2, first=3)        # a chunk draws its own runs
    np.testing.assert_array_equal(later.acceleration_scale,
                                  one["variants"].acceleration_scale[3:])


def test_memory_error_in_a_chunk_is_one_line(monkeypatch, capsys):
    def no_memory(*args, **kwargs):
        raise MemoryError("Unable to allocate 52.4 GiB for an array with shape (201, 7, "
                          "5000000) and data type float64")
    monkeypatch.setattr("sim_world.monte_carlo.study.run_batched", no_memory)
    assert mc_main(["v_shape", "-n", "4", "--t-end", "0.5", "--workers", "0",
                    "--no-plots"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert [e for e in err if e.startswith("formation-mc: error:")] == err[-1:]
    assert ("chunk 0 (4 runs) failed: MemoryError: Unable to allocate 52.4 GiB" in err[-1]
            and "--worker-memory" in err[-1]), err
    assert not any("Traceback" in e for e in err)

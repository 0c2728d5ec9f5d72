"""formation-mc on Dask (sim_world/monte_carlo/cluster.py): same numbers whatever the workers,
loopback only, progress from the futures, one-line errors, clean Ctrl-C."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from sim_world import monte_carlo as mc
from sim_world.cli.mc import main as mc_main
from sim_world.monte_carlo import cluster, memory, study
from sim_world.scenario import build_setup

from support.mc_cases import all_randomizations, short_v_shape

BIN = Path(sys.executable).parent




@pytest.fixture(scope="module")
def two_workers():
    client = cluster.local_cluster(2)
    yield client
    cluster.close_client(client)


def _assert_same(a: dict, b: dict) -> None:
    for key in mc.METRICS:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_same_metrics_in_process_and_on_one_or_two_workers(two_workers):
    sc = short_v_shape(1.0)
    setup = build_setup(sc)
    cfg = all_randomizations(5)
    ref = study.monte_carlo(sc, setup, cfg)
    assert ref["mode"] == "batched"
    one = cluster.local_cluster(1)
    try:
        on_one = study.monte_carlo(sc, setup, cfg, client=one)["per_run"]
    finally:
        cluster.close_client(one)
    _assert_same(ref["per_run"], on_one)
    _assert_same(ref["per_run"], study.monte_carlo(sc, setup, cfg, client=two_workers)["per_run"])
    # any chunking, uneven chunks included
    _assert_same(ref["per_run"], study.monte_carlo(sc, setup, cfg, client=two_workers,
                                                chunks=3)["per_run"])
    # the looped path in chunks too (run i keeps its noise stream)
    loop = study.monte_carlo(sc, setup, cfg, loop=True)["per_run"]
    _assert_same(loop, study.monte_carlo(sc, setup, cfg, loop=True, client=two_workers)["per_run"])


def test_progress_is_fed_by_the_chunks(two_workers):
    sc = short_v_shape(2.0)
    setup = build_setup(sc)
    cfg = all_randomizations(6)
    started, done = [], []
    study.monte_carlo(sc, setup, cfg, client=two_workers, chunks=3,
                   on_start=lambda *a: started.append(a), progress=done.append)
    assert started == [("batched", 6, "run")]
    assert len(done) >= 3 and all(k > 0 for k in done)     # at least one update per chunk
    assert sum(done) == pytest.approx(6.0)


def test_local_cluster_listens_on_loopback_only(two_workers):
    procs = [psutil.Process()] + psutil.Process().children(recursive=True)
    listening = [c.laddr for p in procs for c in p.net_connections(kind="inet")
                 if c.status == psutil.CONN_LISTEN]
    assert len(listening) >= 5    # scheduler, its HTTP endpoints, 2 nannies, 2 workers
    assert {a.ip for a in listening} == {"127.0.0.1"}, listening
    assert two_workers.scheduler.address.startswith("tcp://127.0.0.1:")


def test_cli_on_an_existing_scheduler_with_progress_bar(two_workers, tmp_path, capsys):
    address = two_workers.scheduler.address
    out = tmp_path / "mc"
    assert mc_main(["v_shape", "-n", "4", "--t-end", "1", "--seed", "3", "--out", str(out),
                    "--no-plots", "--scheduler", address]) == 0
    cap = capsys.readouterr()
    assert "batched: 4 runs" in cap.out
    assert f"Dask scheduler {address}, 2 worker threads" in cap.out
    assert "formation-mc v_shape (batched, 4 runs)" in cap.err and "run/s" in cap.err
    rep = json.loads((out / "report.json").read_text())
    assert rep["workers"] == 2 and rep["engine"].startswith("Dask scheduler")
    assert mc_main(["v_shape", "-n", "4", "--t-end", "1", "--seed", "3", "--out",
                    str(tmp_path / "in"), "--no-plots", "--workers", "0"]) == 0
    assert "in process" in capsys.readouterr().out
    local = json.loads((tmp_path / "in" / "report.json").read_text())
    assert local["per_run"] == rep["per_run"] and local["workers"] == 0


def _one_line_error(err: str, needle: str) -> None:
    err = err.strip()
    assert err.startswith("formation-mc: error: --scheduler: ") and needle in err, err
    assert len(err.splitlines()) == 1, err


def test_unreachable_scheduler_is_one_line_exit_2(tmp_path):
    result = subprocess.run([str(BIN / "formation-mc"), "v_shape", "-n", "2", "--t-end", "0.5",
                             "--no-plots", "--out", str(tmp_path), "--scheduler",
                             "tcp://127.0.0.1:1", "--connect-timeout", "1"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    _one_line_error(result.stderr, "cannot connect to scheduler 'tcp://127.0.0.1:1'")


@pytest.mark.parametrize("address, needle", [
    ("foo://bar", "bad scheduler address 'foo://bar': unknown address scheme 'foo'"),
    ("nonsense", "bad scheduler address 'nonsense': missing port number"),
])
def test_malformed_scheduler_address_is_one_line_exit_2(address, needle, tmp_path, capsys):
    """Refused before anything connects or starts (so checked in this process)."""
    assert mc_main(["v_shape", "-n", "2", "--t-end", "0.5", "--no-plots", "--out",
                    str(tmp_path), "--scheduler", address, "--connect-timeout", "1"]) == 2
    _one_line_error(capsys.readouterr().err, needle)


def test_workers_and_scheduler_exclude_each_other(capsys):
    assert mc_main(["v_shape", "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    assert "exclude each other" in capsys.readouterr().err


def test_memory_error_on_a_worker_is_one_line(two_workers):
    """A chunk that cannot allocate its arrays (a delay history of 10^9 steps: 144 GB) fails
    on its worker; the error is one line naming the chunk and what to change."""
    from sim_world.monte_carlo.cluster import run_on_cluster

    sc = short_v_shape(0.5)
    cfg = dataclasses.replace(mc.MCConfig(runs=2), delay_steps=(10**9, 10**9))
    with pytest.raises(cluster.ClusterError) as err:
        run_on_cluster(two_workers, sc, build_setup(sc), cfg, True, memory.ChunkPlan(2, 2, 1e9))
    text = str(err.value)
    assert re.match(r"Monte-Carlo chunk [01] \(1 runs\) failed: MemoryError: Unable to "
                    r"allocate .*--worker-memory", text), text
    assert "\n" not in text
    # and the workers do not print it again with a traceback (Dask's "Compute Failed", ERROR)
    levels = two_workers.run(lambda: [h.level for h in logging.getLogger("distributed").handlers
                                      if isinstance(h, logging.StreamHandler)])
    assert all(lv == [logging.CRITICAL] for lv in levels.values()), levels


class _Run:
    """formation-mc in a session of its own, its output in files, stopped as Ctrl-C does."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        self.err, self.out = tmp_path / "stderr.txt", tmp_path / "stdout.txt"
        self.dir = tmp_path / "mc"
        with self.err.open("w") as err, self.out.open("w") as out:
            self.proc = subprocess.Popen(
                [str(BIN / "formation-mc"), "v_shape", *args, "--out", str(self.dir)],
                stdout=out, stderr=err, start_new_session=True,
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.descendants: list[psutil.Process] = []

    def text(self) -> str:
        return self.err.read_text() + self.out.read_text()

    def tree(self) -> list[psutil.Process]:
        try:
            return psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return []

    def wait_for(self, ready, what: str, timeout: float = 90.0) -> None:
        """Poll the run's output and processes until ``ready()`` (it must still run)."""
        deadline = time.monotonic() + timeout
        while not ready():
            assert self.proc.poll() is None, f"formation-mc ended before {what}: {self.text()}"
            assert time.monotonic() < deadline, f"no {what} within {timeout} s: {self.text()}"
            time.sleep(0.02)

    def interrupt(self) -> float:
        """SIGINT to its process group (what Ctrl-C in a terminal does); seconds to its exit."""
        self.descendants = self.tree()
        start = time.monotonic()
        os.killpg(self.proc.pid, signal.SIGINT)
        self.proc.wait(timeout=30)
        return time.monotonic() - start

    def close(self) -> None:
        if self.proc.poll() is None:
            for p in self.tree():
                p.kill()
            self.proc.kill()
        self.proc.wait()

    def assert_clean_stop(self, took: float) -> None:
        err = self.err.read_text()
        assert self.proc.returncode == 130, err
        assert took < 1.0, f"{took:.2f} s from SIGINT to exit"
        assert "Traceback" not in err and "Error" not in err, err
        assert "formation-mc: interrupted" in err, err
        gone, alive = psutil.wait_procs(self.descendants, timeout=10)
        assert not alive, alive
        assert not list(self.dir.glob("*.part")), "a partly written report file is left"


@pytest.fixture
def mc_run(tmp_path):
    runs: list[_Run] = []

    def start(*args: str) -> _Run:
        runs.append(_Run(tmp_path, *args))
        return runs[-1]
    yield start
    for run in runs:
        run.close()


PLAN = re.compile(r"formation-mc: \d+ runs in \d+ chunk\(s\) of at most \d+: about "
                  r"([\d.]+) MiB each")


@pytest.mark.parametrize("moment", ["cluster starting", "workers starting"])
def test_ctrl_c_during_start_up_ends_at_once(mc_run, moment):
    """Ctrl-C while the local cluster starts: right after formation-mc says so, and once a
    worker process exists but the cluster is not up yet (before the chunks are planned)."""
    run = mc_run("-n", "200", "--t-end", "1", "--no-plots", "--workers", "2")
    run.wait_for(lambda: "starting a local Dask cluster of 2 worker(s)" in run.text(),
                 "start-up line")
    if moment == "workers starting":      # resource tracker, forkserver, a forked worker
        run.wait_for(lambda: len(run.tree()) >= 3, "worker process")
        assert "chunk(s)" not in run.text()
    run.assert_clean_stop(run.interrupt())


def test_ctrl_c_while_a_million_runs_go_chunk_by_chunk(mc_run):
    """10^6 runs (33 GB in one batch) run in chunks that fit a worker of 400 MiB: the worker's
    RSS grows by one chunk's estimate and stays within its limit, this process holds no batch;
    a Ctrl-C in the middle of a chunk ends it at once, workers gone."""
    run = mc_run("-n", "1000000", "--t-end", "0.01", "--no-plots", "--workers", "1",
                 "--worker-memory", "400MiB")
    run.wait_for(lambda: PLAN.search(run.text()), "chunk plan")
    chunk = float(PLAN.search(run.text()).group(1)) * 2**20
    main = psutil.Process(run.proc.pid)
    peak = {"worker": 0, "main": 0}

    def sample() -> bool:
        for p in run.tree():
            with contextlib.suppress(psutil.NoSuchProcess):
                if p.ppid() != run.proc.pid:                   # forked by the forkserver
                    peak["worker"] = max(peak["worker"], p.memory_info().rss)
        peak["main"] = max(peak["main"], main.memory_info().rss)
        return peak["worker"] > 0.6 * chunk      # the chunk's arrays are in the worker
    run.wait_for(sample, "the first chunk's memory in the worker")
    for _ in range(10):          # a second of sampling while the chunk runs
        sample()
        time.sleep(0.1)
    assert peak["worker"] < 400 * 2**20, peak
    assert peak["main"] < 0.5 * chunk + 250 * 2**20, peak
    run.assert_clean_stop(run.interrupt())


def test_ctrl_c_while_the_results_are_gathered_into_the_report(mc_run):
    run = mc_run("-n", "300", "--t-end", "0.01", "--workers", "1")
    run.wait_for(lambda: "batched: 300 runs in" in run.out.read_text(), "result table")
    run.assert_clean_stop(run.interrupt())
    assert not (run.dir / "report.json.part").exists()

"""formation-mc on Dask (sim_world/monte_carlo/cluster.py): same numbers whatever the workers,
loopback only, progress from the futures, one-line errors, clean Ctrl-C."""

from __future__ import annotations

import json
import os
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
from sim_world.monte_carlo import cluster, study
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


@pytest.mark.parametrize("address, needle", [
    ("tcp://127.0.0.1:1", "cannot connect to scheduler 'tcp://127.0.0.1:1'"),
    ("foo://bar", "bad scheduler address 'foo://bar': unknown address scheme 'foo'"),
    ("nonsense", "bad scheduler address 'nonsense': missing port number"),
])
def test_bad_scheduler_address_is_one_line_exit_2(address, needle, tmp_path):
    result = subprocess.run([str(BIN / "formation-mc"), "v_shape", "-n", "2", "--t-end", "0.5",
                             "--no-plots", "--out", str(tmp_path), "--scheduler", address,
                             "--connect-timeout", "1"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    err = result.stderr.strip()
    assert err.startswith("formation-mc: error: --scheduler: ") and needle in err, err
    assert len(err.splitlines()) == 1, err


def test_workers_and_scheduler_exclude_each_other(capsys):
    assert mc_main(["v_shape", "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    assert "exclude each other" in capsys.readouterr().err


def test_ctrl_c_closes_the_cluster_exit_130(tmp_path):
    err_path = tmp_path / "stderr.txt"
    with err_path.open("w") as err_file:
        proc = subprocess.Popen(
            [str(BIN / "formation-mc"), "v_shape", "-n", "3000", "--t-end", "10", "--no-plots",
             "--out", str(tmp_path), "--workers", "2"],
            stdout=subprocess.DEVNULL, stderr=err_file, start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        # the bar is drawn once the cluster is up (a Ctrl-C while it starts is lost)
        while "run/s]" not in err_path.read_text() and time.monotonic() < deadline:
            time.sleep(0.2)
        children = psutil.Process(proc.pid).children(recursive=True)
        assert len(children) >= 2 and proc.poll() is None
        os.killpg(proc.pid, signal.SIGINT)        # what Ctrl-C in a terminal does
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = err_path.read_text()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Error" not in err, err
    gone, alive = psutil.wait_procs(children, timeout=10)
    assert not alive

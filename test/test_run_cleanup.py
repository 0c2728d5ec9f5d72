"""formation-run leaves nothing behind in the temporary directory: the node logs and parameter
files of a run go into its bag (``<bag>/logs``) and the work folder is removed."""

from __future__ import annotations

from dds_util import formation_run, private_env


def test_a_run_removes_its_work_folder_and_keeps_the_logs_in_the_bag(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    result = formation_run("v_shape", "--t-end", "0.05", "--no-markers", "--bag-dir",
                           str(tmp_path / "bags"), "--name", "clean",
                           env=private_env(TMPDIR=str(tmp)))
    assert result.returncode == 0, result.stdout + result.stderr
    assert [p.name for p in tmp.iterdir() if p.name.startswith("formation_run_")] == []
    logs = tmp_path / "bags" / "clean" / "logs"
    assert (logs / "world.log").is_file() and (logs / "world.yaml").is_file()


class _SlowWorld:
    """A world process stand-in: exits after ``steps`` steps of ``period`` s each, reporting
    each step to ``progress`` (or never steps when ``steps`` is 0)."""

    def __init__(self, steps: int, period: float, progress) -> None:
        import time
        self.start, self.steps, self.period, self.progress = time.monotonic(), steps, period, progress
        self.returncode = None
        self.proc = self

    def wait(self, timeout: float) -> int:
        import subprocess
        import time
        time.sleep(timeout)
        done = int((time.monotonic() - self.start) / self.period) if self.steps else 0
        self.progress.advance(min(done, self.steps))
        if self.steps and done >= self.steps:
            self.returncode = 0
            return 0
        raise subprocess.TimeoutExpired("world", timeout)


class _Group:
    def failed(self):
        return []


def test_a_slow_run_that_progresses_is_never_aborted_a_stalled_one_is():
    """No wall-clock abort of a run that is only slow (before: --timeout 600 killed a slow
    hexagon_safe run); a run with no step for --timeout seconds is stopped, saying so."""
    import pytest

    from sim_world.cli.run import Progress, RunError, wait_for_world
    progress = Progress()
    slow = _SlowWorld(steps=8, period=0.25, progress=progress)      # 2 s in all, 0.25 s a step
    assert wait_for_world(_Group(), slow, 0.6, [], progress) == 0     # > stall limit overall
    progress = Progress()
    with pytest.raises(RunError, match="no step for 0.6 s"):
        wait_for_world(_Group(), _SlowWorld(steps=0, period=1.0, progress=progress), 0.6, [],
                       progress)

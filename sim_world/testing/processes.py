"""Stopping the processes a test started: SIGINT, wait, SIGKILL; then no stale shared memory.

A killed Fast DDS participant leaves its segments in ``/dev/shm``; ``fastdds shm clean``
removes the segments of processes that no longer exist.
"""

from __future__ import annotations

import os
import signal
import subprocess

from formation_ctrl.rosenv import clean_shared_memory


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    return True


def stop_process(proc: subprocess.Popen, timeout: float = 10.0, group: bool = False,
                 env: dict[str, str] | None = None) -> int:
    """Stop ``proc`` (if still running) with SIGINT; SIGKILL after ``timeout`` s.

    Args:
        proc: the process.
        timeout: how long to wait after SIGINT (s).
        group: ``proc`` leads its own process group (``start_new_session=True``): whatever of
            the group is still alive once ``proc`` has exited is killed too.
        env: environment for ``fastdds shm clean`` (run after any kill).

    Returns:
        The exit code of ``proc`` (negative: killed by that signal).
    """
    killed = False
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            (os.killpg(proc.pid, signal.SIGKILL) if group else proc.kill())
            proc.wait()
            killed = True
    if group and _group_alive(proc.pid):
        os.killpg(proc.pid, signal.SIGKILL)
        killed = True
    if killed:
        clean_shared_memory(env)
    return proc.returncode

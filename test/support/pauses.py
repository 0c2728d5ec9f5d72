"""Freezing the processes of a running ``formation-run`` (SIGSTOP, then SIGCONT) at given
scenario times: what a garbage-collection pause, a busy host or a Wi-Fi hiccup does to a
vehicle's computer (followers) or to the simulator (world).

The times are scenario times read from the run's own ``/clock`` (a best-effort subscription of
this process in the run's domain), so a pause lands at the same point of the scenario however
fast the host is; the pause itself lasts ``duration`` s of wall time. Only the processes of the
given run are signalled (children of its ``formation-run`` process, found by executable).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass
from typing import Callable

import psutil

TARGETS = ("followers", "world")


@dataclass
class Pause:
    """One pause made: scenario time at which it began (s, from /clock), its wall length (s)
    and the processes stopped."""

    t: float
    duration: float
    pids: tuple[int, ...]


def run_processes(run: subprocess.Popen, target: str) -> list[psutil.Process]:
    """The follower processes (``target='followers'``) or the world process of a run."""
    if target not in TARGETS:
        raise ValueError(f"target {target!r} is not one of {', '.join(TARGETS)}")
    name = "follower" if target == "followers" else "world"
    found = []
    for child in psutil.Process(run.pid).children(recursive=True):
        try:
            argv = child.cmdline()
        except psutil.NoSuchProcess:
            continue
        if argv and os.path.basename(argv[0]) == name or (
                len(argv) > 1 and os.path.basename(argv[1]) == name):
            found.append(child)
    return found


class ClockWatch:
    """The newest ``/clock`` of a run's domain (ns), read by a probe node of this process."""

    def __init__(self, env: dict[str, str]) -> None:
        from sim_world.testing import RosProbe
        self.probe = RosProbe(env, name="pauser")
        self.ns = -1

    def __enter__(self) -> "ClockWatch":
        self.probe.__enter__()             # rclpy loads here (loopback-only defaults first)
        from rclpy.qos import qos_profile_sensor_data
        from rosgraph_msgs.msg import Clock
        self.probe.node.create_subscription(Clock, "/clock", self._on_clock,
                                            qos_profile_sensor_data)
        return self

    def _on_clock(self, msg) -> None:
        self.ns = max(self.ns, msg.clock.sec * 10**9 + msg.clock.nanosec)

    def wait_until(self, stamp_ns: int, alive: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``/clock`` reached ``stamp_ns`` (True), ``alive()`` turns false or
        ``timeout`` s pass (False)."""
        return self.probe.spin_until(lambda: self.ns >= stamp_ns or not alive(), timeout) \
            and self.ns >= stamp_ns

    def __exit__(self, *exc) -> None:
        self.probe.__exit__(*exc)


def freeze(processes: list[psutil.Process], duration: float) -> float:
    """SIGSTOP every process, keep them stopped for ``duration`` s (wall), SIGCONT them;
    returns how long (s) they were stopped."""
    stopped = []
    for proc in processes:
        try:
            proc.send_signal(signal.SIGSTOP)
            stopped.append(proc)
        except psutil.NoSuchProcess:
            pass
    began = time.monotonic()
    try:
        time.sleep(duration)           # the pause itself (what is being simulated)
    finally:
        for proc in stopped:
            try:
                proc.send_signal(signal.SIGCONT)
            except psutil.NoSuchProcess:
                pass
    return time.monotonic() - began


def pause_run(run: subprocess.Popen, env: dict[str, str], t_start: float,
              pauses: list[tuple[float, float]], target: str = "followers",
              timeout: float = 120.0) -> list[Pause]:
    """Freeze ``target``'s processes of the running ``run`` for each ``(t, duration)`` of
    ``pauses`` (scenario time s, wall s), in order; returns the pauses made (fewer if the run
    ended first). ``t_start``: the scenario's start time (``/clock`` 0 is ``t_start``)."""
    made: list[Pause] = []
    with ClockWatch(env) as clock:
        for t, duration in sorted(pauses):
            stamp = round((t - t_start) * 1e9)
            if not clock.wait_until(stamp, lambda: run.poll() is None, timeout):
                break
            procs = run_processes(run, target)
            at = t_start + clock.ns * 1e-9
            made.append(Pause(at, freeze(procs, duration), tuple(p.pid for p in procs)))
    return made

"""Start, watch and stop the node processes of a run (no orphans, no stale shared memory).

Children are started with the venv's own executables, each in a process group of its own (a
terminal's Ctrl-C reaches only this process, which then stops every child with one signal), get
SIGTERM if this process dies (``PR_SET_PDEATHSIG``), and are stopped with one SIGINT (or the
signal this process got), then, each only after a timeout, SIGTERM and SIGKILL. Fast DDS
shared-memory segments of killed processes are removed with ``fastdds shm clean``.
"""

from __future__ import annotations

import ctypes
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from formation_ctrl import shutdown
from formation_ctrl.rosenv import clean_shared_memory

BIN = Path(sys.executable).parent
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    shutdown.defer_in_child()      # every child is a node: run_nodes() installs the handlers
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def executable(name: str) -> str:
    """Path of one of the project's executables in the running environment."""
    path = BIN / name
    if not path.exists():
        raise FileNotFoundError(f"executable '{name}' not found in {BIN}; run scripts/setup_env.sh")
    return str(path)


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path
    log: IO = field(repr=False, default=None)


class ProcessGroup:
    """The node processes of one run."""

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self.log_dir = log_dir
        self.env = env
        self.children: list[Child] = []
        self.killed_any = False

    def start(self, name: str, argv: list[str], stdout_pipe: bool = False) -> Child:
        log_path = self.log_dir / f"{name}.log"
        with shutdown.polled():        # a signal here cannot leave a child unlisted
            shutdown.check()           # stopping: start nothing more
            log = open(log_path, "w")
            proc = subprocess.Popen(argv, env=self.env, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.PIPE if stdout_pipe else log,
                                    stderr=log, text=True, preexec_fn=_die_with_parent,
                                    process_group=0)
            child = Child(name, proc, log_path, log)
            self.children.append(child)
        return child

    def failed(self) -> list[Child]:
        """Children that exited with a non-zero code."""
        return [c for c in self.children if c.proc.poll() not in (None, 0)]

    def stop(self, signum: int = signal.SIGINT, timeout: float = 10.0) -> None:
        """Stop every child still running: one ``signum`` (SIGINT or SIGTERM), and only for a
        child still alive after ``timeout`` s, SIGTERM, then after 5 s more SIGKILL. Never
        interrupted by a signal to this process (:func:`formation_ctrl.shutdown.polled`)."""
        with shutdown.polled():
            steps = [(signum, timeout)] + [(sig, 5.0) for sig in (signal.SIGTERM, signal.SIGKILL)
                                           if sig != signum]
            for sig, wait in steps:
                alive = [c for c in self.children if c.proc.poll() is None]
                if not alive:
                    break
                for c in alive:
                    try:
                        c.proc.send_signal(sig)
                    except ProcessLookupError:
                        pass
                self.killed_any |= sig == signal.SIGKILL
                deadline = time.monotonic() + wait
                for c in alive:
                    try:
                        c.proc.wait(max(0.0, deadline - time.monotonic()))
                    except subprocess.TimeoutExpired:
                        pass
            for c in self.children:
                if c.log:
                    c.log.close()
            if self.killed_any:
                clean_shared_memory(self.env)

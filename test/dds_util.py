"""The DDS helpers of the project's integration tests: they live in the package
(:mod:`sim_world.testing`, also offered to users); this module names them for the tests."""

from sim_world.testing import BIN, RosProbe, formation_run, private_env, read_bag, start_follower

__all__ = ["BIN", "ProgressReader", "RosProbe", "formation_run", "mapped_segments",
           "orphaned_segments", "private_env", "read_bag", "shm_segments", "start_follower",
           "wait_for_progress"]

SHM = "/dev/shm"


def shm_segments() -> set[str]:
    """Names of the host's Fast DDS shared-memory segments."""
    from pathlib import Path
    return {p.name for p in Path(SHM).glob("fastrtps_*")}


def mapped_segments(pid: int) -> set[str]:
    """The Fast DDS shared-memory segments process ``pid`` maps (its participant's own and
    those of the participants it sends to)."""
    from pathlib import Path

    import psutil
    return {Path(m.path).name for m in psutil.Process(pid).memory_maps(grouped=True)
            if m.path.startswith(f"{SHM}/fastrtps_")}


def orphaned_segments(segments: set[str]) -> set[str]:
    """Those of ``segments`` (still present) that no living process maps: leaked participant
    segments. Port segments (``fastrtps_port<N>``) are left out: Fast DDS keeps them for the
    next participant on that port, and ``fastdds shm clean`` keeps them too."""
    from pathlib import Path

    import psutil
    present = {s for s in segments if not s.endswith("_el") and not s.startswith("fastrtps_port")
               and (Path(SHM) / s).exists()}
    if not present:
        return set()
    mapped: set[str] = set()
    for proc in psutil.process_iter():
        try:
            mapped |= mapped_segments(proc.pid)
        except (psutil.Error, OSError):
            continue
    return present - mapped


def wait_for_progress(proc, total: int, at_least: int) -> None:
    """Read formation-run's progress bar (``proc.stderr``, a pipe) until it shows
    ``at_least`` of ``total`` steps."""
    import os
    import re
    seen = ""
    while True:
        chunk = os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
        assert chunk, "formation-run ended before the expected progress"
        seen = seen[-2000:] + chunk
        if any(int(n) >= at_least for n in re.findall(rf"\b(\d+)/{total}\b", seen)):
            return


class ProgressReader:
    """Drains formation-run's stderr (a pipe) in a thread for a test that acts while the run
    goes on (an undrained pipe fills and blocks the run), keeping the last step its progress
    bar showed; :meth:`wait_for` blocks on that, not on a sleep."""

    def __init__(self, proc, total: int):
        import re
        import threading
        self._pattern = re.compile(rf"\b(\d+)/{total}\b")
        self._changed = threading.Condition()
        self.step, self.tail, self.ended = 0, "", False
        self._thread = threading.Thread(target=self._drain, args=(proc.stderr,), daemon=True)
        self._thread.start()

    def _drain(self, pipe) -> None:
        import os
        while chunk := os.read(pipe.fileno(), 4096).decode(errors="replace"):
            with self._changed:
                self.tail = (self.tail + chunk)[-4000:]
                steps = [int(n) for n in self._pattern.findall(self.tail[-len(chunk) - 20:])]
                self.step = max([self.step, *steps])
                self._changed.notify_all()
        with self._changed:
            self.ended = True
            self._changed.notify_all()

    def wait_for(self, at_least: int, timeout: float = 120.0) -> int:
        """Block until the bar shows ``at_least`` steps (the step shown); fails if the run ends
        or ``timeout`` (s) passes first."""
        with self._changed:
            self._changed.wait_for(lambda: self.step >= at_least or self.ended, timeout)
            assert self.step >= at_least, (f"progress {self.step} < {at_least} "
                                           f"(ended: {self.ended}):\n{self.tail[-1500:]}")
            return self.step

    def join(self, timeout: float = 30.0) -> str:
        """Wait for the end of stderr (the run ended); its last 4000 characters."""
        self._thread.join(timeout)
        return self.tail

"""The DDS helpers of the project's integration tests: they live in the package
(:mod:`sim_world.testing`, also offered to users); this module names them for the tests."""

from sim_world.testing import BIN, RosProbe, formation_run, private_env, read_bag, start_follower

__all__ = ["BIN", "RosProbe", "formation_run", "private_env", "read_bag", "start_follower",
           "wait_for_progress"]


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

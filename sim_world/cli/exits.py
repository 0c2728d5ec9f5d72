"""The exit codes of the simulator's commands (``formation-mc``, ``formation-bench``,
``formation-replay --rerun``) in one place: 0 ran, 1 a scheme's world builder failed (its bug,
named), 2 bad input or an unusable cluster (one line ``PROG: error: ...``), 130 Ctrl-C."""

from __future__ import annotations

import sys
from typing import Callable


class CommandError(Exception):
    """Bad input or an unusable resource: printed as ``PROG: error: MESSAGE``, exit code 2."""


def run_command(prog: str, body: Callable[[], int]) -> int:
    """``body()``'s exit code, with :class:`CommandError` (2), a world builder's failure (1)
    and Ctrl-C (130) turned into their exit codes and one line on stderr, never a traceback."""
    from sim_world.scenario import WorldBuilderError

    try:
        return body()
    except CommandError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except WorldBuilderError as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130

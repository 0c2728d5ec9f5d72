"""One stop path for every process of the project: SIGINT and SIGTERM only *request* a stop.

ROS-free. :func:`install` replaces the handlers of SIGINT and SIGTERM (rclpy's own are not
installed, see :func:`formation_ctrl.ros.node.run_nodes`). The first signal records the
request; what happens then depends on where the main thread is:

- by default, and inside :func:`polled` (a loop that checks :func:`requested` itself, a cleanup
  that must not be torn, such as closing a bag): nothing more; the code finishes and returns;
- inside :func:`raising` (code that does not poll, e.g. a node's own step loop):
  :class:`StopRequested` is raised there; also on entering it, and on leaving a :func:`polled`
  section nested in it, if a stop was requested meanwhile (a request is never lost).

Every further SIGINT / SIGTERM is ignored (``SIG_IGN``): a second Ctrl-C while a process is
stopping cannot break what it is finishing. Children would inherit that, so a process that is
stopping starts none (:func:`check`), and a child gets both back, held until it is ready for
them (:func:`defer_in_child`; only for children that call :func:`install`). The process exits with
:func:`exit_code` (128 + signal) or 0.
"""

from __future__ import annotations

import contextlib
import signal
from typing import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequested(KeyboardInterrupt):
    """A stop was requested by ``signum`` (raised where the stop is not polled)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _State:
    signum = 0                  # first signal received, 0 = none
    modes: list[bool] = []      # innermost last: True = raising(), False = polled()


def _on_signal(signum: int, frame) -> None:
    if _State.signum:
        return                      # already stopping: ignored
    _State.signum = signum
    for sig in SIGNALS:             # even while the interpreter shuts down (it resets handlers)
        signal.signal(sig, signal.SIG_IGN)
    if _State.modes and _State.modes[-1]:
        raise StopRequested(signum)    # only the first signal ever raises


def install() -> None:
    """Handle SIGINT and SIGTERM by a stop request (call from the main thread); a signal held
    back since the process started (:func:`defer_in_child`) is delivered now."""
    for sig in SIGNALS:
        signal.signal(sig, _on_signal)
    for sig in SIGNALS:   # one at a time: when both were held, the first (SIGINT) is handled as
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {sig})   # it is unblocked, and its SIG_IGN
        # discards the other, held one (both at once: "Signal 15 ignored due to race condition")


def requested() -> int:
    """The signal number that requested the stop, 0 if none."""
    return _State.signum


@contextlib.contextmanager
def _mode(raise_: bool) -> Iterator[None]:
    if raise_:
        check()
    _State.modes.append(raise_)
    try:
        yield
    finally:
        _State.modes.pop()
    if _State.modes and _State.modes[-1]:
        check()         # back in raising(): a stop recorded meanwhile is raised now


def polled() -> contextlib.AbstractContextManager[None]:
    """Within: a signal only records the request; the code polls :func:`requested`."""
    return _mode(False)


def raising() -> contextlib.AbstractContextManager[None]:
    """Within: the first signal raises :class:`StopRequested` where the main thread is."""
    return _mode(True)


def check() -> None:
    """Raise :class:`StopRequested` if a stop was requested (for polling code)."""
    if _State.signum:
        raise StopRequested(_State.signum)


def defer_in_child() -> None:
    """In a child's ``preexec_fn``: SIGINT / SIGTERM back to their default, and blocked until
    the child's :func:`install`, so a signal that arrives while the child is still starting
    (importing) is held and then delivered to its handler, not a traceback or a kill."""
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)


def exit_code(signum: int) -> int:
    """Shell convention for a process ended by a signal: 128 + signal (130 SIGINT, 143 SIGTERM)."""
    return 128 + int(signum)

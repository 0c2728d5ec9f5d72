"""Stamps of a run (ROS-free): the one place that turns times into nanoseconds and back.

World step k carries the header stamp ``k * dt_ns`` ns (ROS time, ``dt_ns = round(dt * 1e9)``),
and its scenario time is ``t_start + k * dt`` s, the same float the offline simulator uses. A
ROS ``builtin_interfaces/Time`` (or ``rosgraph_msgs/Clock``, a message header) is
``(sec, nanosec)`` with ``nanosec`` in [0, 1e9).
"""

from __future__ import annotations

from typing import Any

import numpy as np

NS_PER_S = 1_000_000_000


def dt_to_ns(dt: float) -> int:
    """Step length ``dt`` (s) in whole nanoseconds."""
    return int(round(dt * 1e9))


def step_stamp_ns(k: int | np.ndarray, dt: float) -> int | np.ndarray:
    """Header stamp (ns) of world step k with step dt (s): ``k * round(dt * 1e9)``."""
    return k * dt_to_ns(dt)


def time_of_ns(ns: int, t_start: float, dt: float) -> float:
    """Scenario time (s) of a stamp in ns; on the step grid exactly ``t_start + k * dt``, the
    same float the offline simulator uses."""
    k, rem = divmod(ns, dt_to_ns(dt))
    return t_start + k * dt if rem == 0 else t_start + ns * 1e-9


def times_of_ns(ns: np.ndarray, t_start: float, dt: float) -> np.ndarray:
    """:func:`time_of_ns` of an array of stamps (ns); ``dt <= 0`` (unknown): ``t_start + ns``."""
    ns = np.asarray(ns, dtype=np.int64)
    dt_ns = dt_to_ns(dt)
    if dt_ns <= 0:
        return t_start + ns * 1e-9
    k, rem = np.divmod(ns, dt_ns)
    return np.where(rem == 0, t_start + k * dt, t_start + ns * 1e-9)


def split_ns(ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a time in ns (floor division, so nanosec is in [0, 1e9))."""
    ns = int(ns)
    return ns // NS_PER_S, ns % NS_PER_S


def stamp_ns(time: Any) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` (anything with ``sec`` and ``nanosec``)."""
    return int(time.sec) * NS_PER_S + int(time.nanosec)


def stamp_of(msg: Any) -> int:
    """Header stamp (ns) of a stamped message (``msg.header.stamp``), a Clock or a Time."""
    if hasattr(msg, "header"):
        return stamp_ns(msg.header.stamp)
    return stamp_ns(getattr(msg, "clock", msg))

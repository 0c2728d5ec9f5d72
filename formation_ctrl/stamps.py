"""Step stamps of a run (ROS-free): world step k carries the stamp ``k * dt_ns`` ns (ROS time),
and scenario time is ``t_start + k * dt`` s, the same float the offline simulator uses."""

from __future__ import annotations


def dt_to_ns(dt: float) -> int:
    """Step length ``dt`` (s) in whole nanoseconds."""
    return int(round(dt * 1e9))


def time_of_ns(ns: int, t_start: float, dt: float) -> float:
    """Scenario time (s) of a stamp in ns; on the step grid exactly ``t_start + k * dt``, the
    same float the offline simulator uses."""
    k, rem = divmod(ns, dt_to_ns(dt))
    return t_start + k * dt if rem == 0 else t_start + ns * 1e-9

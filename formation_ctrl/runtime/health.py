"""Health monitor of a follower's controller (ROS-free): detects a controller that degrades and
decides when it may take over again.

A follower's runtime asks the monitor after every controller step. A check trips when

* the command is not finite, or the position error or leader-term estimate turns non-finite
  after having been finite (NaN / inf never leaves a follower);
* the position error (m) exceeds ``max_position_error`` or 1.5 times the first error seen
  (a formation that starts far off is not a fault; one that runs away is);
* the leader-term estimate (NN: Delta_hat) exceeds ``max_estimate`` in any component;
* speed or yaw rate (or steering) stays saturated for more than ``saturation_time`` s;
* the heading command flips (``heading_flip``, the divergence alarm) more than ``max_flips``
  times within ``flip_window`` s;
* the position error grew by more than ``max_error_growth * growth_window`` over the last
  ``growth_window`` s (when ``max_error_growth`` > 0): a follower whose slot moves at most at
  v_s (its vehicle class's envelope, :func:`formation_ctrl.vehicle_class.follower_health`) and
  that drives towards it cannot lose ground faster than v_s; faster, it drives away (a runaway),
  and it trips before it got far: within its class's braking distance of there it stands still.

After a trip the runtime brakes the vehicle (the same safe stop as a lost leader) and reports
``fault`` with the reason. Once the inputs have been healthy for ``recover_time`` s (the vehicle
braking meanwhile) the controller is rebuilt from the last learned state that was recorded at
least one ``snapshot_period`` before the trip (a state taken just before a trip may already be
corrupted) and takes over in **rejoin** mode (:meth:`HealthMonitor.start_rejoin`), as after any
outage of its control longer than ``REJOIN_AFTER`` (braking for a stale reference, a pause of the
follower): the follower drives back to its slot within its vehicle's limits, so the checks that a
follower far from its slot fails by construction are replaced while it closes in: the position
error may not exceed twice its value at the start of the rejoin (instead of the run's bound), and
saturation is expected (not checked); non-finite values, the estimate bound and heading flips are
checked as always. The rejoin ends, and normal checking resumes, once the position error is below
``rejoin_tolerance``; a rejoin that has not got there after ``rejoin_time`` s trips. Each trip is
counted (``trips``); a trip can no longer follow from the first one by construction (the braked
follower behind its slot is rejoining, not "beyond 100 m"), so ``max_trips`` counts trips that
recur: after that many the follower stays stopped (a controller that keeps diverging on this host
is not retried forever). The run's error bound is never re-based to a later, larger error.

Defaults (decision, measured on every shipped scenario offline, see README "Robustness"): no
shipped run comes near them: position error <= 1.0x its first value, |Delta_hat| <= 36,
saturation runs <= 1.6 s, 0 heading flips; the hostile-test divergences reached 250-523 m,
|Delta_hat| 5.9e4 (332 with the NN weight projection), 883 of 1017 steps saturated and 15 flips;
real-time runs on a starved host tripped 2-6 s in on "4 heading flips within 2 s".

Arrays carry a leading row axis (one row per follower of a batch); a single follower is a batch
of one.
"""

from __future__ import annotations

import math
from dataclasses import field, make_dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.params import ParamSpec

PARAMETERS: list[ParamSpec] = [
    ParamSpec("health.enabled", True, "health monitor on/off (trip: brake to rest, status fault)"),
    ParamSpec("health.max_position_error", 100.0, "trip when the position error exceeds this (m) "
              "and 1.5 times the first error seen", 0.1, 1e6),
    ParamSpec("health.max_estimate", 200.0, "trip when a component of the leader-term estimate "
              "exceeds this (NN Delta_hat, m/s or rad/s)", 1e-3, 1e9),
    ParamSpec("health.saturation_time", 3.0, "trip after speed or yaw rate stayed saturated this "
              "long (s)", 0.01, 1e4),
    ParamSpec("health.max_flips", 3, "trip when the heading command flips more often than this "
              "within health.flip_window", 0, 100000),
    ParamSpec("health.flip_window", 2.0, "window of the heading-flip count (s)", 0.01, 1e4),
    ParamSpec("health.recover_time", 2.0, "healthy inputs this long (s) after a trip before the "
              "rebuilt controller takes over again (rejoining its slot)", 0.0, 1e4),
    ParamSpec("health.max_trips", 3, "after this many trips the follower stays stopped (a "
              "restart clears it)", 1, 1000),
    ParamSpec("health.rejoin_tolerance", 1.0, "a rejoining follower (after a trip or an outage) "
              "is back in normal control once its position error is below this (m)", 0.0, 1e6),
    ParamSpec("health.rejoin_time", 30.0, "a rejoin that has not come within "
              "health.rejoin_tolerance after this long (s) trips", 0.1, 1e5),
    ParamSpec("health.max_error_growth", 0.0, "trip when the position error grew faster than "
              "this over health.growth_window (m/s; the follower drives away from its slot: "
              "faster than its slot can move; 0 = off)", 0.0, 1e6),
    ParamSpec("health.growth_window", 1.0, "window of the error-growth check (s)", 0.01, 1e3),
    ParamSpec("health.snapshot_period", 1.0, "the learned state is recorded this often (s); a "
              "recovery restores the one at least this old at the trip", 0.01, 1e4),
]
PARAM_NAMES = frozenset(p.name for p in PARAMETERS)
REJOIN_AFTER = 0.5      # s: a follower out of command longer than this (a pause held up to it) rejoins
SATURATION_FIELDS = ("speed_saturated", "yaw_rate_saturated", "steering_saturated")


def _limits_from(params: Mapping[str, Any]) -> "HealthLimits":
    """Limits from the flat ``health.*`` parameters (defaults for the missing ones)."""
    return HealthLimits(**{p.name[7:]: params.get(p.name, p.default) for p in PARAMETERS})


# The monitor's bounds, one field per ``health.*`` parameter (same names without the prefix,
# same defaults: PARAMETERS is the one list); ``HealthLimits.from_params(params)`` reads them.
HealthLimits = make_dataclass(
    "HealthLimits", [(p.name[7:], type(p.default), field(default=p.default)) for p in PARAMETERS],
    frozen=True, namespace={"from_params": staticmethod(_limits_from),
                            "__doc__": "The health monitor's bounds (module docstring)."})


def _row_array(value: Any, rows: int) -> np.ndarray:
    """``value`` as a float array with a leading row axis (NaN where absent)."""
    if value is None:
        return np.full((rows, 1), np.nan)
    a = np.asarray(value, dtype=float)
    return a.reshape(rows, -1) if a.size else np.zeros((rows, 0))


class HealthMonitor:
    """Trip detection and recovery timing for ``rows`` followers stepped together."""

    def __init__(self, limits: HealthLimits, dt: float, rows: int = 1) -> None:
        self.limits, self.dt, self.rows = limits, dt, rows
        self.first_error = np.full(rows, np.nan)
        self.first_seen = False                            # every row's first error is noted
        self.estimate_seen = np.zeros(rows, dtype=bool)    # NaN before a controller starts is fine
        self.saturated_steps = np.zeros(rows, dtype=int)
        # the last max_flips + 1 heading-flip times of each row (s; -inf: none yet)
        self.flip_times = np.full((rows, limits.max_flips + 1), -np.inf)
        self.flip_count = np.zeros(rows, dtype=int)
        self.tripped = np.zeros(rows, dtype=bool)
        self.reason: list[str] = [""] * rows
        self.trips = np.zeros(rows, dtype=int)
        self.healthy_since: list[float | None] = [None] * rows
        self.rejoining = np.zeros(rows, dtype=bool)
        self.rejoin_since = np.full(rows, np.nan)      # s, scenario time the rejoin began
        self.rejoin_error = np.full(rows, np.nan)      # m, the position error at its start
        # position errors of the last growth_window s (ring, oldest at growth_next; NaN: none)
        self.growth_steps = max(1, int(round(limits.growth_window / dt)))
        self.error_ring = np.full((rows, self.growth_steps), np.nan)
        self.time_ring = np.full(self.growth_steps, np.nan)   # s, the check of each column
        self.growth_next = 0
        self.growth = np.zeros(rows)                   # m/s, the error growth of the last check

    def check(self, t: float, commands: np.ndarray, status: Mapping[str, Any]) -> list[str]:
        """Check one step of every row; trip the rows that fail.

        Args:
            t: scenario time of the step (s).
            commands: ``(rows, 6)`` commands the controller produced.
            status: status fields as arrays with a leading row axis (``position_error``,
                ``leader_term_estimate``, the ``*_saturated`` flags, ``heading_flip``); missing
                fields are not checked.

        Returns:
            The reason per row ("" = healthy), for the rows checked now.
        """
        reasons = [""] * self.rows
        if not self.limits.enabled:
            return reasons
        lim = self.limits
        cmd = np.asarray(commands, dtype=float).reshape(self.rows, -1)
        err = _row_array(status.get("position_error"), self.rows)[:, 0]
        est = _row_array(status.get("leader_term_estimate"), self.rows)
        if not self.first_seen:
            fresh = np.isnan(self.first_error) & np.isfinite(err)
            self.first_error[fresh] = err[fresh]
            self.first_seen = not np.isnan(self.first_error).any()
        if self.rejoining.any():
            self._follow_rejoin(t, err)
        seen_before = self.estimate_seen.copy()
        if est.size:
            self.estimate_seen |= np.all(np.isfinite(est), axis=1)
        sat = np.zeros(self.rows, dtype=bool)
        for name in SATURATION_FIELDS:
            if name in status:
                sat |= np.asarray(status[name], dtype=bool).reshape(self.rows)
        self.saturated_steps = np.where(sat & ~self.rejoining, self.saturated_steps + 1, 0)
        flips = (np.asarray(status["heading_flip"], dtype=bool).reshape(self.rows)
                 if "heading_flip" in status else np.zeros(self.rows, dtype=bool))
        if flips.any():
            rows = np.flatnonzero(flips)
            self.flip_times[rows, self.flip_count[rows] % self.flip_times.shape[1]] = t
            self.flip_count[rows] += 1
        recent = np.sum(self.flip_times > t - lim.flip_window, axis=1)
        self._note_growth(t, err)
        checked = est if est.size else np.zeros((self.rows, 0))
        for i in np.flatnonzero(self._suspect(cmd, err, checked, seen_before, recent)):
            reasons[i] = self._reason(i, cmd[i], err[i],
                                      est[i] if seen_before[i] else est[i, :0], int(recent[i]))
            if reasons[i]:
                self.trip(i, reasons[i])
        for i in np.flatnonzero(self.rejoining & ~self.tripped):
            if t - self.rejoin_since[i] > lim.rejoin_time:
                reasons[i] = (f"rejoin: position error {err[i]:.3g} m, not within "
                              f"{lim.rejoin_tolerance:g} m after {lim.rejoin_time:g} s")
                self.trip(i, reasons[i])
        return reasons

    def _note_growth(self, t: float, err: np.ndarray) -> None:
        """The error growth rate (m/s) since the check growth_window s ago (the time elapsed
        since, not the number of checks: checks skipped while braking or paused do not
        compress it), then store ``err`` at ``t``."""
        if self.limits.max_error_growth <= 0:
            return
        old, t_old = self.error_ring[:, self.growth_next], self.time_ring[self.growth_next]
        elapsed = t - t_old if np.isfinite(t_old) else np.nan
        with np.errstate(invalid="ignore"):
            self.growth = np.where(np.isfinite(old) & np.isfinite(err) & (elapsed > 0),
                                   (err - old) / elapsed, 0.0)
        self.error_ring[:, self.growth_next] = err
        self.time_ring[self.growth_next] = t
        self.growth_next = (self.growth_next + 1) % self.growth_steps

    def start_rejoin(self, i: int, t: float) -> None:
        """Row ``i``'s controller takes over again at scenario time ``t`` (s) after a trip or
        an outage: it is rejoining its slot (module docstring) until its position error is
        below ``rejoin_tolerance``."""
        self.rejoining[i], self.rejoin_since[i], self.rejoin_error[i] = True, t, np.nan
        self.saturated_steps[i] = 0

    def _follow_rejoin(self, t: float, err: np.ndarray) -> None:
        """Note each rejoining row's error at its start; end the rejoins that arrived."""
        rows = self.rejoining & np.isfinite(err)
        start = rows & np.isnan(self.rejoin_error)
        self.rejoin_error[start] = err[start]
        done = rows & (err <= self.limits.rejoin_tolerance)
        self.rejoining[done] = False
        self.saturated_steps[done] = 0

    def error_bound(self) -> np.ndarray:
        """The position error (m) each row may not exceed now: ``max_position_error`` and 1.5x
        the first error seen, or twice the error at the start of a rejoin while rejoining."""
        lim, first = self.limits, self.first_error
        bound = np.where(np.isfinite(first), np.maximum(lim.max_position_error, 1.5 * first),
                         lim.max_position_error)
        rejoin = self.rejoining & np.isfinite(self.rejoin_error)
        return np.where(rejoin, np.maximum(bound, 2.0 * self.rejoin_error), bound)

    def _suspect(self, cmd: np.ndarray, err: np.ndarray, est: np.ndarray,
                 est_seen: np.ndarray, recent_flips: np.ndarray) -> np.ndarray:
        """Rows that fail a check (vectorized; :meth:`_reason` then names the check)."""
        lim = self.limits
        first = self.first_error
        bound = self.error_bound()
        with np.errstate(invalid="ignore"):
            bad = ~np.all(np.isfinite(cmd), axis=1)
            bad |= np.isfinite(first) & ~np.isfinite(err)
            bad |= np.isfinite(err) & (err > bound)
            if est.shape[1]:
                bad |= est_seen & ~(np.abs(est).max(axis=1) <= lim.max_estimate)
        bad |= self.saturated_steps * self.dt > lim.saturation_time
        bad |= recent_flips > lim.max_flips
        if lim.max_error_growth > 0:
            bad |= self.growth > lim.max_error_growth
        return bad

    def _reason(self, i: int, cmd: np.ndarray, err: float, est: np.ndarray, flips: int) -> str:
        lim = self.limits
        if not np.all(np.isfinite(cmd)):
            return "non-finite command"
        if math.isfinite(self.first_error[i]) and not math.isfinite(err):
            return "non-finite position error"
        if est.size and not np.all(np.isfinite(est)):
            return "non-finite leader-term estimate"
        bound = float(self.error_bound()[i])
        if math.isfinite(err) and err > bound:
            return f"position error {err:.3g} m beyond {bound:.3g} m"
        if est.size and np.max(np.abs(est)) > lim.max_estimate:
            return f"leader-term estimate {np.max(np.abs(est)):.3g} beyond {lim.max_estimate:g}"
        if self.saturated_steps[i] * self.dt > lim.saturation_time:
            return f"saturated for more than {lim.saturation_time:g} s"
        if flips > lim.max_flips:
            return f"{flips} heading flips within {lim.flip_window:g} s"
        if lim.max_error_growth > 0 and self.growth[i] > lim.max_error_growth:
            return (f"position error growing at {self.growth[i]:.3g} m/s over "
                    f"{lim.growth_window:g} s, faster than its slot can move "
                    f"({lim.max_error_growth:.3g} m/s): driving away")
        return ""

    def trip(self, i: int, reason: str) -> None:
        """Row ``i`` is faulted (counted once per trip; a rejoin in progress ends)."""
        if not self.tripped[i]:
            self.trips[i] += 1
        self.tripped[i], self.reason[i] = True, reason
        self.healthy_since[i] = None
        self.rejoining[i] = False

    def inputs(self, t: float, healthy: Sequence[bool] | bool) -> np.ndarray:
        """Note whether each tripped row's inputs are healthy at t; returns the rows that may
        take over again now (healthy for ``recover_time`` s)."""
        ok = np.broadcast_to(np.asarray(healthy, dtype=bool), (self.rows,))
        ready = np.zeros(self.rows, dtype=bool)
        for i in np.flatnonzero(self.tripped):
            if not ok[i]:
                self.healthy_since[i] = None
                continue
            if self.healthy_since[i] is None:
                self.healthy_since[i] = t
            ready[i] = t - self.healthy_since[i] >= self.limits.recover_time - 1e-9
        return ready

    def may_recover(self, i: int) -> bool:
        """False once row ``i`` tripped ``max_trips`` times: it stays stopped."""
        return self.trips[i] < self.limits.max_trips

    def recovered(self, i: int, t: float) -> None:
        """Row ``i``'s controller was rebuilt and takes over at scenario time ``t`` (s),
        rejoining its slot: watch it afresh (the run's error bound stays the one of the first
        error seen: a recovery far off is no new start)."""
        self.tripped[i], self.reason[i], self.healthy_since[i] = False, "", None
        self.flip_times[i] = -np.inf
        self.flip_count[i] = 0
        self.error_ring[i] = np.nan
        self.estimate_seen[i] = False
        self.start_rejoin(i, t)


def status_rows(status: Mapping[str, Any]) -> dict[str, Any]:
    """One follower's status dict as the row-axis arrays :meth:`HealthMonitor.check` takes."""
    return {k: [status[k]] for k in ("position_error", "leader_term_estimate", "heading_flip",
                                     *SATURATION_FIELDS) if k in status}


class LearnedStateHistory:
    """The learned state of one controller recorded every ``period`` s; :attr:`good` is the one
    at least a period old (restored after a trip)."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.last_t = -math.inf
        self.pending: dict[str, np.ndarray] | None = None
        self.good: dict[str, np.ndarray] | None = None

    def record(self, t: float, controller: Any) -> None:
        """Record the controller's learned state if a period has passed (healthy steps only;
        a controller that learns nothing leaves :attr:`good` None)."""
        if t - self.last_t < self.period:
            return
        state = controller.learned_state()
        if not state:
            return
        self.good, self.pending = self.pending, {
            k: np.array(v, copy=True) for k, v in state.items()}
        self.last_t = t

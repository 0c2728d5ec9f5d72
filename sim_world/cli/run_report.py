"""The short report formation-run prints after a run, read back from the bag (its table,
the run's ``/formation/summary`` and the pass/fail reasons)."""

from __future__ import annotations

from pathlib import Path

from formation_ctrl.bag import BagData
from formation_ctrl.commands import COMMAND_SUFFIXES
from formation_ctrl.evaluation import EvaluationError, evaluate
from formation_ctrl.evaluation.gates import apply_thresholds, check_thresholds


def topic_counts(data: BagData) -> dict[str, int]:
    """Messages per topic of a bag read by :func:`formation_ctrl.bag.read_bag`."""
    return {name: t.count for name, t in data.topics.items()}


DEFAULT_MAX_MISSED = 0.2    # share of a follower's commands a real-time run may miss (late
#   commands are covered by the world holding the last one; a run that loses a fifth of them,
#   like one that missed 2024 of 2050, fails; 5 % failed healthy 3-follower runs on loopback)


def recorded_until(bag_path: Path, setup) -> str:
    """How far a (truncated) bag holds the run: ``the bag holds the run up to t = 4.21 s (step
    472 of 2550)`` (its last readable ``/clock`` step), or ``the bag holds no step of the
    run``."""
    from formation_ctrl.bag import BagError, read_bag
    try:
        clock = read_bag(bag_path, topics=["/clock"]).topics.get("/clock")
        stamp = clock.decode(clock.count - 1).clock if clock is not None and clock.count else None
    except BagError:
        stamp = None
    if stamp is None:
        return "the bag holds no step of the run"
    k = round((stamp.sec * 10**9 + stamp.nanosec) / round(setup.dt * 1e9))
    return (f"the bag holds the run up to t = {setup.time(k):.2f} s (step {k + 1} of "
            f"{setup.n_steps})")


def report_bag(bag_path: Path, setup, max_missed: float = DEFAULT_MAX_MISSED) -> int:
    """Print final/worst formation error per follower, misses and the bag path; 0 if the bag is
    complete and the run passed (:func:`run_failures`), else 1 (the report says why)."""
    try:
        evaluation = evaluate(bag_path)
    except EvaluationError as err:
        print(f"bag {bag_path}: cannot be evaluated: {err}")
        return 1
    report = evaluation.report
    recorded = report.get("summary") or {}
    run = report["run"]
    made = int(recorded.get("steps", setup.n_steps))        # the steps the world made
    steps = f"{made} of {setup.n_steps}" if made < setup.n_steps else f"{setup.n_steps}"
    print(f"run {run['run_id']}: {setup.scenario['name']} ({run['scheme']}, "
          f"{run['preset'] or 'default'}), {steps} steps of {setup.dt} s, mode "
          f"{run['mode']}, x{recorded.get('real_time_factor', float('nan')):.1f} real time")
    steady = report["windows"].get("steady")
    print(f"{'follower':>8} {'final |e| m':>12} {'worst |e| m':>12} "
          f"{'worst steady m':>15} {'misses':>7}"
          + (f"   (steady = t in [{steady[0]:g}, {steady[1]:g}] s)" if steady else ""))
    for f in setup.follower_names:
        fr = report["followers"].get(f)
        if fr is None:
            print(f"{f:>8} {'no data':>12}")
            continue
        w = fr["windows"]
        worst_steady = w.get("steady", {}).get("max_position_error", float("nan"))
        misses = (recorded.get("misses") or {}).get(f, fr["commands"]["missed"])
        print(f"{f:>8} {fr['final']['position_error']:12.4f} "
              f"{w['all']['max_position_error']:12.4f} {worst_steady:15.4f} {misses:>7}")
    sep = report["formation"].get("min_separation") or {}
    if sep.get("distance") is not None:
        print(f"minimum distance between two vehicles: {sep['distance']:.3f} m "
              f"({'–'.join(sep.get('pair', []))} at t = {sep.get('t', float('nan')):.2f} s)")
    for f, periods in (recorded.get("lost") or {}).items():
        spans = ", ".join(f"steps {a}-{b if b >= 0 else 'end'}" for a, b in periods)
        print(f"follower {f} was lost: {spans}")
    for f in setup.follower_names:
        line = outage_line(f, report["followers"].get(f), recorded, setup)
        if line:
            print(line)
    lat = recorded.get("latency") or {}
    if lat:
        print(f"pose->command latency: median {lat['median_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms")
    worst = worst_window(recorded, setup)
    if worst:
        print(f"missed commands per {worst[3]:g} s window after the first second: worst "
              f"{worst[0]} {100 * worst[1]:.1f} % (from t = {worst[2]:g} s)")
    print(f"bag: {bag_path}")
    if not recorded:
        print("bag incomplete: no /formation/summary (the world did not finish)")
        return 1
    counts = topic_counts(evaluation.run.bag)   # the bag as read for the evaluation
    per_step = {t: c for t, c in counts.items() if not t.startswith("/formation/")}
    incomplete = {t: c for t, c in per_step.items() if c != made}
    if recorded.get("mode") == "realtime":   # a real-time follower may skip a pose: not a defect
        incomplete = {t: c for t, c in incomplete.items()
                      if not t.endswith(("/status",) + COMMAND_SUFFIXES)}
    if incomplete:
        print("bag incomplete: " + ", ".join(f"{t} {c}/{made}"
                                             for t, c in sorted(incomplete.items())))
    failures = run_failures(report, setup, max_missed)
    for reason in failures:
        print(f"FAILED: {reason}")
    return 1 if failures or incomplete else 0


def worst_window(recorded: dict, setup) -> tuple[str, float, float, float] | None:
    """The worst share of missed commands in one window of the world's ``misses_per_window``
    (real time; from the first second on): (follower, share, window start s, window s)."""
    windows = recorded.get("misses_per_window") or {}
    steps = int(recorded.get("miss_window_steps") or 0)
    if recorded.get("mode") != "realtime" or not steps or not windows:
        return None
    skip = round(1.0 / setup.dt)
    n = int(recorded.get("steps") or setup.n_steps)
    best = None
    for f, counts in windows.items():
        for i, c in enumerate(counts):
            size = min(steps, n - skip - i * steps)
            share = c / size if size > 0 else 0.0
            if best is None or share > best[1]:
                best = (f, share, setup.t_start + (skip + i * steps) * setup.dt,
                        steps * setup.dt)
    return best


def lost_seconds(recorded: dict, follower: str, setup) -> tuple[float, bool]:
    """Time (s) the world reported ``follower`` lost (no command for ``lost_after_time``; its
    vehicle braking), and whether it was still lost at the end."""
    spans = (recorded.get("lost") or {}).get(follower) or []
    steps = int(recorded.get("steps") or setup.n_steps)
    total = sum((b if b >= 0 else steps) - a for a, b in spans) * setup.dt
    return total, any(b < 0 for _, b in spans)


def outage_line(follower: str, fr: dict | None, recorded: dict, setup) -> str:
    """One line of how long ``follower`` was out of command (empty if never): braking after a
    trip or for a stale reference (its statuses), lost (the world), and how it ended."""
    out = (fr or {}).get("outage") or {}
    lost, lost_at_end = lost_seconds(recorded, follower, setup)
    fault, stale = out.get("fault_s", 0.0), out.get("stale_s", 0.0)
    if not (fault or stale or lost):
        return ""
    ended = ("still out at the end" if lost_at_end or not out.get("ended_in_command", True)
             else "back in command")
    return (f"follower {follower} out of command {fault + stale + lost:.2f} s (health-monitor "
            f"trip {fault:.2f} s, stale reference {stale:.2f} s, lost {lost:.2f} s); {ended}")


def run_failures(report: dict, setup, max_missed: float = DEFAULT_MAX_MISSED) -> list[str]:
    """Why a complete run failed ([] = passed): the bag's read problems (e.g. two runs mixed),
    the world stopped early, a follower lost and not back by the end, tripped and still stopped
    at the end (its last status ``fault``; a follower that recovered and rejoined passes, the
    summary says how long it was out), missing more than ``max_missed`` of its commands, or a
    gate of the scenario's ``thresholds:`` exceeded (:mod:`formation_ctrl.evaluation.gates`)."""
    recorded = report.get("summary") or {}
    out = [f"bag problem: {p}" for p in report["problems"]]
    if recorded.get("aborted"):
        out.append(f"the world stopped the run: {recorded['aborted']}")
    out += [f"follower {f} was lost and did not come back" for f in setup.follower_names
            if lost_seconds(recorded, f, setup)[1]]
    n = max(1, int(recorded.get("steps") or setup.n_steps))
    for f, missed in (recorded.get("misses") or {}).items():
        if missed / n > max_missed:
            out.append(f"follower {f} missed {missed} of {n} commands ({100 * missed / n:.1f} %, "
                       f"limit {100 * max_missed:g} %, --max-missed)")
    for f, fr in report["followers"].items():
        ended = (fr.get("outage") or {}).get("ended_in_command", True)
        if fr.get("faults") and not ended:   # a health-monitor trip it did not recover from
            out.append(f"follower {f} tripped its health monitor and was still stopped at the "
                       f"end ({fr['faults']} status(es) with a fault)")
    thresholds = setup.scenario.get("thresholds") or {}
    if isinstance(thresholds, dict) and set(thresholds) - {"window"}:
        try:
            apply_thresholds(report, check_thresholds(thresholds, "scenario thresholds"))
        except EvaluationError as err:
            return out + [str(err)]
        out += [f"scenario gate {c['name']}: {c['value']} (limit {c['op']} {c['limit']:g}, "
                f"window {c['window']})" for c in report["checks"] if not c["passed"]]
    return out

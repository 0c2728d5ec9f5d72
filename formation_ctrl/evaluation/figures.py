"""Seed-style PNG figures of an evaluation (seed 000 Fig. 5.2 / 5.3 style, matplotlib Agg).

Trajectories to scale with formation snapshots, specification convergence, commands against
the reference velocity, leader-term estimate against truth, and the position errors in
reference axes. What is drawn follows the specification kind of the followers and the command
kind of the run, never the scheme name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from formation_ctrl.evaluation.follower import MOTION_LABELS
from formation_ctrl.evaluation.report import Evaluation
from formation_ctrl.pose import planar
from formation_ctrl.slots import VIRTUAL_LEADER


def _snapshot_times(t: np.ndarray, n: int = 12) -> np.ndarray:
    t0 = max(0.0, float(t[0])) if t[-1] > 0 else float(t[0])
    return np.linspace(t0, float(t[-1]), n)


def make_figures(ev: Evaluation, out_dir: str | Path, snapshots: int = 12) -> list[Path]:
    """Write the seed-style PNG figures into ``out_dir``; returns their paths.

    ``trajectories.png`` (to scale, formation snapshots at regular times), ``spec.png``
    (formation specification convergence), ``commands.png`` (commanded speed and yaw rate vs
    the leader's), ``estimate.png`` (leader-term estimate vs truth, when recorded),
    ``reference_motion.png`` (the reference's velocity, yaw rate and accelerations as the
    followers estimate them, vs the odometry; when the statuses carry the estimate) and
    ``position_errors.png`` (longitudinal/lateral errors in reference axes).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = ev.run
    fes = list(ev.followers.values())
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    written = []
    ref_names = sorted({r for f in run.followers for r in run.references[f]})
    title = f"{run.info.get('run_id') or run.path.name} ({run.scheme})"
    # virtual-leader specifications: a shape around the VLs (polygon, angle theta)
    vl = bool(fes) and all(int(fe.kind[-1]) == VIRTUAL_LEADER for fe in fes)

    # trajectories to scale with snapshots
    fig, ax = plt.subplots(figsize=(11, 6))
    for r in ref_names:
        p = run.poses[r].values
        ax.plot(p[:, 0], p[:, 1], "k-", lw=1.2, label=f"{r} (reference)")
    for i, fe in enumerate(fes):
        c = colors[i % len(colors)]
        ax.plot(fe.own[:, 0], fe.own[:, 1], "-", color=c, lw=1.0, label=f"{fe.name} trajectory")
        ax.plot(fe.geometry["p_des"][:, 0], fe.geometry["p_des"][:, 1], "--", color=c, lw=0.7,
                alpha=0.7, label=f"{fe.name} commanded slot")
    t_ref = fes[0].t
    for j, ts in enumerate(_snapshot_times(t_ref, snapshots)):
        pts = []
        for fe in fes:
            k = int(np.clip(np.searchsorted(fe.t, ts), 0, len(fe.t) - 1))
            pts.append(fe.own[k, :2])
            ax.plot(*fe.own[k, :2], "o", ms=4, mfc="none", color="0.3")
            ax.plot(*fe.geometry["p_des"][k], "x", ms=4, color="0.5")
        k0 = int(np.clip(np.searchsorted(fes[0].t, ts), 0, len(fes[0].t) - 1))
        refs_k = fes[0].refs[k0, :, :2]
        lead = refs_k[0]
        ax.plot(refs_k[:, 0], refs_k[:, 1], "ks-", ms=4, lw=0.8)
        if vl:                                      # the shape itself: closed polygon
            poly = np.array([*pts, pts[0]])
            ax.plot(poly[:, 0], poly[:, 1], "-", color="0.6", lw=0.5)
        else:                                       # leader-follower: lines of sight
            for pt in pts:
                ax.plot([lead[0], pt[0]], [lead[1], pt[1]], "-", color="0.6", lw=0.5)
        ax.annotate(f"{j + 1}", lead, textcoords="offset points", xytext=(4, 6), fontsize=7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Formation trajectories (to scale), snapshots 1..{snapshots} at "
                 f"t = {_snapshot_times(t_ref, snapshots)[0]:.2f}..{t_ref[-1]:.2f} s — {title}")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    written.append(_save(fig, out / "trajectories.png"))

    # specification convergence
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i, fe in enumerate(fes):
        c = colors[i % len(colors)]
        g = fe.geometry
        axs[0].plot(fe.t, g["d"], color=c, label=f"d {fe.name}")
        axs[0].plot(fe.t, g["d_c"], "--", color=c, lw=0.8)
        axs[1].plot(fe.t, g["phi"], color=c, label=f"{'θ' if vl else 'φ'} {fe.name}")
        axs[1].plot(fe.t, g["phi_c"], "--", color=c, lw=0.8)
    written.append(_finish_pair(fig, axs, ("distance (m)", "angle (rad)"),
                                "Convergence of formation specifications (dashed: commanded)",
                                out / "spec.png"))

    # commands vs leader (cars: acceleration and steering, the seed's control-signal figure)
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    lead = ref_names[0] if ref_names else None
    cars = set(run.command_kind.values()) == {"drive"}
    for i, fe in enumerate(fes):
        cmd = run.cmds.get(fe.name)
        if cmd is None:
            continue
        tc = run.time(cmd.stamp_ns)
        car = run.command_kind.get(fe.name) == "drive"
        c = colors[i % len(colors)]
        axs[0].plot(tc, cmd.values[:, 0], color=c, label=f"{'a' if car else 'ū'} {fe.name}")
        axs[1].plot(tc, cmd.values[:, 1 if car else 5], color=c,
                    label=f"{'δ' if car else 'r̄'} {fe.name}")
    if cars:
        pass                       # the leader's speed and yaw rate are not comparable inputs
    elif lead in run.odom:
        od = run.odom[lead]
        tl = run.time(od.stamp_ns)
        axs[0].plot(tl, od.values[:, 7], "k--", label=f"u {lead}")
        axs[1].plot(tl, od.values[:, 12], "k--", label=f"r {lead}")
    elif lead in run.poses and len(run.poses[lead].stamp_ns) > 2:
        pl = planar(run.poses[lead].values)
        tl = run.time(run.poses[lead].stamp_ns)
        speed = np.hypot(np.diff(pl[:, 0]), np.diff(pl[:, 1])) / np.diff(tl)
        axs[0].plot(tl[1:], speed, "k--", label=f"speed {lead} (from poses)")
        axs[1].plot(tl[1:], np.diff(np.unwrap(pl[:, 2])) / np.diff(tl), "k--",
                    label=f"yaw rate {lead}")
    top, bottom, title = (("drive acceleration (m/s²)", "steering angle (rad)",
                           "Control signals: acceleration and road-wheel steering angle") if cars
                          else ("speed (m/s)", "yaw rate (rad/s)",
                                "Control signals and reference velocity"))
    written.append(_finish_pair(fig, axs, (top, bottom), title, out / "commands.png", ncol=4))

    # estimate vs truth
    with_est = [fe for fe in fes if fe.estimate is not None]
    if with_est:
        m = with_est[0].estimate["estimate"].shape[1]
        fig, axs = plt.subplots(m, 1, figsize=(9, 3 * m), sharex=True, squeeze=False)
        for i, fe in enumerate(with_est):
            c = colors[i % len(colors)]
            for j in range(m):
                axs[j, 0].plot(fe.t, fe.estimate["estimate"][:, j], color=c,
                               label=f"estimate {fe.name}")
                axs[j, 0].plot(fe.t, fe.estimate["truth"][:, j], "--", color=c, lw=0.8,
                               label=f"truth {fe.name}")
        for j in range(m):
            axs[j, 0].set_ylabel(f"Δ{j + 1} " + ("(m/s)" if j == 0 else "(rad/s)"))
            axs[j, 0].grid(alpha=0.3)
            axs[j, 0].legend(fontsize=7, ncol=3)
        axs[-1, 0].set_xlabel("t (s)")
        axs[0, 0].set_title("Approximation of the unknown leader term: estimate vs truth")
        written.append(_save(fig, out / "estimate.png"))

    # the reference's motion as the followers estimate it from its poses, against the truth
    with_motion = [fe for fe in fes if fe.motion is not None]
    if with_motion:
        written.append(_motion_figure(plt, with_motion, colors, title,
                                      out / "reference_motion.png"))

    # x-y position errors
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i, fe in enumerate(fes):
        c = colors[i % len(colors)]
        axs[0].plot(fe.t, fe.geometry["e_long"], color=c, label=fe.name)
        axs[1].plot(fe.t, fe.geometry["e_lat"], color=c, label=fe.name)
    written.append(_finish_pair(fig, axs, ("x (m), longitudinal", "y (m), lateral"),
                                "Formation x-y position errors (reference axes, desired − actual)",
                                out / "position_errors.png"))
    return written


def _motion_figure(plt: Any, fes: list, colors: list, title: str, path: Path) -> Path:
    """Six panels (vx, vy, r; ax, ay, r_dot): each follower's estimate of its reference's
    motion (solid) and the truth from the reference's odometry (black, dashed; once)."""
    fig, axs = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    panels = axs.T.ravel()                       # column 0: velocities, column 1: accelerations
    truth_drawn = False
    for i, fe in enumerate(fes):
        est, truth = fe.motion["estimate"], fe.motion["truth"]
        for j, ax in enumerate(panels):
            ax.plot(fe.t, est[:, j], color=colors[i % len(colors)], lw=0.9,
                    label=f"estimate {fe.name}")
            if truth is not None and not truth_drawn:
                ax.plot(fe.t, truth[:, j], "k--", lw=0.8, label="truth (odometry)")
        truth_drawn = truth_drawn or truth is not None
    for j, ax in enumerate(panels):
        ax.set_ylabel(MOTION_LABELS[j])
        ax.grid(alpha=0.3)
    panels[0].legend(fontsize=7, ncol=2)
    for ax in axs[-1]:
        ax.set_xlabel("t (s)")
    axs[0, 0].set_title("Reference motion estimated from its poses (map frame) vs truth")
    axs[0, 1].set_title(title, fontsize=9)
    return _save(fig, path)


def _finish_pair(fig: Any, axs: Any, ylabels: tuple[str, str], title: str, path: Path,
                 ncol: int = 3) -> Path:
    """Label, grid and save a figure of two stacked axes over time (s)."""
    axs[0].set_ylabel(ylabels[0])
    axs[1].set_ylabel(ylabels[1])
    axs[1].set_xlabel("t (s)")
    axs[0].set_title(title)
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=ncol)
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path




"""Figures of a benchmark report: one per case (every entrant's worst-follower slot error on one
log axis, seed 0) and a summary (cases x entrants, the key metric's colour, PASS / FAIL)."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "case"


def case_figures(report: Mapping[str, Any], out_dir: Path) -> list[Path]:
    """``case_<name>.png`` per case with a finished cell."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    for case in report["cases"]:
        cells = [c for c in report["cells"] if c["case"] == case["name"] and c.get("series")]
        if not cells:
            continue
        fig, ax = plt.subplots(figsize=(7.5, 3.6))
        for c in cells:
            t, e = np.asarray(c["series"]["t"]), np.asarray(c["series"]["error"], float)
            e = np.where(e < 0, np.nan, e)
            ax.semilogy(t, np.maximum(e, 1e-6), label=c["entrant"], lw=1.0)
        a, b = cells[0]["window"]
        ax.axvspan(a, b, color="0.9", zorder=0, label="metrics window")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("worst |e_p| (m)")
        ax.set_title(f"{case['name']} (seed 0)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="best")
        path = out_dir / f"case_{_slug(case['name'])}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)
        out.append(path)
    return out


def summary_figure(report: Mapping[str, Any], out_dir: Path) -> Path | None:
    """``summary.png``: log10 of the key metric per case (rows) and entrant (columns)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = [c["name"] for c in report["cases"]]
    entrants = list(dict.fromkeys(c["entrant"] for c in report["cells"]))
    if not cases or not entrants:
        return None
    grid = np.full((len(cases), len(entrants)), np.nan)
    text = [["" for _ in entrants] for _ in cases]
    for c in report["cells"]:
        i, j = cases.index(c["case"]), entrants.index(c["entrant"])
        if c.get("error"):
            text[i][j] = "error"
            continue
        v = ((c.get("metrics") or {}).get("max") or {}).get("mean")
        if v is not None and math.isfinite(v):
            grid[i, j] = math.log10(max(v, 1e-6))
        text[i][j] = "PASS" if c["passed"] else "FAIL"
    fig, ax = plt.subplots(figsize=(1.2 + 1.1 * len(entrants), 1.0 + 0.32 * len(cases)))
    im = ax.imshow(grid, cmap="viridis_r", aspect="auto")
    for i in range(len(cases)):
        for j in range(len(entrants)):
            ax.text(j, i, text[i][j], ha="center", va="center", fontsize=6,
                    color="red" if text[i][j] != "PASS" else "white")
    ax.set_xticks(range(len(entrants)), entrants, rotation=40, ha="right", fontsize=7)
    ax.set_yticks(range(len(cases)), cases, fontsize=7)
    fig.colorbar(im, ax=ax, label="log10 max |e_p| (m)")
    ax.set_title(f"formation-bench {report['suite']['name']}", fontsize=9)
    path = out_dir / "summary.png"
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

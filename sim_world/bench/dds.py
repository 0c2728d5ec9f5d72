"""``formation-bench --dds``: a cell confirmed once over DDS in lockstep.

The undisturbed cell (no recorded leader, seed 0 without randomization) runs as
``formation-run SCENARIO --preset P --t-end T`` (lockstep, recorded) and its bag goes through
the same evaluation as the offline run of the same setup; the two maxima of the slot error in
the case window must agree to 1e-9 m (a lockstep run equals the offline simulation).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

from formation_ctrl.evaluation.report import evaluate
from sim_world.bench.cases import case_setup
from sim_world.bench.cell_metrics import CASE_WINDOW, case_window, offline_run_data
from sim_world.offline import run_offline

TOLERANCE = 1e-9


def confirmable(cell: Any) -> bool:
    """True for the cells a lockstep DDS run reproduces (undisturbed, model leader)."""
    return cell.case.kind == "none" and cell.case.leader_recording is None


def _max_error(ev: Any) -> float | None:
    return ev.report["formation"]["worst_max_position_error"].get(CASE_WINDOW)


def confirm(cell: Any, bag_dir: Path, timeout: float = 600.0) -> dict[str, Any]:
    """Run the cell over DDS and offline; ``result`` is ``equal``, ``DIFFERS`` or ``failed:
    reason`` (one line)."""
    from formation_ctrl.evaluation.report import evaluate_run

    out: dict[str, Any] = {"case": cell.case.name, "entrant": cell.entrant}
    try:
        _, setup = case_setup(cell.case, cell.scenario, cell.preset)
        window = {CASE_WINDOW: case_window(cell.case, setup)}
        offline = evaluate_run(offline_run_data(setup, run_offline(setup, fast=True)),
                               windows=window)
        out["offline"] = _max_error(offline)
        name = f"{cell.case.name}_{cell.entrant}".replace("/", "_").replace(":", "_")
        cmd = [sys.executable, "-m", "sim_world.cli.run", cell.scenario, "--bag-dir",
               str(bag_dir), "--name", name, "--t-end", repr(setup.time(setup.n_steps)),
               "--no-eval", "--quiet", "--no-markers"]
        if cell.preset is not None:
            cmd += ["--preset", cell.preset]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        bag = bag_dir / name
        if not (bag / "metadata.yaml").is_file():
            tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            out["result"] = f"failed: formation-run exit {proc.returncode}: {tail}"
            return out
        out["dds"] = _max_error(evaluate(bag, windows=window))
        out["bag"] = str(bag)
    except Exception as err:               # one line in the report, never a traceback
        out["result"] = f"failed: {type(err).__name__}: {' '.join(str(err).split())}"
        return out
    a, b = out["offline"], out["dds"]
    same = a is not None and b is not None and abs(a - b) <= TOLERANCE
    out["result"] = "equal" if same else "DIFFERS"
    return out

"""Evaluation of a recorded run from its bag: metrics, pass/fail gates, report, figures.

Modules, in the order they build on each other:

* :mod:`~formation_ctrl.evaluation.metrics` – errors, window figures, first/settle times (pure
  numpy; the simulator uses them too); the slot geometry is :mod:`formation_ctrl.slots`;
* :mod:`~formation_ctrl.evaluation.load` – bag -> :class:`RunData` (series, statuses, commands,
  run info, the commanded specification);
* :mod:`~formation_ctrl.evaluation.follower` – the metrics of each follower of a run;
* :mod:`~formation_ctrl.evaluation.gates` – thresholds (:data:`GATES`) and pass/fail checks;
* :mod:`~formation_ctrl.evaluation.report` – :func:`evaluate`, the table and the JSON report;
* :mod:`~formation_ctrl.evaluation.figures` – the seed-style PNG figures.

The names below are re-exported for the command-line tools, the simulator and the tests.
"""

from __future__ import annotations

from formation_ctrl.evaluation.figures import make_figures
from formation_ctrl.evaluation.follower import FollowerEval, default_windows, evaluate_follower
from formation_ctrl.evaluation.gates import GATES, check_thresholds, load_thresholds, verdict
from formation_ctrl.evaluation.load import EvaluationError, RunData, load_run, spec_from_params
from formation_ctrl.evaluation.metrics import (
                                               first_and_settle,
                                               first_time_below,
                                               in_window,
                                               settle_time_below,
                                               window_metrics,
)
from formation_ctrl.evaluation.report import (
                                               Evaluation,
                                               evaluate,
                                               format_table,
                                               format_value,
                                               jsonable,
                                               parse_window,
                                               write_json,
)

__all__ = ["GATES", "EvaluationError", "Evaluation", "FollowerEval", "RunData",
           "check_thresholds", "default_windows", "evaluate", "evaluate_follower",
           "first_and_settle", "first_time_below", "format_table", "format_value", "in_window",
           "jsonable", "load_run", "load_thresholds", "make_figures", "parse_window",
           "settle_time_below", "spec_from_params", "window_metrics", "verdict", "write_json"]

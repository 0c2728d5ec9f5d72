"""Evaluation of a recorded run from its bag: metrics, pass/fail gates, report, figures.

Modules, in the order they build on each other:

* :mod:`~formation_ctrl.evaluation.metrics` – formation geometry, errors, window figures,
  first/settle times (pure numpy; the simulator uses them too);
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
from formation_ctrl.evaluation.load import (KIND_NAMES, EvaluationError, RunData,
                                            load_run, scheme_of_spec_kind, spec_from_params,
                                            spec_kind_of)
from formation_ctrl.evaluation.metrics import (first_and_settle, first_time_below,
                                               formation_geometry, in_window,
                                               settle_time_below, window_metrics)
from formation_ctrl.evaluation.report import (Evaluation, evaluate, format_table, format_value,
                                              jsonable, parse_window, write_json)

__all__ = ["GATES", "KIND_NAMES", "EvaluationError", "Evaluation", "FollowerEval", "RunData",
           "check_thresholds", "default_windows", "evaluate",
           "evaluate_follower", "first_and_settle", "first_time_below", "format_table",
           "format_value", "formation_geometry", "in_window", "jsonable", "load_run",
           "load_thresholds", "make_figures", "parse_window", "scheme_of_spec_kind",
           "settle_time_below", "spec_from_params", "spec_kind_of", "window_metrics",
           "verdict", "write_json"]

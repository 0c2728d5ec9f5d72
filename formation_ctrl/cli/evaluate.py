"""``formation-eval BAG``: evaluate a recorded formation run from its bag.

Prints a table, writes a JSON report with every figure and the seed-style PNG figures, and
gates on thresholds: exit code 0 = evaluated (and every threshold passed), 1 = a threshold
failed, 2 = the bag cannot be evaluated (one-line reason on stderr; for bags without a
formation, a listing of what they contain is printed first).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from formation_ctrl.evaluation import (
    GATES,
    EvaluationError,
    check_thresholds,
    evaluate,
    format_table,
    load_thresholds,
    make_figures,
    parse_window,
    verdict,
    write_json,
)

EPILOG = """thresholds: the --max-*/--min-* flags below, or a YAML file with the same names
(underscores), at the top level or under 'thresholds:', plus 'window: NAME'; flags override
the file, e.g.
    thresholds: {window: steady, max_error: 0.05, min_separation: 2.0, max_missed: 0}

windows: 'all' = from t0 (0 s, after the pre-initialisation) to the end, 'steady' = its last
40 %% (t > 15 s for the 25 s V-shape run), plus the scenario's evaluation.windows and --window.

exit codes: 0 evaluated and every threshold passed, 1 a threshold failed (or --strict and the
bag had read problems), 2 the bag cannot be evaluated.

examples:
  formation-eval bags/v_shape_lockstep
  formation-eval run.mcap --max-error 0.05 --min-separation 2 --no-plots
  formation-eval bags/run --thresholds ci_gate.yaml --json results/run.json
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (also used by the docs)."""
    p = argparse.ArgumentParser(
        prog="formation-eval",
        description="Evaluate a recorded formation run from its bag: table, JSON report, "
                    "seed-style figures, pass/fail thresholds.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="rosbag2 directory (with metadata.yaml) or a single .mcap file")
    p.add_argument("--out", metavar="DIR", help="directory for report.json and the PNG figures "
                   "(default: <bag>_eval next to the bag)")
    p.add_argument("--json", metavar="PATH", help="write the JSON report here (default "
                   "DIR/report.json)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-json", action="store_true", help="do not write the JSON report")
    p.add_argument("--thresholds", metavar="FILE", help="YAML file of pass/fail thresholds")
    p.add_argument("--window", metavar="NAME=T0:T1", action="append", default=[],
                   help="add/override an evaluation window (scenario time, s); repeatable")
    p.add_argument("--gate-window", metavar="NAME", help="window the thresholds apply to "
                   "(default steady)")
    p.add_argument("--table-window", metavar="NAME", default="steady",
                   help="window shown in the table (default steady)")
    p.add_argument("--strict", action="store_true",
                   help="fail (exit 1) when the bag had read problems (truncation, bad chunks)")
    for key, (op, meaning) in GATES.items():
        p.add_argument(f"--{key.replace('_', '-')}", type=float, metavar="X", dest=key,
                       help=f"pass if value {op} X: {meaning}")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0 pass, 1 fail, 2 cannot evaluate)."""
    args = build_parser().parse_args(argv)
    try:
        thresholds = load_thresholds(args.thresholds) if args.thresholds else {}
        for key in GATES:
            if getattr(args, key) is not None:
                thresholds[key] = getattr(args, key)
        if args.gate_window:
            thresholds["window"] = args.gate_window
        thresholds = check_thresholds(thresholds, "command line")
        windows = dict(parse_window(w) for w in args.window)
        ev = evaluate(args.bag, thresholds if len(set(thresholds) - {"window"}) else None,
                      windows)
        table_window = args.table_window if args.table_window in ev.report["windows"] else "all"
        print(format_table(ev, table_window), flush=True)
        bag = Path(args.bag)
        out = Path(args.out) if args.out else bag.parent / f"{bag.name.removesuffix('.mcap')}_eval"
        if not args.no_json:
            path = write_json(ev, args.json or out / "report.json")
            print(f"report: {path}")
        if not args.no_plots:
            figs = make_figures(ev, out)
            print(f"figures: {', '.join(str(f) for f in figs)}")
    except EvaluationError as err:
        if err.report:
            print(err.report)
        print(f"formation-eval: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    code, reason = verdict(ev.report, args.strict)
    if reason:
        print(reason, file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())

"""``formation-replay BAG``: republish a bag's topics with the recorded timing
(:mod:`formation_ctrl.cli.replay`), or re-run its followers offline (``--rerun``).

Re-run (``--rerun``): no ROS; runs the recorded (or ``--preset``) follower controllers offline
against the reference poses in the bag and compares their commands and errors with the recorded
followers (:func:`sim_world.rerun.rerun`). Exit code 1 with ``--expect-identical`` when the
commands differ, or when the scheme's world builder fails (its bug); 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from formation_ctrl.cli import replay as plain_replay
from formation_ctrl.evaluation import EvaluationError, jsonable
from sim_world.cli.exits import CommandError, run_command
from sim_world.rerun import format_rerun, rerun


def build_parser() -> argparse.ArgumentParser:
    """The replay's parser with the re-run options."""
    p = plain_replay.build_parser(
        description="Republish a bag's topics with the recorded timing and /clock (rclpy, "
                    "loopback-only DDS), or re-run its followers offline (--rerun).",
        epilog="  formation-replay bags/v_shape --rerun --expect-identical\n"
               "  formation-replay bags/v_shape --rerun --preset literal --json cmp.json")
    g = p.add_argument_group("re-run", "the followers' controllers offline against the "
                             "recorded references (no ROS)")
    g.add_argument("--rerun", action="store_true",
                   help="run follower controllers offline against the recorded references and "
                        "compare with the recorded followers (no ROS)")
    g.add_argument("--preset", help="with --rerun: controller preset to use instead of the "
                                    "recorded parameters")
    g.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="with --rerun: override a controller parameter (YAML value)")
    g.add_argument("--open-loop", action="store_true",
                   help="with --rerun: feed the recorded follower poses instead of simulating "
                        "the followers")
    g.add_argument("--expect-identical", action="store_true",
                   help="with --rerun: exit 1 unless the commands are bitwise identical")
    g.add_argument("--json", metavar="PATH", help="with --rerun: write the comparison here")
    return p


def _rerun_main(args: argparse.Namespace) -> int:
    overrides = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            raise CommandError(f"--set {item!r}: expected NAME=VALUE")
        overrides[name.strip()] = yaml.safe_load(value)
    try:
        result = rerun(args.bag, preset=args.preset, overrides=overrides,
                       closed_loop=not args.open_loop)
    except EvaluationError as err:
        raise CommandError(str(err)) from None
    print(format_rerun(result))
    if args.json:
        data = {k: v for k, v in result.items() if k != "commands"}
        Path(args.json).write_text(json.dumps(jsonable(data), indent=1))
    return 1 if args.expect_identical and not result["identical"] else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 1 rerun differs, 2 error)."""
    args = build_parser().parse_args(argv)
    if args.rerun:
        return run_command("formation-replay", lambda: _rerun_main(args))
    return plain_replay.replay(args)


if __name__ == "__main__":
    sys.exit(main())

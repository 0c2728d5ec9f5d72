#!/usr/bin/env python3
"""Make synthetic leader recordings of the regimes real vehicles have (rosbag2, MCAP).

    .venv/bin/python scripts/make_leader_recording.py diff_drive drive -o bags/dd_drive
    .venv/bin/python scripts/make_leader_recording.py car all -o bags/car_regimes --rate 10
    .venv/bin/python scripts/make_leader_recording.py my_robot.yaml creep -o bags/creep \\
        --gap 5:1.5 --message pose

Then: ``formation-run v_shape --leader-bag bags/dd_drive --leader-topic /odom``. The motion is
kinematically feasible for the class (sim_world.leader_recordings); poses carry the class's
noise, jittered header stamps, the gaps asked for, at the rate asked for. Deterministic by seed.
Exit code 0, or 2 for bad input (one line, no traceback). No DDS is involved.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from formation_ctrl.vehicle_class import VehicleClassError, class_names, load_vehicle_class
from sim_world.leader_recordings import (
    MESSAGE_TYPES,
    REGIMES,
    RecordingSpecError,
    make_recording,
    write_recording,
)
from sim_world.recording_motion import motion_stats


def _gap(text: str) -> tuple[float, float]:
    try:
        start, length = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not START:LENGTH (seconds)") from None
    return start, length


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    regimes = "\n".join(f"  {name:16s} {r.description}" for name, r in REGIMES.items())
    parser = argparse.ArgumentParser(
        prog="make_leader_recording.py", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Write a synthetic leader recording of one regime (or all) of a vehicle "
                    "class as a rosbag2 bag (MCAP storage, ROS 2 Jazzy types).",
        epilog=f"regimes:\n{regimes}\n\nshipped classes: {', '.join(class_names())} (or a "
               "path to your own class file)")
    parser.add_argument("vehicle_class", metavar="CLASS", help="class name or class YAML file")
    parser.add_argument("regime", metavar="REGIME", help="a regime name (below) or 'all'")
    parser.add_argument("-o", "--output", required=True, metavar="PATH",
                        help="bag directory to create; with 'all', a directory that gets one "
                             "bag per regime")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="pose rate (default: the class's lowest pose_rate)")
    parser.add_argument("--noise-position", type=float, default=None, metavar="M",
                        help="position noise, standard deviation per axis (default: class's)")
    parser.add_argument("--noise-yaw", type=float, default=None, metavar="RAD",
                        help="heading noise, standard deviation (default: class's)")
    parser.add_argument("--jitter", type=float, default=0.1, metavar="FRACTION",
                        help="header-stamp jitter, uniform +- this fraction of the period "
                             "(default 0.1)")
    parser.add_argument("--gap", type=_gap, action="append", default=[], metavar="START:LEN",
                        help="no poses for LEN s after START s (repeatable)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="cut the recording to this long (default: the whole regime)")
    parser.add_argument("--message", choices=list(MESSAGE_TYPES), default="odom",
                        help="odom: nav_msgs/Odometry on /odom (default), pose: "
                             "geometry_msgs/PoseStamped on /pose")
    parser.add_argument("--topic", default=None, help="topic name (default /odom or /pose)")
    parser.add_argument("--seed", type=int, default=0, help="noise / jitter seed (default 0)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        cls = load_vehicle_class(args.vehicle_class)
        if args.regime != "all" and args.regime not in REGIMES:
            raise RecordingSpecError(f"unknown regime '{args.regime}'; known: "
                                     f"{', '.join(REGIMES)}, all")
        names = list(REGIMES) if args.regime == "all" else [args.regime]
        out = Path(args.output)
        if args.regime == "all":
            if out.exists():
                raise RecordingSpecError(f"{out} already exists")
            out.mkdir(parents=True)
        noise = None
        if args.noise_position is not None or args.noise_yaw is not None:
            noise = (cls.pose_noise_position if args.noise_position is None
                     else args.noise_position,
                     cls.pose_noise_yaw if args.noise_yaw is None else args.noise_yaw)
        for name in names:
            why = REGIMES[name].unavailable(cls)
            if why and args.regime == "all":
                print(f"{name}: skipped: {why}")
                continue
            rec = make_recording(cls, name, args.rate, args.seed, noise, args.jitter,
                                 tuple(args.gap), args.duration)
            path = write_recording(rec, out / name if args.regime == "all" else out,
                                   args.message, args.topic)
            stats = motion_stats(rec.t, rec.true_pose)
            print(f"{path}: {cls.name} {name}, {len(rec.t)} poses; {stats.describe()}")
    except (VehicleClassError, RecordingSpecError, OSError) as err:
        print(f"make_leader_recording.py: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

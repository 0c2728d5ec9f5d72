#!/usr/bin/env python3
"""Benchmark: the numpy fixed-layout decoder against the library decoder (rosbags).

Usage: ``python scripts/bench_bag_read.py [--n N] [--repeat R]``. For PoseStamped, TwistStamped
and Odometry, ``N`` messages (default 10 000, mixed frame-id lengths) are decoded to the arrays
the evaluation needs (stamps (n,) ns and values (n, k)) by

* A: :func:`formation_ctrl.bag.decode_stamped` (numpy, all messages at once), and
* B: rosbags ``typestore.deserialize_cdr`` per message plus
  :func:`formation_ctrl.bag.pose_from_msg` / ``twist_from_msg``,

in the order A B A B in one run (best of ``R`` each); prints msg/s of each and the speed-up
A/B. The arrays of A and B are checked equal before timing.

Then the reading of a whole 25 s, four-vehicle bag (synthetic run, ~37.5k messages) as raw CDR:
A :func:`formation_ctrl.bag.read_bag` (mcap stream reader for the file, chunk records split with
``struct``) against B iterating the same file with the mcap library's ``StreamReader`` alone
(``mcap.records.Message.read`` per message), A B A B.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from formation_ctrl import bag
from formation_ctrl.stamps import stamp_of


def _messages(kind: str, n: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    frames = ["map", "f1/base_link", "odom_long_frame"]
    out = []
    for i in range(n):
        pose, twist, frame = rng.normal(size=7), rng.normal(size=6), frames[i % 3]
        if kind == "pose":
            out.append(bag.encode_pose_stamped(pose, 10_000_000 * i, frame))
        elif kind == "twist":
            out.append(bag.encode_twist_stamped(twist, 10_000_000 * i, frame))
        else:
            out.append(bag.encode_odometry(pose, twist, 10_000_000 * i, frame, frames[-1 - i % 3]))
    return out


def fast(kind: str, raws: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """A: numpy bulk decode."""
    if kind == "pose":
        return bag.decode_stamped(raws, 7)
    if kind == "twist":
        return bag.decode_stamped(raws, 6)
    st, p = bag.decode_stamped(raws, 7, child_frame=True)
    _, tw = bag.decode_stamped(raws, 6, child_frame=True, skip_doubles=43)
    return st, np.hstack([p, tw])


TYPES = {"pose": bag.POSE_TYPE, "twist": bag.TWIST_TYPE, "odom": bag.ODOM_TYPE}


def library(kind: str, raws: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """B: rosbags deserialization of every message, then the array conversion."""
    store, msgtype = bag.typestore(), TYPES[kind]
    msgs = [store.deserialize_cdr(r, msgtype) for r in raws]
    stamps = np.array([stamp_of(m) for m in msgs], dtype=np.int64)
    if kind == "pose":
        vals = [bag.pose_from_msg(m) for m in msgs]
    elif kind == "twist":
        vals = [bag.twist_from_msg(m) for m in msgs]
    else:
        vals = [np.concatenate([bag.pose_from_msg(m), bag.twist_from_msg(m)]) for m in msgs]
    return stamps, np.array(vals)


def library_stream(mcap_file: Path) -> int:
    """B for a whole file: messages collected by the mcap library's stream reader alone."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    data: dict[int, list[bytes]] = {}
    with open(mcap_file, "rb") as f:
        for rec in StreamReader(f).records:
            if isinstance(rec, Message):
                data.setdefault(rec.channel_id, []).append(rec.data)
    return sum(len(v) for v in data.values())


def bench_file(repeat: int) -> None:
    """read_bag against the mcap library's stream reader on a 25 s bag."""
    import tempfile

    from support.synthetic import synthetic_run
    with tempfile.TemporaryDirectory() as tmp:
        setup, result = synthetic_run(duration=25.0, dt=0.01, n_followers=3)
        path = bag.write_offline_bag(setup, result, Path(tmp) / "syn")
        mcap_file = next(path.glob("*.mcap"))
        n = bag.read_bag(path).n_messages
        assert library_stream(mcap_file) == n
        rates = {"A": [], "B": []}
        for which in "ABAB":
            fn = (lambda: bag.read_bag(path)) if which == "A" else (
                lambda: library_stream(mcap_file))
            rates[which].append(n / best(fn, repeat))
        print(f"{'whole bag, ' + str(n) + ' messages':<30} A read_bag {rates['A'][0]:>9,.0f} "
              f"{rates['A'][1]:>9,.0f} msg/s   B mcap StreamReader {rates['B'][0]:>9,.0f} "
              f"{rates['B'][1]:>9,.0f} msg/s   A/B x{min(rates['A']) / max(rates['B']):.1f}")


def best(fn: Callable[[], object], repeat: int) -> float:
    """Best wall time (s) of ``repeat`` calls."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=10_000, help="messages per type (default 10000)")
    p.add_argument("--repeat", type=int, default=3, help="repetitions, best time (default 3)")
    args = p.parse_args(argv)
    bag.typestore()
    for kind in TYPES:
        raws = _messages(kind, args.n)
        a, b = fast(kind, raws), library(kind, raws)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]), kind
        rates = {"A": [], "B": []}
        for which in "ABAB":
            fn = fast if which == "A" else library
            rates[which].append(args.n / best(lambda: fn(kind, raws), args.repeat))
        print(f"{TYPES[kind]:<30} A numpy {rates['A'][0]:>12,.0f} {rates['A'][1]:>12,.0f} msg/s"
              f"   B rosbags {rates['B'][0]:>10,.0f} {rates['B'][1]:>10,.0f} msg/s"
              f"   A/B x{min(rates['A']) / max(rates['B']):.0f}")
    bench_file(args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Recording that goes wrong: a full disk (a file-size limit, RLIMIT_FSIZE, set for the child
processes only) while writing, and reading a bag that is still being written."""

from __future__ import annotations

import io
import resource
import subprocess
import sys

from formation_ctrl.bag import BagRecorder, encode_clock, read_bag
from sim_world.testing import BIN, private_env

LIMIT = 300_000      # bytes: a bag of a few hundred steps is larger


def _file_size_limit() -> None:       # preexec of the children: their files only
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))


_WRITE_UNTIL_FULL = r"""
import sys
from formation_ctrl.bag import BagRecorder, BagWriteError, encode_clock
bag = BagRecorder(sys.argv[1], {"/clock": "rosgraph_msgs/msg/Clock"}, flush_period_s=None)
written = 0
try:
    for k in range(100_000):
        bag.write_raw("/clock", k, encode_clock(k * 10_000_000))
        written += 1
        if written % 100 == 0:
            bag.flush()
except BagWriteError as err:
    first = str(err)
try:
    bag.write_raw("/clock", 0, encode_clock(0))
except BagWriteError as err:
    assert str(err) == first and bag.failure == first
try:
    bag.close()                               # closes the file, says so again
    raise AssertionError("close() of a failed bag did not raise")
except BagWriteError as err:
    assert str(err) == first
bag.close()                                   # once closed, a no-op
print(written)
print(first)
"""


def test_bag_recorder_on_a_full_disk_keeps_what_was_flushed(tmp_path):
    bag = tmp_path / "full"
    out = subprocess.run([sys.executable, "-c", _WRITE_UNTIL_FULL, str(bag)], text=True,
                         capture_output=True, timeout=60, preexec_fn=_file_size_limit)
    assert out.returncode == 0, out.stderr
    written, error = out.stdout.strip().splitlines()
    assert error == (f"bag {bag}: cannot write full.mcap: File too large (errno 27; disk full "
                     "or file-size limit?)")
    data = read_bag(bag)
    kept = data.topics["/clock"].count
    assert 0 < kept <= int(written) and kept % 100 == 0    # every flush before the failure
    assert any("no MCAP footer" in p for p in data.problems), data.problems


def test_formation_run_on_a_full_disk_is_one_failed_line(tmp_path):
    """In real time (steps at the wall clock's pace: the bag flushed every 0.5 s, so some
    steps are kept before the limit; a run's bag is ~6 kB a step, LIMIT is reached at about
    step 50 of 150)."""
    run = subprocess.run([str(BIN / "formation-run"), "v_shape", "--t-end", "1", "--quiet",
                          "--mode", "realtime",
                          "--bag-dir", str(tmp_path / "bags"), "--name", "full"],
                         env=private_env(ROS_LOG_DIR=str(tmp_path / "ros_log")),
                         capture_output=True, text=True, timeout=120,
                         preexec_fn=_file_size_limit)
    out = run.stdout + run.stderr
    assert run.returncode == 1, out
    failed = [line for line in out.splitlines() if "FAILED" in line]
    assert len(failed) == 1, out
    assert (f"FAILED: bag {tmp_path / 'bags' / 'full'}: cannot write full.mcap: File too large"
            in failed[0]), out
    assert "the bag holds the run up to t = " in failed[0] and " of 150)" in failed[0], out
    assert "Traceback" not in out and "OSError" not in out, out
    assert (tmp_path / "bags" / "full" / "logs").is_dir()     # the node logs kept beside


class _GrowingFile(io.BytesIO):
    """A file that grows by ``more`` right after its size was first taken (seek to the end),
    as a bag does whose recorder goes on writing while it is read."""

    def __init__(self, first: bytes, more: bytes) -> None:
        super().__init__(first)
        self.more = more

    def seek(self, pos: int, whence: int = 0) -> int:
        at = super().seek(pos, whence)
        if whence == 2 and self.more:
            self.write(self.more)
            self.more = b""
            super().seek(at)
        return at


def test_reading_a_bag_being_written(tmp_path, monkeypatch):
    import formation_ctrl.bag.reader as reader

    bag = BagRecorder(tmp_path / "growing", {"/clock": "rosgraph_msgs/msg/Clock"},
                      flush_period_s=None)
    for k in range(300):
        bag.write_raw("/clock", k, encode_clock(k * 10_000_000))
        if k in (199, 299):
            bag.flush()
            if k == 199:
                first = bag.mcap_path.read_bytes()
    whole = bag.mcap_path.read_bytes()
    assert len(whole) > len(first)
    monkeypatch.setattr(reader, "open", lambda path, mode="r": _GrowingFile(
        first, whole[len(first):]), raising=False)
    data = read_bag(tmp_path / "growing")
    assert data.topics["/clock"].count == 200           # the bag as it was when reading began
    text = " ".join(data.problems)
    assert f"ends at byte {len(first)} (the file's size when reading began; truncated, or " \
           "still being written)" in text, data.problems
    assert "only -" not in text and "remain" not in text, data.problems
    monkeypatch.undo()
    bag.close()
    assert read_bag(tmp_path / "growing").topics["/clock"].count == 300

"""Writing formation bags: the crash-safe recorder and offline-simulation results.

:class:`BagRecorder` is a rosbag2 writer (rosbags, MCAP storage, ``metadata.yaml``);
:func:`write_offline_bag` writes an offline-simulation result in the exact layout the DDS
recorder produces (:mod:`formation_ctrl.bag.layout`), so one evaluation tool serves both.

Crash safety: rosbags' MCAP writer keeps the open chunk in memory and closes a chunk
only at 1 MiB, and writes the summary and ``metadata.yaml`` only at ``close()``. A SIGKILL would
lose everything since the last 1 MiB. :class:`BagRecorder` therefore closes the pending chunk and
flushes the file to the OS every ``flush_period_s`` (from a background thread, so an idle writer
flushes too). A killed process leaves a valid MCAP data section without summary or footer; every
complete chunk (all data up to at most ``flush_period_s`` before the kill) is read back by
:func:`formation_ctrl.bag.read_bag` (the ``mcap`` library's stream reader), which reports the bag
as truncated. There is no ``metadata.yaml`` then, so rosbags' ``AnyReader`` cannot open such a
directory. Chunks are uncompressed (compression would cost CPU in the recorder; bags are small)
and carry the CRC-32 of their records (rosbags writes 0; :func:`_write_chunk_crcs`), so the reader
skips a damaged chunk instead of evaluating wrong numbers.
``os.fsync`` is not called: a SIGKILL does not lose the OS page cache; only a power loss would.

A full disk (or a file-size limit) is a :class:`BagWriteError`: the first write that fails
stops the recorder's writing for good (:attr:`BagRecorder.failure` says why; later writes raise
the same error at once, without touching the file), so the chunks flushed before it stay a
readable bag, truncated there.
"""

from __future__ import annotations

import struct
import threading
import time
import zlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from formation_ctrl.bag.codec import (
    encode_clock,
    encode_command,
    encode_odometry,
    encode_pose_stamped,
    encode_string,
)
from formation_ctrl.bag.layout import dump_yaml, layout_topics, run_info_dict
from formation_ctrl.bag.messages import make_status
from formation_ctrl.bag.types import STATUS_SPECS, BagError, msg_class, typestore
from formation_ctrl.commands import COMMAND_TOPICS
from formation_ctrl.stamps import step_stamp_ns
from formation_ctrl.topics import (
    CLOCK_TOPIC,
    RUN_INFO_TOPIC,
    SUMMARY_TOPIC,
    odom_topic,
    pose_topic,
    status_topic,
)

_CRC_OFFSET = 1 + 8 + 8 + 8 + 8     # opcode, record length, start, end, uncompressed size


class BagWriteError(BagError):
    """The bag file cannot be written (disk full, file-size limit, I/O error): one line."""


WRITE_FAILED = "bag write failed: "
"""How the recorder's error line on a :class:`BagWriteError` starts (formation-run finds it)."""


def _write_chunk_crcs(storage: Any) -> None:
    """Make rosbags' MCAP writer (<0.12, which writes CRC 0) store each chunk's CRC-32.

    Wraps ``storage.close_chunk`` (called at 1 MiB, by :meth:`BagRecorder.flush` and at close):
    the CRC of the uncompressed chunk records is patched into the chunk record just written, so
    a reader can tell a damaged chunk (:func:`formation_ctrl.bag.read_bag` skips it).
    """
    close_chunk = storage.close_chunk

    def close_chunk_with_crc() -> None:
        with storage.chunk.bio.getbuffer() as records:
            crc = zlib.crc32(records)
        start = storage.bio.tell()
        close_chunk()
        end = storage.bio.tell()
        storage.bio.seek(start + _CRC_OFFSET)
        storage.bio.write(struct.pack("<I", crc))
        storage.bio.seek(end)

    storage.close_chunk = close_chunk_with_crc


class BagRecorder:
    """Crash-safe rosbag2 writer (MCAP storage), usable as a context manager.

    Args:
        path: bag directory to create (must not exist); the MCAP file is ``<path>/<name>.mcap``.
        topics: ``{topic: msgtype}`` registered at open (more with :meth:`add_topic`).
        flush_period_s: maximum age (s) of data held only in memory; the pending chunk is closed
            and the file flushed to the OS at least this often (background thread). ``0`` or
            ``None`` disables the periodic flush (only chunks of 1 MiB and close()).

    Thread-safe: writes, flushes and close hold one lock.
    """

    def __init__(self, path: str | Path, topics: Mapping[str, str] | None = None,
                 flush_period_s: float | None = 1.0) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError

        self.path = Path(path)
        self.flush_period_s = flush_period_s
        self._lock = threading.Lock()
        self._closed = False
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._dirty = False
        self.n_written = 0
        self.n_flushes = 0
        self.failure: str | None = None     # why writing stopped (see BagWriteError)
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
        except (WriterError, OSError) as err:
            raise BagError(f"cannot create bag {self.path}: {err}") from err
        _write_chunk_crcs(self._writer.storage)
        for topic, msgtype in (topics or {}).items():
            self.add_topic(topic, msgtype)
        self._stop = threading.Event()
        self._thread = None
        if flush_period_s:
            self._thread = threading.Thread(target=self._flush_loop, name="bag-flush",
                                            daemon=True)
            self._thread.start()

    @property
    def mcap_path(self) -> Path:
        """Path of the MCAP file inside the bag directory."""
        return self.path / f"{self.path.name}.mcap"

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register a topic (no-op if already registered with the same type)."""
        with self._lock:
            self._check_open()
            if topic in self._types:
                if self._types[topic] != msgtype:
                    raise BagError(f"topic {topic} already registered as {self._types[topic]}, "
                                   f"not {msgtype}")
                return
            msg_class(msgtype)
            self._connections[topic] = self._writer.add_connection(topic, msgtype,
                                                                   typestore=typestore())
            self._types[topic] = msgtype
            self._dirty = True

    def topics(self) -> dict[str, str]:
        """``{topic: msgtype}`` registered so far."""
        return dict(self._types)

    def write_raw(self, topic: str, timestamp_ns: int, cdr: bytes | memoryview) -> None:
        """Append serialized CDR (with encapsulation header) at log time ``timestamp_ns``."""
        with self._lock:
            self._check_open()
            try:
                conn = self._connections[topic]
            except KeyError:
                raise BagError(f"topic {topic} is not registered (add_topic first)") from None
            self._check_writable()
            try:
                self._writer.write(conn, int(timestamp_ns), cdr)
            except OSError as err:
                raise self._failed(err) from None
            self._dirty = True
            self.n_written += 1

    def write(self, topic: str, timestamp_ns: int, msg: Any) -> None:
        """Serialize a rosbags message object and append it (see :meth:`write_raw`)."""
        msgtype = self._types.get(topic)
        if msgtype is None:
            raise BagError(f"topic {topic} is not registered (add_topic first)")
        self.write_raw(topic, timestamp_ns, bytes(typestore().serialize_cdr(msg, msgtype)))

    def flush(self) -> None:
        """Close the pending MCAP chunk and flush the file to the OS (crash-safe point)."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        storage = self._writer.storage
        if storage is None or not self._dirty or self.failure is not None:
            return
        # rosbags (<0.12) McapWriter internals: the open chunk lives in memory until 1 MiB.
        try:
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
        except OSError as err:
            raise self._failed(err) from None
        self._dirty = False
        self.n_flushes += 1

    def _flush_loop(self) -> None:
        assert self.flush_period_s
        while not self._stop.wait(self.flush_period_s):
            try:
                self.flush()
            except BagWriteError:
                return                  # recorded in self.failure; the writer reports it
            except Exception:
                pass

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    def _check_writable(self) -> None:
        if self.failure is not None:
            raise BagWriteError(self.failure)

    def _failed(self, err: OSError) -> BagWriteError:
        """Writing stops for good after the first failed write (the file is not touched
        again: what was flushed before stays readable)."""
        if self.failure is None:
            why = err.strerror or str(err)
            self.failure = (f"bag {self.path}: cannot write {self.mcap_path.name}: {why} "
                            f"(errno {err.errno}; disk full or file-size limit?)")
        return BagWriteError(self.failure)

    def close(self) -> None:
        """Finish the bag (summary, footer, metadata.yaml). Idempotent.

        Raises:
            BagWriteError: the bag could not be written (now or before: then its file is only
                closed, as far as it was flushed).
        """
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self.failure is not None:
                self._abandon()
                raise BagWriteError(self.failure)
            try:
                self._writer.close()
            except OSError as err:
                self._failed(err)
                self._abandon()
                raise BagWriteError(self.failure) from None

    def _abandon(self) -> None:
        """Close the file of a failed bag without writing to it (no summary, no metadata)."""
        storage = self._writer.storage
        bio = getattr(storage, "bio", None)
        if bio is None:
            return
        try:
            bio.close()
        except OSError:
            pass

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            if not self._closed and self._thread is not None:
                self._stop.set()
        except Exception:
            pass


def _result_array(result: Mapping[str, Any], *names: str) -> np.ndarray | None:
    for name in names:
        if name in result and result[name] is not None:
            return np.asarray(result[name])
    return None


def _unflatten_status(setup: Any, result: Mapping[str, Any], n_steps: int
                      ) -> list[list[dict[str, Any]]]:
    """Per-step status dicts from run_offline's flattened ``status.<field>[.<sub>]`` arrays.

    Strings are not in the arrays: ``vehicle``, ``controller`` and the specs' ``reference``
    come from one fresh controller's ``status()`` per follower (they are constant in a run).
    """
    consts = []
    for f in setup.follower_names:
        try:
            st = setup.make_controller(f).status()
        except Exception:
            st = {}
        c = {"vehicle": f, "controller": str(st.get("controller", ""))}
        for key in STATUS_SPECS:
            ref = (st.get(key) or {}).get("reference", ",".join(setup.reference_names))
            c[key] = {"reference": ref}
        consts.append(c)
    fields = [(key[len("status."):].split("."), np.asarray(val))
              for key, val in result.items() if key.startswith("status.")]
    rows = []
    for k in range(n_steps):
        row = []
        for i in range(len(setup.follower_names)):
            st = {key: (dict(v) if isinstance(v, dict) else v) for key, v in consts[i].items()}
            for parts, arr in fields:
                value = arr[k, i]
                if parts[0] in STATUS_SPECS and len(parts) == 2:
                    st[parts[0]][parts[1]] = value.tolist()
                elif len(parts) == 1:
                    st[parts[0]] = value.tolist()
            row.append(st)
        rows.append(row)
    return rows


def write_offline_bag(setup: Any, result: Mapping[str, Any], path: str | Path, *,
                      run_id: str | None = None, preset: str | None = None,
                      summary: Mapping[str, Any] | None = None) -> Path:
    """Write an offline-simulation result as a bag in the DDS recorder's layout.

    Log times equal the header stamps (``k * round(dt * 1e9)``): an offline run has no
    transport latency, so nothing is late.

    Args:
        setup: the run's description (the simulator's ``Setup``): the name lists,
            ``dt``, ``time(k)``, ``reference_source`` (virtual references, or None),
            ``command_kind``, ``preset`` and what :func:`~formation_ctrl.bag.layout.run_info_dict`
            reads.
        result: arrays of ``sim_world.offline.run_offline`` —
            ``poses (n_steps, n_vehicles, 7)`` (world vehicles, ``Setup.world_vehicles`` order),
            ``twists (n_steps, n_vehicles, 6)`` body (optional: zeros),
            ``commands (n_steps, n_followers, 6)`` body,
            ``reference_poses (n_steps, n_ref, 7)`` (optional; virtual leaders),
            ``status``: per step a list (follower order) of ``status()`` dicts, or per follower
            a list over steps (``{name: [dict, ...]}``) (optional).
            Step k is the poses the controllers saw at stamp k and the commands they answered.
        path: bag directory to create.
        run_id, preset: recorded in run_info (defaults: directory name, ``result['preset']``).
        summary: extra summary entries.

    Returns:
        The bag directory.
    """
    path = Path(path)
    poses = _result_array(result, "poses", "world_poses")
    if poses is None:
        raise BagError("offline result has no 'poses' array")
    n_steps = poses.shape[0]
    twists = _result_array(result, "twists", "world_twists")
    if twists is None:
        twists = np.zeros(poses.shape[:2] + (6,))
    commands = _result_array(result, "commands", "cmd")
    refs = _result_array(result, "reference_poses", "references")
    followers = list(setup.follower_names)
    world = list(setup.world_vehicles)
    extra_refs = [r for r in setup.reference_names if r not in world]
    if extra_refs and refs is None and setup.reference_source is not None:
        refs = np.stack([setup.reference_source.poses(setup.time(k)) for k in range(n_steps)])
    status = result.get("status", result.get("statuses"))
    if isinstance(status, Mapping):
        status = [[status[f][k] for f in followers] for k in range(n_steps)]
    if status is None and any(key.startswith("status.") for key in result):
        status = _unflatten_status(setup, result, n_steps)
    info = run_info_dict(setup, mode="offline", run_id=run_id or path.name,
                         preset=preset if preset is not None else result.get("preset",
                                                                              setup.preset))
    ref_idx = [list(setup.reference_names).index(r) for r in extra_refs]
    t0 = time.perf_counter()
    kind = setup.command_kind
    cmd_suffix = COMMAND_TOPICS[kind][0]
    topics = layout_topics(world, followers, extra_refs, command_kind=kind)
    with BagRecorder(path, topics, flush_period_s=None) as bag:
        bag.write_raw(RUN_INFO_TOPIC, 0, encode_string(dump_yaml(info)))
        for k in range(n_steps):
            ns = step_stamp_ns(k, setup.dt)
            bag.write_raw(CLOCK_TOPIC, ns, encode_clock(ns))
            for i, v in enumerate(world):
                bag.write_raw(pose_topic(v), ns, encode_pose_stamped(poses[k, i], ns))
            if refs is not None:
                for j, r in zip(ref_idx, extra_refs):
                    bag.write_raw(pose_topic(r), ns, encode_pose_stamped(refs[k, j], ns))
            for i, v in enumerate(world):
                bag.write_raw(odom_topic(v), ns, encode_odometry(poses[k, i], twists[k, i], ns,
                                                                 child_frame_id=v))
            for i, f in enumerate(followers):
                if commands is not None:
                    bag.write_raw(f"/{f}/{cmd_suffix}", ns,
                                  encode_command(kind, commands[k, i], ns, f"{f}/base_link"))
                if status is not None:
                    st = dict(status[k][i])
                    st.setdefault("vehicle", f)
                    bag.write(status_topic(f), ns, make_status(st, ns))
        done = {"mode": "offline", "n_steps": n_steps,
                "misses": {f: 0 for f in followers},
                "wall_time_s": float(result.get("wall_time_s", time.perf_counter() - t0))}
        done.update(dict(summary or {}))
        bag.write_raw(SUMMARY_TOPIC, step_stamp_ns(max(0, n_steps - 1), setup.dt),
                      encode_string(dump_yaml(done)))
    return path

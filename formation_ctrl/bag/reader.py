"""Reading formation bags: one reader for rosbag2 directories and bare ``.mcap`` files.

MCAP files are read with the ``mcap`` library's stream reader
(:class:`mcap.stream_reader.StreamReader`), which needs no summary or footer: a bag whose
recorder was killed is read up to the damage and reported as truncated. Damage is reported in
plain words in :attr:`BagData.problems` and reading goes on with what is left: a chunk that
cannot be decompressed or whose CRC does not match is skipped; a destroyed record header stops
the linear scan, and the chunks after it are found through the summary index when the file still
has its footer. Compression: zstd and lz4 chunks (decompressed by the mcap library), and
rosbag2's zstd file mode (``*.mcap.zstd``) and message mode (``compression_mode`` in
``metadata.yaml``). The data files listed in ``metadata.yaml`` must lie inside the bag directory.
SQLite3 rosbag2 bags are read with rosbags' ``AnyReader``.

Messages are kept as raw CDR (:class:`TopicInfo`); :meth:`TopicInfo.decode_all` deserializes them
with the rosbags typestore, :func:`formation_ctrl.bag.decode_stamped` bulk-decodes the
fixed-layout types.
"""

from __future__ import annotations

import io
import os
import struct
from pathlib import Path
from typing import Any, BinaryIO, Iterable

import yaml

from formation_ctrl.bag.layout import load_yaml
from formation_ctrl.bag.types import BagError, typestore

MCAP_MAGIC = b"\x89MCAP0\r\n"
_SQLITE_MAGIC = b"SQLite format 3\x00"
# Header, Footer, Schema, Channel, Message, Chunk, DataEnd: the records the reader uses
_WANTED_OPCODES = frozenset((0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x0F))
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_DATA_FILES = ("*.mcap", "*.mcap.zstd", "*.db3")   # without metadata.yaml: what is read
_RECORD_HEAD = struct.Struct("<BQ")        # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQ")      # channel id, sequence, log time (then publish time)


class BagReadError(BagError):
    """A bag cannot be read at all (not a bag, unsupported storage, nothing readable)."""


class TopicInfo:
    """One topic of a bag: type, serialization, and its messages (log times ns, raw CDR)."""

    __slots__ = ("name", "msgtype", "encoding", "schema_encoding", "msgdef", "log_ns", "data")

    def __init__(self, name: str, msgtype: str, encoding: str, schema_encoding: str = "",
                 msgdef: str = "") -> None:
        self.name, self.msgtype, self.encoding = name, msgtype, encoding
        self.schema_encoding, self.msgdef = schema_encoding, msgdef
        self.log_ns: list[int] = []
        self.data: list[bytes] = []

    @property
    def count(self) -> int:
        """Number of messages read."""
        return len(self.data)

    def decode(self, index: int = 0) -> Any:
        """Message ``index`` deserialized by the rosbags typestore.

        Raises:
            BagError: the bytes are not a valid message of the topic's type.
        """
        try:
            return typestore().deserialize_cdr(self.data[index], self.msgtype)
        except Exception as err:
            raise BagError(f"{self.name}: message {index} is not a valid {self.msgtype} "
                           f"({type(err).__name__}: {err})") from err

    def decode_all(self) -> list[Any]:
        """Every message, deserialized by the rosbags typestore (see :meth:`decode`)."""
        return [self.decode(i) for i in range(len(self.data))]

    def __repr__(self) -> str:
        return f"TopicInfo({self.name!r}, {self.msgtype!r}, {self.encoding!r}, n={self.count})"


class BagData:
    """Everything read from a bag: topics by name, problems met, the files read.

    ``problems`` lists, in plain words, what could not be read (truncation, CRC errors,
    a missing ``metadata.yaml``...); what could be read is in ``topics``.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.files: list[Path] = []
        self.topics: dict[str, TopicInfo] = {}
        self.problems: list[str] = []
        self.metadata: dict[str, Any] | None = None
        self.n_messages = 0

    def messages(self, topics: Iterable[str] | None = None) -> list[tuple[int, str, bytes]]:
        """All messages ``(log_ns, topic, raw)`` of ``topics`` (default all), by log time."""
        names = list(self.topics) if topics is None else [t for t in topics if t in self.topics]
        out = [(ns, name, raw) for name in names
               for ns, raw in zip(self.topics[name].log_ns, self.topics[name].data)]
        out.sort(key=lambda m: m[0])
        return out


# --------------------------------------------------------------------------------------------
# MCAP through the mcap library


class _Damage(Exception):
    """The linear scan met a record it cannot trust; reading stops at byte ``at``."""

    def __init__(self, message: str, at: int) -> None:
        super().__init__(message)
        self.at = at


def _stream_reader(f: BinaryIO, size: int, skip_magic: bool = False):
    """A :class:`mcap.stream_reader.StreamReader` over ``f`` that remembers where each record
    starts (``record_start``), and refuses a record with an invalid opcode or a length beyond the
    end of the file instead of skipping or half-reading it (its length cannot be trusted). The
    end is ``size``, the file's size when reading began: a bag still being written is read as
    it was then (what it grew by since is not read)."""
    from mcap.stream_reader import StreamReader

    class _Reader(StreamReader):
        record_start = 8
        record_end = 8

        def _read_record(self, opcode: int, length: int):
            start = f.tell() - 9
            self.record_start, self.record_end = start, start + 9 + length
            if opcode == 0 or 0x10 <= opcode < 0x80:
                raise _Damage(f"invalid record opcode 0x{opcode:02x} at byte {start} "
                              "(corrupted data); stopped reading there", start)
            if start + 9 > size:       # read past the size the file had when reading began
                raise _Damage(f"ends at byte {size} (the file's size when reading began; "
                              "truncated, or still being written)", min(start, size))
            if self.record_end > size:
                raise _Damage(f"record at byte {start} (opcode 0x{opcode:02x}) needs {length} "
                              f"bytes but only {size - start - 9} remain (file truncated, "
                              "corrupted, or still being written)", start)
            if opcode not in _WANTED_OPCODES:
                return None        # StreamReader then skips the record's bytes unparsed
            return super()._read_record(opcode, length)

    return _Reader(f, skip_magic=skip_magic, emit_chunks=True, record_size_limit=None)


class _McapFile:
    """Reads one MCAP file into a :class:`BagData`, reporting damage and going on."""

    def __init__(self, path: Path, out: BagData, wanted: set[str] | None) -> None:
        self.path, self.out, self.wanted = path, out, wanted
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.channels: dict[int, TopicInfo | None] = {}
        self.chunks_seen: set[int] = set()
        self.bad_channels: set[int] = set()

    def _schema(self, rec: Any) -> None:
        self.schemas[rec.id] = (rec.name, rec.encoding, bytes(rec.data).decode("utf-8", "replace"))

    def _channel(self, rec: Any) -> None:
        cid, topic = rec.id, rec.topic
        if cid in self.channels:
            return
        name, senc, text = self.schemas.get(rec.schema_id, ("", "", ""))
        info = self.out.topics.get(topic)
        if info is None:
            info = TopicInfo(topic, name, rec.message_encoding, senc, text)
            self.out.topics[topic] = info
        elif info.msgtype != name:
            self.out.problems.append(f"topic {topic} recorded with two types "
                                     f"({info.msgtype}, {name}); the second is ignored")
            self.channels[cid] = None
            return
        self.channels[cid] = info

    def _message(self, channel_id: int, log_ns: int, data: bytes, where: str) -> None:
        info = self.channels.get(channel_id)
        if info is not None and (self.wanted is None or info.name in self.wanted):
            info.log_ns.append(log_ns)
            info.data.append(data)
        elif channel_id not in self.channels and channel_id not in self.bad_channels:
            self.bad_channels.add(channel_id)
            self.out.problems.append(f"{where}: message on unknown channel {channel_id} "
                                     "(its Channel record was lost); skipped")
        self.out.n_messages += 1

    def _chunk(self, chunk: Any, start: int) -> None:
        """The records of one chunk (decompressed and CRC-checked by the mcap library)."""
        from mcap.stream_reader import get_chunk_data_stream

        if start in self.chunks_seen:
            return
        self.chunks_seen.add(start)
        where = f"{self.path.name}: chunk at byte {start}"
        try:
            stream, size = get_chunk_data_stream(chunk, validate_crc=True)
            data = stream.read(size)
        except Exception as err:
            topics = self._chunk_topics(chunk)
            self.out.problems.append(
                f"{where} (log times {chunk.message_start_time / 1e9:.3f}.."
                f"{chunk.message_end_time / 1e9:.3f} s"
                + (f", topics {', '.join(topics)}" if topics else "")
                + f") unreadable: {err}; its messages are skipped")
            return
        self._chunk_records(data, where)

    def _chunk_topics(self, chunk: Any) -> list[str]:
        """Topics of the messages in a chunk that failed its check (best effort, not kept)."""
        from mcap.stream_reader import get_chunk_data_stream

        probe = _TopicProbe(self)
        try:
            stream, size = get_chunk_data_stream(chunk, validate_crc=False)
            probe._chunk_records(stream.read(size), "")
        except Exception:
            pass
        return sorted(probe.seen)

    def _chunk_records(self, data: bytes, where: str) -> None:
        """Split the records of a decompressed, CRC-checked chunk, keeping those before any damage.

        Message records are split here with ``struct`` (their 22-byte header: channel id,
        sequence, log and publish time) rather than by ``mcap.records.Message.read``, which reads
        field by field through a stream: ``scripts/bench_bag_read.py`` measured the whole
        :func:`read_bag` at 465-614 k msg/s against 139-189 k msg/s for iterating the same
        25 s bag with the mcap library's stream reader alone (x2.5 at least, 2-core machine under
        load). Schema and Channel records go through the library's record classes.
        """
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema

        pos, size = 0, len(data)
        while pos < size:
            if pos + 9 > size:
                self.out.problems.append(f"{where}: ends inside a record header at byte {pos} "
                                         "(truncated)")
                return
            op, ln = _RECORD_HEAD.unpack_from(data, pos)
            body, end = pos + 9, pos + 9 + ln
            if end > size:
                self.out.problems.append(
                    f"{where}: record at byte {pos} (opcode 0x{op:02x}) needs {ln} bytes but "
                    f"only {size - body} remain (file truncated or corrupted)")
                return
            if op == 0x05 and ln < _MESSAGE_HEAD.size + 8:
                self.out.problems.append(f"{where}: message record at byte {pos} is {ln} bytes, "
                                         "shorter than its header (corrupted); the rest of the "
                                         "chunk is skipped")
                return
            if op == 0x05:
                channel_id, _, log_ns = _MESSAGE_HEAD.unpack_from(data, body)
                info = self.channels.get(channel_id)
                if info is not None and (self.wanted is None or info.name in self.wanted):
                    info.log_ns.append(log_ns)          # the common case of _message, inline
                    info.data.append(data[body + 22:end])
                    self.out.n_messages += 1
                else:
                    self._message(channel_id, log_ns, data[body + 22:end], where)
            elif op in (0x03, 0x04):
                try:
                    stream = ReadDataStream(io.BytesIO(data[body:end]))
                    if op == 0x03:
                        self._schema(Schema.read(stream))
                    else:
                        self._channel(Channel.read(stream))
                except Exception as err:
                    self.out.problems.append(
                        f"{where}: record at byte {pos} (opcode 0x{op:02x}) malformed ({err}); "
                        "the rest of the chunk is skipped")
                    return
            pos = end

    def _scan(self, f: BinaryIO, size: int) -> int | None:
        """Linear scan of the data section; returns where it stopped on damage, else None."""
        from mcap.exceptions import EndOfFile
        from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema

        reader = _stream_reader(f, size)
        name = self.path.name
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    self._chunk(rec, reader.record_start)
                elif isinstance(rec, Message):
                    self._message(rec.channel_id, rec.log_time, rec.data, name)
                elif isinstance(rec, Channel):
                    self._channel(rec)
                elif isinstance(rec, Schema):
                    self._schema(rec)
                elif isinstance(rec, (DataEnd, Footer)):
                    return None
        except _Damage as err:
            self.out.problems.append(f"{name}: {err}")
            return err.at
        except EndOfFile:
            self.out.problems.append(f"{name}: ends inside a record header at byte "
                                     f"{reader.record_end} (truncated)")
            return reader.record_end
        except Exception as err:
            self.out.problems.append(f"{name}: record at byte {reader.record_start} "
                                     f"unreadable ({err}); stopped reading there")
            return reader.record_start
        return None

    def _resume(self, f: BinaryIO, size: int, stop: int) -> None:
        """Read the chunks after ``stop`` that the summary section indexes."""
        from mcap.reader import make_reader
        from mcap.records import Chunk

        try:
            f.seek(0)
            summary = make_reader(f).get_summary()
        except Exception:
            return
        if summary is None:
            return
        for schema in summary.schemas.values():
            self._schema(schema)
        for channel in summary.channels.values():
            self._channel(channel)
        later = sorted(c.chunk_start_offset for c in summary.chunk_indexes
                       if c.chunk_start_offset > stop
                       and c.chunk_start_offset not in self.chunks_seen)
        for off in later:
            f.seek(off)
            reader = _stream_reader(f, size, skip_magic=True)
            try:
                rec = next(iter(reader.records))
            except Exception:
                continue
            if isinstance(rec, Chunk):
                self._chunk(rec, off)
        if later:
            self.out.problems.append(f"{self.path.name}: resumed at {len(later)} later chunk(s) "
                                     "found through the summary index")

    def run(self) -> None:
        with open(self.path, "rb") as raw:
            if raw.read(4) == _ZSTD_MAGIC:          # rosbag2 file compression (*.mcap.zstd)
                raw.seek(0)
                self._read(io.BytesIO(self._unzstd(raw)))
            else:
                raw.seek(0)
                self._read(raw)

    def _unzstd(self, raw: BinaryIO) -> bytes:
        """The whole decompressed file; a truncated one gives what precedes the damage."""
        import zstandard

        parts = []
        try:
            with zstandard.ZstdDecompressor().stream_reader(raw) as reader:
                while part := reader.read(1 << 20):
                    parts.append(part)
        except zstandard.ZstdError as err:
            self.out.problems.append(f"{self.path.name}: zstd-compressed file damaged or "
                                     f"truncated ({err}); read what precedes it")
        return b"".join(parts)

    def _read(self, f: BinaryIO) -> None:
        f.seek(0, 2)
        size = f.tell()
        f.seek(0)
        head = f.read(17)
        if head[:8] != MCAP_MAGIC:
            if head[:16] == _SQLITE_MAGIC:
                raise BagReadError(f"{self.path}: SQLite3 storage is handled by rosbags")
            raise BagReadError(f"{self.path}: not an MCAP file (bad magic bytes)")
        if len(head) < 17 or head[8] != 0x01:
            raise BagReadError(f"{self.path}: MCAP header record missing (file empty or "
                               "truncated right after the magic)")
        f.seek(size - 8)
        has_footer = size >= 16 + 9 and f.read(8) == MCAP_MAGIC
        if not has_footer:
            self.out.problems.append(f"{self.path.name}: no MCAP footer (file truncated, "
                                     "the writer killed before closing it, or still being "
                                     "written); read what is there")
        f.seek(0)
        stop = self._scan(f, size)
        if stop is not None and has_footer:
            self._resume(f, size, stop)


class _TopicProbe(_McapFile):
    """Parses records like the file it probes for, noting message topics instead of keeping them."""

    def __init__(self, parent: _McapFile) -> None:
        # wanted = set(): every message goes through _message below, none joins parent's topics
        super().__init__(parent.path, BagData(parent.path), set())
        self.schemas, self.channels = dict(parent.schemas), dict(parent.channels)
        self.seen: set[str] = set()

    def _message(self, channel_id: int, log_ns: int, data: bytes, where: str) -> None:
        info = self.channels.get(channel_id)
        self.seen.add(info.name if info is not None else f"channel {channel_id}")


# --------------------------------------------------------------------------------------------
# rosbag2 directories


def _read_sqlite(path: Path, out: BagData, wanted: set[str] | None) -> None:
    from rosbags.highlevel import AnyReader
    with AnyReader([path], default_typestore=typestore()) as reader:
        for conn in reader.connections:
            if conn.topic not in out.topics:
                out.topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype,
                                                   conn.ext.serialization_format)
        for conn, ns, raw in reader.messages():
            out.n_messages += 1
            if wanted is None or conn.topic in wanted:
                out.topics[conn.topic].log_ns.append(ns)
                out.topics[conn.topic].data.append(bytes(raw))


def _data_files(bag_dir: Path) -> list[Path]:
    return [f for pattern in _DATA_FILES for f in sorted(bag_dir.glob(pattern))]


def _decompress_messages(out: BagData) -> None:
    """Undo rosbag2's per-message compression (``compression_mode: message``, zstd)."""
    import zstandard

    fmt = str((out.metadata or {}).get("compression_format") or "").lower()
    if fmt != "zstd":
        raise BagReadError(f"{out.path}: message compression {fmt!r} is not supported "
                           "(only zstd)")
    dctx = zstandard.ZstdDecompressor()
    for info in out.topics.values():
        kept_ns, kept = [], []
        for ns, data in zip(info.log_ns, info.data):
            try:
                kept.append(dctx.decompressobj().decompress(data))
                kept_ns.append(ns)
            except zstandard.ZstdError as err:
                out.problems.append(f"{info.name}: a message at log time {ns * 1e-9:.3f} s "
                                    f"cannot be decompressed ({err}); skipped")
        info.log_ns, info.data = kept_ns, kept


def _inside(bag_dir: Path, name: Any, meta_path: Path) -> Path:
    """``bag_dir / name`` for a data file listed in metadata.yaml, which must stay inside the bag.

    Raises:
        BagReadError: the name is not a string, is absolute, or leads out of the bag directory.
    """
    if not isinstance(name, str) or not name:
        raise BagReadError(f"{meta_path}: relative_file_paths entry {name!r} is not a file name")
    norm = os.path.normpath(name)
    if os.path.isabs(norm) or norm == os.pardir or norm.startswith(os.pardir + os.sep):
        raise BagReadError(f"{meta_path}: data file {name!r} lies outside the bag directory; "
                           "refused")
    return bag_dir / norm


def _bag_files(path: Path, out: BagData) -> tuple[list[Path], str]:
    """Data files of a bag directory and its storage identifier (from metadata.yaml)."""
    meta_path = path / "metadata.yaml"
    storage = "mcap"
    if meta_path.is_file():
        try:
            meta = load_yaml(meta_path.read_text())
            info = meta["rosbag2_bagfile_information"]
            out.metadata = info
            storage = str(info.get("storage_identifier", "mcap"))
            files = [_inside(path, f, meta_path) for f in info.get("relative_file_paths", [])]
        except (yaml.YAMLError, KeyError, TypeError, AttributeError) as err:
            out.problems.append(f"{meta_path}: unreadable ({err}); reading the data files")
            files = _data_files(path)
    else:
        files = _data_files(path)
        if files:
            out.problems.append(f"{path}: no metadata.yaml (the recorder did not close the "
                                "bag: crashed or killed?); reading the data files directly")
    for f in files:
        if not f.is_file():
            out.problems.append(f"{f}: listed in metadata.yaml but missing")
    files = [f for f in files if f.is_file()]
    if not files:
        raise BagReadError(f"{path}: a directory without bag files (no .mcap, .mcap.zstd or "
                           ".db3)")
    return files, storage


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> BagData:
    """Read a rosbag2 bag (directory with metadata.yaml, or a bare ``.mcap`` file).

    Keeps the raw CDR of ``topics`` (default: all) in memory; other topics are listed with their
    type but no messages. Damage (truncation, bad chunks, a missing ``metadata.yaml``, split
    files missing) is recorded in ``BagData.problems`` and reading goes on with what is left.

    Raises:
        BagReadError: the path is not a bag, or no file of it can be read at all.
    """
    path = Path(path)
    out = BagData(path)
    wanted = set(topics) if topics is not None else None
    if not path.exists():
        raise BagReadError(f"{path}: no such file or directory")
    files, storage = _bag_files(path, out) if path.is_dir() else ([path], "mcap")
    if storage == "sqlite3" or any(f.suffix == ".db3" for f in files):
        if not path.is_dir() or out.metadata is None:
            raise BagReadError(f"{path}: SQLite3 bags need their directory with metadata.yaml")
        try:
            _read_sqlite(path, out, wanted)
        except Exception as err:
            raise BagReadError(f"{path}: cannot read SQLite3 bag: {err}") from err
        out.files.extend(files)
        return out
    for f in files:
        try:
            _McapFile(f, out, wanted).run()
        except BagReadError as err:
            if len(files) == 1:
                raise
            out.problems.append(str(err))
            continue
        except OSError as err:
            raise BagReadError(f"{f}: cannot read: {err.strerror}") from err
        out.files.append(f)
    if not out.files:
        raise BagReadError(f"{path}: none of its files could be read")
    if str((out.metadata or {}).get("compression_mode") or "").lower() == "message":
        _decompress_messages(out)
    return out

"""rosbag2 / MCAP bags, written and read here: crash-safe writing, splitting, recovery.

The MCAP format itself is the `mcap` library's: its `Writer` writes every record (chunks,
zstd / lz4, message indexes, summary, footer) and its record classes and `breakup_chunk` read
them. What no library does is ours:

Writing (`BagWriter`): one bag directory, one or more `.mcap` files (`<dir>_<i>.mcap`, split by
size or duration), `ros2` profile, `cdr` messages, `ros2msg` schemas as the Jazzy typestore
generates them, channel metadata `offered_qos_profiles` / `topic_type_hash` as rosbag2 writes
them, and `metadata.yaml` (rosbag2 version 9) when the bag is closed. The flush policy is the
crash-safety: the open chunk is closed and flushed to the OS (`Writer.flush`) every `flush_s`
seconds (`tick()`) or `chunk_bytes` bytes, so a SIGKILLed writer loses at most the open chunk.

Reading (`open_bag`, `iter_messages`): the data section of every file is read record by record
with our own framing loop (below, `McapScanner`), so a file without summary or footer (its
writer was killed) still yields every complete chunk; such a file raises a
`BagRecoveryWarning` that says what was recovered and what was lost. Anything that is not a
bag raises `BagError` with a message that says why.
"""

from __future__ import annotations

import heapq
import io
import itertools
import os
import re
import struct
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path, PurePath

import yaml
from mcap import records as R
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from cmaml_ros.files import read_bounded

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
LIBRARY = "cmaml_ros-mcap_io"
COMPRESSIONS = {"": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
MAX_CHUNK_BYTES = 1 << 30  # a chunk that says it inflates to more is refused, not allocated
MAX_METADATA_BYTES = 1 << 24  # metadata.yaml: a few KB per file and topic
_REC = struct.Struct("<BQ")  # a record's opcode and length


class BagError(ValueError):
    """A path that is not a readable bag."""


class BagRecoveryWarning(UserWarning):
    """A bag file whose writer did not close it: what was recovered and what was lost."""


def qos_yaml(offered: list[dict]) -> str:
    """offered_qos_profiles as rosbag2 writes them into MCAP channel metadata (a YAML list)."""
    return (
        yaml.safe_dump(offered, default_flow_style=False, sort_keys=False).strip()
        if offered
        else ""
    )


@dataclass
class _Topic:
    id: int
    topic: str
    msgtype: str
    offered_qos: list[dict]
    type_hash: str

    def channel_metadata(self) -> dict[str, str]:
        meta = {"offered_qos_profiles": qos_yaml(self.offered_qos)}
        if self.type_hash:
            meta["topic_type_hash"] = self.type_hash
        return meta


class McapFile:
    """One MCAP file (ros2 profile) on the `mcap` library's Writer. Chunks are closed only
    when we say (`close_chunk`: the flush policy is the caller's); `chunk_bytes` is the open
    chunk's size, `size` the bytes handed to the OS plus the open chunk."""

    def __init__(self, path: Path, compression: str = "", library: str = LIBRARY):
        if compression not in COMPRESSIONS:
            raise ValueError(
                f"compression must be one of {list(COMPRESSIONS)}, got {compression!r}"
            )
        self.path = Path(path)
        self.f = self.path.open("xb")
        # chunk_size: never closed by the library itself, only by close_chunk().
        self.w = Writer(self.f, chunk_size=1 << 62, compression=COMPRESSIONS[compression])
        self.w.start(profile=PROFILE, library=library)
        self.w.flush()
        self.compression = compression
        self.chunk_bytes = 0
        self.chunk_opened = 0.0  # monotonic time of the open chunk's first message
        self.message_count = 0
        self.start_time = 0
        self.end_time = 0

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        return self.w.register_schema(name, encoding, data)

    def add_channel(self, topic: str, encoding: str, schema_id: int, metadata: dict) -> int:
        return self.w.register_channel(topic, encoding, schema_id, metadata)

    def write(self, cid: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        if not self.chunk_bytes:
            self.chunk_opened = time.monotonic()
        self.w.add_message(cid, log_time, data, publish_time, sequence)
        self.chunk_bytes += 31 + len(data)  # the message record's size
        if not self.message_count or log_time < self.start_time:
            self.start_time = log_time
        self.end_time = max(self.end_time, log_time)
        self.message_count += 1

    def close_chunk(self) -> None:
        """Write the open chunk and its message indexes, and flush them to the OS."""
        if self.chunk_bytes:
            self.w.flush()
            self.chunk_bytes = 0

    @property
    def size(self) -> int:
        return self.f.tell() + self.chunk_bytes

    def close(self, metadata_yaml: str | None = None) -> None:
        """Close the last chunk, then the rosbag2 metadata record, summary and footer."""
        self.close_chunk()
        if metadata_yaml is not None:
            self.w.add_metadata("rosbag2", {"serialized_metadata": metadata_yaml})
        self.w.finish()
        self.f.close()

    def abort(self) -> None:
        self.f.close()


# --- bag directories ------------------------------------------------------------------------
def qos_dict(q) -> dict:
    """An rclpy QoSProfile (as a publisher offers it) in rosbag2's version-9 metadata layout."""
    history = {0: "system_default", 1: "keep_last", 2: "keep_all"}
    reliability = {0: "system_default", 1: "reliable", 2: "best_effort", 4: "best_available"}
    durability = {0: "system_default", 1: "transient_local", 2: "volatile", 4: "best_available"}
    liveliness = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 5: "best_available"}

    def dur(d) -> dict:
        ns = int(d.nanoseconds)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    return {
        "history": history.get(int(q.history), "unknown"),
        "depth": int(q.depth),
        "reliability": reliability.get(int(q.reliability), "unknown"),
        "durability": durability.get(int(q.durability), "unknown"),
        "deadline": dur(q.deadline),
        "lifespan": dur(q.lifespan),
        "liveliness": liveliness.get(int(q.liveliness), "unknown"),
        "liveliness_lease_duration": dur(q.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions),
    }


@dataclass
class FileInfo:
    path: str
    start: int = 0
    end: int = 0
    count: int = 0


def metadata_dict(
    files: list[FileInfo],
    topics: list[dict],
    compression: str = "",
    distro: str = "jazzy",
    custom: dict[str, str] | None = None,
) -> dict:
    """rosbag2 version-9 `metadata.yaml` content. topics: name, type, offered_qos (list of
    dicts), type_hash, count. MCAP chunk compression is storage-internal, so rosbag2's
    compression_format / compression_mode stay empty (as rosbag2 writes them)."""
    counted = [f for f in files if f.count]
    start = min((f.start for f in counted), default=0)
    end = max((f.end for f in counted), default=0)
    return {
        "rosbag2_bagfile_information": {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": end - start},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(f.count for f in files),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t["name"],
                        "type": t["type"],
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t["offered_qos"],
                        "type_description_hash": t["type_hash"],
                    },
                    "message_count": t["count"],
                }
                for t in topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f.path for f in files],
            "files": [
                {
                    "path": f.path,
                    "starting_time": {"nanoseconds_since_epoch": f.start},
                    "duration": {"nanoseconds": f.end - f.start},
                    "message_count": f.count,
                }
                for f in files
            ],
            "custom_data": {
                "writer": LIBRARY,
                "chunk_compression": compression or "none",
                **(custom or {}),
            },
            "ros_distro": distro,
        }
    }


def write_metadata(bag: Path, meta: dict) -> None:
    tmp = bag / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump(meta, default_flow_style=False, sort_keys=False))
    os.replace(tmp, bag / "metadata.yaml")


class BagWriter:
    """A rosbag2 bag directory of MCAP files, written crash-safely (see the module doc).

    `add_topic(...) -> id`, `write(id, log_time_ns, data, publish_time_ns, sequence)`,
    `tick()` (call regularly: closes a chunk older than flush_s), `close()`.
    Splits into a new file when the current one reaches `max_bag_size` bytes or spans
    `max_bag_duration_s` seconds of log time (0: never)."""

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str = "",
        chunk_bytes: int = 1 << 20,
        flush_s: float = 0.5,
        max_bag_size: int = 0,
        max_bag_duration_s: float = 0.0,
        typestore=None,
    ):
        if compression not in COMPRESSIONS:
            raise ValueError(
                f"compression must be one of {list(COMPRESSIONS)}, got {compression!r}"
            )
        if max_bag_size < 0 or max_bag_duration_s < 0 or flush_s <= 0 or chunk_bytes <= 0:
            raise ValueError("max_bag_size, max_bag_duration_s >= 0; flush_s, chunk_bytes > 0")
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; refusing to overwrite a bag")
        self.path.mkdir(parents=True)
        self.compression = compression
        self.chunk_bytes = int(chunk_bytes)
        self.flush_s = float(flush_s)
        self.max_bag_size = int(max_bag_size)
        self.max_duration_ns = int(max_bag_duration_s * 1e9)
        self._typestore = typestore
        self.topics: list[_Topic] = []
        self.schemas: dict[str, bytes] = {}  # type -> its ros2msg definition
        self.counts: dict[int, int] = {}
        self.flushed: dict[int, int] = {}  # per topic: messages in chunks handed to the OS
        self.custom_data: dict[str, str] = {}  # more of metadata.yaml's custom_data (strings)
        self.files: list[FileInfo] = []
        self.file: McapFile | None = None
        self._file_start = -1
        self._open_file()

    @property
    def typestore(self):
        if self._typestore is None:
            from rosbags.typesys import Stores, get_typestore  # loaded once, when first asked

            self._typestore = get_typestore(Stores.ROS2_JAZZY)
        return self._typestore

    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self.files)}.mcap"
        self.file = McapFile(self.path / name, self.compression)
        self.files.append(FileInfo(name))
        self._file_start = -1
        self._schema_ids = {
            typ: self.file.add_schema(typ, "ros2msg", d) for typ, d in self.schemas.items()
        }
        self._channel_ids = {}
        for t in self.topics:
            self._add_channel(t)

    def _add_channel(self, t: _Topic) -> None:
        sid = self._schema_ids[t.msgtype]
        self._channel_ids[t.id] = self.file.add_channel(t.topic, "cdr", sid, t.channel_metadata())

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        offered_qos: list[dict] | None = None,
        msgdef: str | None = None,
        type_hash: str | None = None,
    ) -> int:
        if msgtype not in self.schemas:
            if msgdef is None:
                msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            self.schemas[msgtype] = msgdef.encode()
            self._schema_ids[msgtype] = self.file.add_schema(msgtype, "ros2msg", msgdef.encode())
        if type_hash is None:
            try:
                type_hash = self.typestore.hash_rihs01(msgtype)
            except Exception:  # a type the typestore does not know: rosbag2 also allows ""
                type_hash = ""
        t = _Topic(len(self.topics) + 1, topic, msgtype, list(offered_qos or []), type_hash)
        self.topics.append(t)
        self.counts[t.id] = 0
        self.flushed[t.id] = 0
        self._add_channel(t)
        return t.id

    def write(
        self, tid: int, log_time: int, data: bytes, publish_time: int = 0, sequence: int = 0
    ) -> None:
        f = self.file
        if self._file_start < 0:
            self._file_start = log_time
        elif (self.max_bag_size and f.size + len(data) + 31 > self.max_bag_size) or (
            self.max_duration_ns and log_time - self._file_start >= self.max_duration_ns
        ):
            self._split()
            f = self.file
            self._file_start = log_time
        f.write(self._channel_ids[tid], log_time, data, publish_time or log_time, sequence)
        self.counts[tid] += 1
        if f.chunk_bytes >= self.chunk_bytes:
            self._close_chunk()

    def _close_chunk(self) -> None:
        self.file.close_chunk()
        self.flushed = dict(self.counts)  # everything written so far is with the OS now

    def tick(self, now: float | None = None) -> None:
        """Close the open chunk (and flush it) once it is flush_s old."""
        f = self.file
        if (
            f.chunk_bytes
            and (time.monotonic() if now is None else now) - f.chunk_opened >= self.flush_s
        ):
            self._close_chunk()

    def _close_file(self) -> None:
        f = self.file
        self._close_chunk()
        info = self.files[-1]
        info.start, info.end, info.count = f.start_time, f.end_time, f.message_count
        f.close(yaml.safe_dump(self._metadata()["rosbag2_bagfile_information"], sort_keys=False))

    def _split(self) -> None:
        self._close_file()
        self._open_file()

    def _metadata(self) -> dict:
        topics = [
            {
                "name": t.topic,
                "type": t.msgtype,
                "offered_qos": t.offered_qos,
                "type_hash": t.type_hash,
                "count": self.counts[t.id],
            }
            for t in self.topics
        ]
        return metadata_dict(self.files, topics, self.compression, custom=self.custom_data)

    def close(self) -> dict:
        """Close the last file with its summary and footer, then write metadata.yaml."""
        if self.file is None:
            return {}
        self._close_file()
        self.file = None
        meta = self._metadata()
        write_metadata(self.path, meta)
        return meta


# --- reading --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    msgtype: str
    encoding: str
    metadata: dict
    schema_encoding: str
    schema_data: bytes

    @property
    def offered_qos(self) -> list[dict]:
        text = self.metadata.get("offered_qos_profiles", "")
        try:
            got = yaml.safe_load(text) if text else []
        except yaml.YAMLError:
            return []
        return got if isinstance(got, list) else []


@dataclass
class FileReport:
    """What a scan of one file found (filled in while its messages are read)."""

    path: Path
    messages: int = 0
    chunks: int = 0
    complete: bool = False  # the data section ended with DataEnd (the writer closed the file)
    footer_ok: bool = False  # ... and the file ends with a footer and the closing magic
    good_bytes: int = 0  # end offset of the last complete record
    size: int = 0
    problems: list[str] = field(default_factory=list)
    compression: set = field(default_factory=set)
    start_time: int = 0
    end_time: int = 0
    counts: dict = field(default_factory=dict)  # channel id -> messages

    @property
    def lost_bytes(self) -> int:
        return 0 if self.complete else self.size - self.good_bytes


# The records a scan decodes (with the library's readers); everything else is skipped.
_READERS = {
    Opcode.HEADER: R.Header.read,
    Opcode.SCHEMA: R.Schema.read,
    Opcode.CHANNEL: R.Channel.read,
    Opcode.CHUNK: R.Chunk.read,
    Opcode.DATA_END: R.DataEnd.read,
    Opcode.FOOTER: R.Footer.read,
}
_DECODE_ERRORS = (McapError, struct.error, ValueError, UnicodeDecodeError, KeyError)


class McapScanner:
    """Stream one MCAP file's data section: schemas, channels, messages; tolerant of a
    truncated tail (every complete record before it is read).

    The framing loop is ours, the record decoding the library's: mcap 1.6.0's StreamReader
    reports no record offsets (what was recovered, what was lost) and accepts a short read
    at a torn tail as a whole record; here every record is checked against the file's end
    before it is decoded, so a torn record is never mistaken for data."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, Channel] = {}
        self.report = FileReport(self.path)

    def _frames(self, f, pos: int) -> Iterator[tuple[int, int, int, bytes | None]]:
        """(offset, opcode, length, body or None when skipped) of each whole record from pos;
        stops at the first record that does not fit in the file (noted in the report)."""
        rep = self.report
        while True:
            hdr = f.read(9)
            if len(hdr) < 9:
                if hdr:
                    rep.problems.append(f"truncated record header at byte {pos}")
                return
            op, n = _REC.unpack(hdr)
            if pos + 9 + n > rep.size:
                rep.problems.append(
                    f"record 0x{op:02x} at byte {pos} runs past the end of the file"
                )
                return
            if op in _READERS:
                body = f.read(n)
            else:
                f.seek(n, 1)
                body = None
            yield pos, op, n, body
            pos += 9 + n

    def _schema(self, s: R.Schema) -> None:
        self.schemas[s.id] = (s.name, s.encoding, bytes(s.data))

    def _channel(self, c: R.Channel) -> Channel:
        name, senc, data = self.schemas.get(c.schema_id, ("", "", b""))
        ch = Channel(
            c.id, c.schema_id, c.topic, name, c.message_encoding, dict(c.metadata), senc, data
        )
        self.channels[c.id] = ch
        return ch

    def _header(self, f) -> int:
        """Check the magic and the ros2 header record; return the offset after the header."""
        path = self.path
        head = f.read(8)
        if not head:
            raise BagError(f"{path}: empty file, not an MCAP file")
        if head != MAGIC:
            raise BagError(f"{path}: not an MCAP file (starts with {head!r})")
        first = next(self._frames(f, 8), None)
        self.report.problems.clear()
        if first is None or first[1] != Opcode.HEADER:
            raise BagError(f"{path}: MCAP file without a header record (truncated or corrupt)")
        try:
            header = R.Header.read(ReadDataStream(io.BytesIO(first[3])))
        except _DECODE_ERRORS:
            raise BagError(f"{path}: MCAP header record is corrupt") from None
        if header.profile != PROFILE:
            raise BagError(
                f"{path}: MCAP profile {header.profile!r} is not 'ros2' (not a ROS 2 bag)"
            )
        return 8 + 9 + first[2]

    def _chunk_records(self, chunk: R.Chunk, pos: int):
        self.report.compression.add(chunk.compression)
        if chunk.uncompressed_size > MAX_CHUNK_BYTES:
            self.report.problems.append(
                f"chunk at byte {pos} claims {chunk.uncompressed_size:,} bytes, skipped"
            )
            return None
        try:
            recs = breakup_chunk(chunk, validate_crc=True)
        except Exception as e:  # decompression (zstd / lz4 errors), CRC, torn records inside
            self.report.problems.append(
                f"chunk at byte {pos} is unreadable ({type(e).__name__}: {e}), skipped"
            )
            return None
        return recs

    def messages(
        self, want: Callable[[Channel], bool] | None = None
    ) -> Iterator[tuple[Channel, int, int, bytes]]:
        """(channel, log_time, publish_time, data) in file order; `want` filters channels."""
        rep = self.report
        with self.path.open("rb") as f:
            f.seek(0, 2)
            rep.size = f.tell()
            f.seek(0)
            pos = self._header(f)
            rep.good_bytes = pos
            wanted: dict[int, Channel | None] = {}

            def admit(c: R.Channel) -> None:
                ch = self._channel(c)
                wanted[ch.id] = ch if want is None or want(ch) else None

            frames = self._frames(f, pos)
            for pos, op, n, body in frames:
                try:
                    rec = (
                        _READERS[op](ReadDataStream(io.BytesIO(body))) if body is not None else None
                    )
                    if op == Opcode.CHUNK:
                        recs = self._chunk_records(rec, pos)
                        if recs is not None:
                            rep.chunks += 1
                            yield from self._records(recs, wanted, admit)
                    elif op == Opcode.SCHEMA:
                        self._schema(rec)
                    elif op == Opcode.CHANNEL:
                        admit(rec)
                except _DECODE_ERRORS as e:
                    rep.problems.append(f"corrupt record 0x{op:02x} at byte {pos}: {e}")
                rep.good_bytes = pos + 9 + n
                if op == Opcode.DATA_END:
                    rep.complete = True
                    break
            else:
                return
            self._summary(f, frames)

    def _summary(self, f, frames) -> None:
        """After the data: the summary (schemas and channels repeated there name the topics
        that have no message) up to a footer followed by the closing magic at the end."""
        rep = self.report
        for _pos, op, _n, body in frames:
            try:
                rec = _READERS[op](ReadDataStream(io.BytesIO(body))) if body is not None else None
            except _DECODE_ERRORS:
                break
            if op == Opcode.SCHEMA and rec.id not in self.schemas:
                self._schema(rec)
            elif op == Opcode.CHANNEL and rec.id not in self.channels:
                self._channel(rec)
            elif op == Opcode.FOOTER:
                rep.footer_ok = f.read(9) == MAGIC
                break
        if not rep.footer_ok:
            rep.problems.append("the summary or footer after the data is damaged")

    def _records(
        self, recs: list, wanted: dict, admit
    ) -> Iterator[tuple[Channel, int, int, bytes]]:
        rep = self.report
        counts = rep.counts
        for r in recs:
            if type(r) is R.Message:
                cid, lt = r.channel_id, r.log_time
                rep.messages += 1
                counts[cid] = counts.get(cid, 0) + 1
                if lt < rep.start_time or rep.messages == 1:
                    rep.start_time = lt
                if lt > rep.end_time:
                    rep.end_time = lt
                ch = wanted.get(cid)
                if ch is not None:
                    yield ch, lt, r.publish_time, r.data
            elif type(r) is R.Schema:
                self._schema(r)
            elif type(r) is R.Channel:
                admit(r)


def natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


@dataclass
class Bag:
    """A bag directory (or one .mcap file): its files in order, and metadata.yaml if any."""

    path: Path
    files: list[Path]
    metadata: dict | None

    @property
    def has_metadata(self) -> bool:
        return self.metadata is not None


def open_bag(path: str | Path) -> Bag:
    """Find a bag's files; BagError when the path is not a bag (nothing is read yet)."""
    p = Path(path)
    if p.is_file():
        return Bag(p, [p], None)
    if not p.is_dir():
        raise BagError(f"{p} does not exist")
    meta_path = p / "metadata.yaml"
    if not meta_path.is_file():
        files = sorted(p.glob("*.mcap"), key=natural_key)
        if not files:
            raise BagError(f"{p} is not a rosbag2 directory (no metadata.yaml and no .mcap files)")
        return Bag(p, files, None)
    try:
        meta = yaml.safe_load(read_bounded(meta_path, MAX_METADATA_BYTES, "bag metadata"))
        info = meta["rosbag2_bagfile_information"]
        version = info["version"]
        if not isinstance(version, int) or version > 9:
            raise ValueError(f"rosbag2 metadata version {version!r} is not supported (<= 9)")
        storage = info.get("storage_identifier", "")
        if storage != "mcap":
            raise ValueError(f"storage {storage!r} is not mcap")
        files = [p / PurePath(str(x)).name for x in info["relative_file_paths"]]
    except BagError:
        raise
    except Exception as e:  # YAML errors, missing keys, wrong types
        raise BagError(f"cannot open {p} as a bag: {type(e).__name__}: {e}") from None
    if missing := [f.name for f in files if not f.is_file()]:
        raise BagError(
            f"cannot open {p} as a bag: files listed in metadata.yaml are missing: {missing}"
        )
    return Bag(p, files, info)


def _bag_paths(paths) -> list[Bag]:
    if isinstance(paths, str | Path):
        paths = [paths]
    return [open_bag(p) for p in paths]


def recovery_message(bag: Bag, rep: FileReport) -> str:
    why = "no MCAP footer or summary" + ("" if bag.has_metadata else ", no metadata.yaml")
    return (
        f"{rep.path}: its writer did not close it ({why}); recovered {rep.messages:,} messages "
        f"in {rep.chunks} complete chunks ({rep.good_bytes:,} of {rep.size:,} bytes); the tail "
        f"({rep.lost_bytes:,} bytes, unfinished records) was lost. "
        f"`cmaml-ros bag repair {bag.path}` rewrites it as a valid bag."
    )


def _file_messages(bag: Bag, path: Path, want, reports: list | None):
    sc = McapScanner(path)
    try:
        yield from sc.messages(want)
    finally:
        rep = sc.report
        if reports is not None:
            reports.append((bag, sc))
    if not rep.complete:
        warnings.warn(recovery_message(bag, rep), BagRecoveryWarning, stacklevel=3)
    if rep.problems and rep.complete:
        warnings.warn(f"{path}: {'; '.join(rep.problems)}", BagRecoveryWarning, stacklevel=3)


def iter_messages(
    paths, want: Callable[[Channel], bool] | None = None, reports: list | None = None
) -> Iterator[tuple[Channel, int, int, bytes]]:
    """(channel, log_time, publish_time, data) of one or several bags (directories or .mcap
    files), merged in log-time order; files without a footer are recovered (with a warning).
    `reports`, if given, receives (bag, scanner) per file read to the end."""
    bags = _bag_paths(paths)
    # A bag's files follow each other in time (one open at a time); bags are merged.
    streams = [
        itertools.chain.from_iterable(_file_messages(b, f, want, reports) for f in b.files)
        for b in bags
    ]
    if len(streams) == 1:
        return streams[0]
    return heapq.merge(*streams, key=itemgetter(1))

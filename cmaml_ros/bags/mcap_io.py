"""rosbag2 / MCAP bags, written and read here: crash-safe writing, splitting, recovery.

Writing (`BagWriter`): one bag directory, one or more `.mcap` files (`<dir>_<i>.mcap`, split by
size or duration), `ros2` profile, `cdr` messages, `ros2msg` schemas as the Jazzy typestore
generates them, channel metadata `offered_qos_profiles` / `topic_type_hash` as rosbag2 writes
them, and `metadata.yaml` (rosbag2 version 9) when the bag is closed. Messages go into chunks
(optionally zstd-compressed); a chunk is closed, followed by its message indexes and flushed to
the OS every `flush_s` seconds (`tick()`) or `chunk_bytes` bytes, so a SIGKILLed writer loses at
most the open chunk. Schema and channel records are written (and flushed) outside chunks before
any message of theirs.

Reading (`open_bag`, `iter_messages`): the data section of every file is streamed record by
record, so a file without summary or footer (its writer was killed) still yields every complete
chunk; such a file raises a `BagRecoveryWarning` that says what was recovered and what was lost.
Anything that is not a bag raises `BagError` with a message that says why.
"""

from __future__ import annotations

import heapq
import itertools
import os
import re
import struct
import time
import warnings
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path, PurePath

import yaml

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
LIBRARY = "cmaml_ros-mcap_io"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL = 0x01, 0x02, 0x03, 0x04
OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = 0x05, 0x06, 0x07, 0x08
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX = 0x0B, 0x0C, 0x0D
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F

_REC = struct.Struct("<BQ")  # opcode, record length
_MSG = struct.Struct("<BQHIQQ")  # a whole message record header (31 bytes)
_MSG_BODY = struct.Struct("<HIQQ")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<QQQI")
_HQ = struct.Struct("<HQ")
COMPRESSIONS = ("", "zstd")


class BagError(ValueError):
    """A path that is not a readable bag."""


class BagRecoveryWarning(UserWarning):
    """A bag file whose writer did not close it: what was recovered and what was lost."""


# --- record encoding ------------------------------------------------------------------------
def _str(s: str) -> bytes:
    b = s.encode()
    return _U32.pack(len(b)) + b


def _bytes(b: bytes) -> bytes:
    return _U32.pack(len(b)) + b


def _map(d: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in d.items())
    return _U32.pack(len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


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
    schema_id: int
    offered_qos: list[dict]
    type_hash: str
    encoding: str = "cdr"

    def channel_record(self) -> bytes:
        meta = {"offered_qos_profiles": qos_yaml(self.offered_qos)}
        if self.type_hash:
            meta["topic_type_hash"] = self.type_hash
        body = (
            _U16.pack(self.id)
            + _U16.pack(self.schema_id)
            + _str(self.topic)
            + _str(self.encoding)
            + _map(meta)
        )
        return _record(OP_CHANNEL, body)


def _schema_record(sid: int, name: str, encoding: str, data: bytes) -> bytes:
    return _record(OP_SCHEMA, _U16.pack(sid) + _str(name) + _str(encoding) + _bytes(data))


class McapFileWriter:
    """One MCAP file (ros2 profile): chunks + message indexes, then summary and footer."""

    def __init__(self, path: Path, compression: str = "", library: str = LIBRARY):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
        self.path = Path(path)
        self.f = self.path.open("xb")
        self.compression = compression
        self._compress = _zstd_compressor() if compression == "zstd" else None
        self.schemas: list[bytes] = []
        self.channels: list[bytes] = []
        self.chunk_indexes: list[bytes] = []
        self.channel_counts: dict[int, int] = {}
        self.message_count = 0
        self.start_time = 0
        self.end_time = 0
        self.chunk = bytearray()
        self.index: dict[int, list[int]] = {}
        self.chunk_start = 2**64 - 1
        self.chunk_end = 0
        self.chunk_opened = 0.0  # monotonic time of the open chunk's first message
        self.size = 0
        self._out(MAGIC + _record(OP_HEADER, _str(PROFILE) + _str(library)), flush=True)

    def _out(self, data: bytes, flush: bool = False) -> None:
        self.f.write(data)
        self.size += len(data)
        if flush:
            self.f.flush()

    def add_schema(self, sid: int, name: str, encoding: str, data: bytes) -> None:
        rec = _schema_record(sid, name, encoding, data)
        self.schemas.append(rec)
        self._out(rec, flush=True)

    def add_channel_record(self, cid: int, rec: bytes) -> None:
        self.channels.append(rec)
        self.channel_counts.setdefault(cid, 0)
        self._out(rec, flush=True)

    def write(self, cid: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        chunk = self.chunk
        if not chunk:
            self.chunk_opened = time.monotonic()
        idx = self.index.get(cid)
        if idx is None:
            idx = self.index[cid] = []
        idx.append(log_time)
        idx.append(len(chunk))
        chunk += _MSG.pack(OP_MESSAGE, 22 + len(data), cid, sequence, log_time, publish_time)
        chunk += data
        if log_time < self.chunk_start:
            self.chunk_start = log_time
        if log_time > self.chunk_end:
            self.chunk_end = log_time

    def close_chunk(self) -> None:
        """Write the open chunk and its message indexes, and flush them to the OS."""
        if not self.chunk:
            return
        records = bytes(self.chunk)
        crc = zlib.crc32(records)
        data = self._compress(records) if self._compress else records
        body = (
            _CHUNK_HEAD.pack(self.chunk_start, self.chunk_end, len(records), crc)
            + _str(self.compression)
            + _U64.pack(len(data))
        )
        chunk_start_offset = self.size
        head = _REC.pack(OP_CHUNK, len(body) + len(data)) + body
        chunk_length = len(head) + len(data)
        parts = [head, data]
        offsets = []
        pos = chunk_start_offset + chunk_length
        n_msgs = 0
        for cid, idx in self.index.items():
            n = len(idx) // 2
            n_msgs += n
            self.channel_counts[cid] = self.channel_counts.get(cid, 0) + n
            rec = _record(
                OP_MESSAGE_INDEX,
                _U16.pack(cid) + _U32.pack(8 * len(idx)) + struct.pack(f"<{len(idx)}Q", *idx),
            )
            offsets.append(_HQ.pack(cid, pos))
            pos += len(rec)
            parts.append(rec)
        index_length = pos - chunk_start_offset - chunk_length
        self.chunk_indexes.append(
            _record(
                OP_CHUNK_INDEX,
                struct.pack(
                    "<QQQQ", self.chunk_start, self.chunk_end, chunk_start_offset, chunk_length
                )
                + _bytes(b"".join(offsets))
                + _U64.pack(index_length)
                + _str(self.compression)
                + struct.pack("<QQ", len(data), len(records)),
            )
        )
        if not self.message_count:
            self.start_time = self.chunk_start
        self.start_time = min(self.start_time, self.chunk_start)
        self.end_time = max(self.end_time, self.chunk_end)
        self.message_count += n_msgs
        self._out(b"".join(parts), flush=True)
        self.chunk = bytearray()
        self.index = {}
        self.chunk_start, self.chunk_end = 2**64 - 1, 0

    def pending_bytes(self) -> int:
        return self.size + len(self.chunk)

    def close(self, metadata_yaml: str | None = None) -> None:
        """Close the last chunk, write the summary (schemas, channels, statistics, chunk
        indexes, metadata index, summary offsets) and the footer."""
        self.close_chunk()
        out = bytearray()
        metadata_records = []
        if metadata_yaml is not None:
            rec = _record(
                OP_METADATA, _str("rosbag2") + _map({"serialized_metadata": metadata_yaml})
            )
            metadata_records.append((self.size, len(rec)))
            out += rec
        out += _record(OP_DATA_END, _U32.pack(0))
        summary_start = self.size + len(out)
        groups = []

        def group(op: int, records: Iterable[bytes]) -> None:
            start = self.size + len(out)  # the file offset of the group
            blob = b"".join(records)
            if blob:
                groups.append((op, start, len(blob)))
                out.extend(blob)

        group(OP_SCHEMA, self.schemas)
        group(OP_CHANNEL, self.channels)
        counts = b"".join(_HQ.pack(c, n) for c, n in sorted(self.channel_counts.items()))
        group(
            OP_STATISTICS,
            [
                _record(
                    OP_STATISTICS,
                    struct.pack(
                        "<QHIIIIQQ",
                        self.message_count,
                        len(self.schemas),
                        len(self.channels),
                        0,
                        len(metadata_records),
                        len(self.chunk_indexes),
                        self.start_time if self.message_count else 0,
                        self.end_time if self.message_count else 0,
                    )
                    + _bytes(counts),
                )
            ],
        )
        group(OP_CHUNK_INDEX, self.chunk_indexes)
        group(
            OP_METADATA_INDEX,
            [
                _record(OP_METADATA_INDEX, struct.pack("<QQ", off, n) + _str("rosbag2"))
                for off, n in metadata_records
            ],
        )
        summary_offset_start = self.size + len(out)
        for op, start, length in groups:
            out += _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length))
        summary_end = self.size + len(out)
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(
            footer_head, zlib.crc32(out[summary_start - self.size : summary_end - self.size])
        )
        out += footer_head + _U32.pack(crc) + MAGIC
        self._out(bytes(out), flush=True)
        self.f.close()


def _zstd_compressor() -> Callable[[bytes], bytes]:
    import zstandard

    return zstandard.ZstdCompressor(level=3).compress


def _zstd_decompress(data: bytes, size: int) -> bytes:
    import zstandard

    return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)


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
class _FileInfo:
    path: str
    start: int = 0
    end: int = 0
    count: int = 0


def metadata_dict(
    files: list[_FileInfo],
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
            raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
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
        self.schemas: dict[str, tuple[int, str, bytes]] = {}
        self.counts: dict[int, int] = {}
        self.flushed: dict[int, int] = {}  # per topic: messages in chunks handed to the OS
        self.custom_data: dict[str, str] = {}  # more of metadata.yaml's custom_data (strings)
        self.files: list[_FileInfo] = []
        self.file: McapFileWriter | None = None
        self._file_start = -1
        self._open_file()

    @property
    def typestore(self):
        if self._typestore is None:
            from rosbags.typesys import Stores, get_typestore

            self._typestore = get_typestore(Stores.ROS2_JAZZY)
        return self._typestore

    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self.files)}.mcap"
        self.file = McapFileWriter(self.path / name, self.compression)
        self.files.append(_FileInfo(name))
        self._file_start = -1
        for sid, name_, data in self.schemas.values():
            self.file.add_schema(sid, name_, "ros2msg", data)
        for t in self.topics:
            self.file.add_channel_record(t.id, t.channel_record())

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
            sid = len(self.schemas) + 1
            self.schemas[msgtype] = (sid, msgtype, msgdef.encode())
            self.file.add_schema(sid, msgtype, "ros2msg", msgdef.encode())
        if type_hash is None:
            try:
                type_hash = self.typestore.hash_rihs01(msgtype)
            except Exception:  # a type the typestore does not know: rosbag2 also allows ""
                type_hash = ""
        t = _Topic(
            len(self.topics) + 1,
            topic,
            msgtype,
            self.schemas[msgtype][0],
            list(offered_qos or []),
            type_hash,
        )
        self.topics.append(t)
        self.counts[t.id] = 0
        self.flushed[t.id] = 0
        self.file.add_channel_record(t.id, t.channel_record())
        return t.id

    def write(
        self, tid: int, log_time: int, data: bytes, publish_time: int = 0, sequence: int = 0
    ) -> None:
        f = self.file
        if self._file_start < 0:
            self._file_start = log_time
        elif (self.max_bag_size and f.pending_bytes() + len(data) + 31 > self.max_bag_size) or (
            self.max_duration_ns and log_time - self._file_start >= self.max_duration_ns
        ):
            self._split()
            f = self.file
            self._file_start = log_time
        f.write(tid, log_time, data, publish_time or log_time, sequence)
        self.counts[tid] += 1
        if len(f.chunk) >= self.chunk_bytes:
            self._close_chunk()

    def _close_chunk(self) -> None:
        self.file.close_chunk()
        self.flushed = dict(self.counts)  # everything written so far is with the OS now

    def tick(self, now: float | None = None) -> None:
        """Close the open chunk (and flush it) once it is flush_s old."""
        f = self.file
        if f.chunk and (time.monotonic() if now is None else now) - f.chunk_opened >= self.flush_s:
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

    def record(self) -> bytes:
        """This channel as an MCAP channel record."""
        body = _U16.pack(self.id) + _U16.pack(self.schema_id) + _str(self.topic)
        return _record(OP_CHANNEL, body + _str(self.encoding) + _map(self.metadata))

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


def _check_header(f, path: Path) -> int:
    """Check the magic and the ros2 header record; return the offset after the header."""
    head = f.read(17)
    if len(head) == 0:
        raise BagError(f"{path}: empty file, not an MCAP file")
    if head[:8] != MAGIC:
        raise BagError(f"{path}: not an MCAP file (starts with {head[:8]!r})")
    if len(head) < 17 or head[8] != OP_HEADER:
        raise BagError(f"{path}: MCAP file without a header record (truncated or corrupt)")
    (n,) = _U64.unpack_from(head, 9)
    body = f.read(min(n, 1 << 20))
    if len(body) < n or n < 8:
        raise BagError(f"{path}: MCAP header record is truncated or corrupt")
    try:
        profile, _ = _read_str(body, 0)
    except (ValueError, UnicodeDecodeError, struct.error):
        raise BagError(f"{path}: MCAP header record is corrupt") from None
    if profile != PROFILE:
        raise BagError(f"{path}: MCAP profile {profile!r} is not 'ros2' (not a ROS 2 bag)")
    return 17 + n


def _read_str(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise ValueError("string runs past its record")
    return bytes(buf[pos + 4 : end]).decode(), end


def _parse_map(buf, pos: int) -> tuple[dict, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    pos += 4
    out = {}
    while pos < end:
        k, pos = _read_str(buf, pos)
        v, pos = _read_str(buf, pos)
        out[k] = v
    return out, end


class McapScanner:
    """Stream one MCAP file's data section: schemas, channels, messages; tolerant of a
    truncated tail (every complete record before it is read)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, Channel] = {}
        self.report = FileReport(self.path)

    def _schema(self, buf, pos: int) -> None:
        (sid,) = _U16.unpack_from(buf, pos)
        name, pos = _read_str(buf, pos + 2)
        enc, pos = _read_str(buf, pos)
        (n,) = _U32.unpack_from(buf, pos)
        self.schemas[sid] = (name, enc, bytes(buf[pos + 4 : pos + 4 + n]))

    def _channel(self, buf, pos: int) -> Channel:
        cid, sid = struct.unpack_from("<HH", buf, pos)
        topic, pos = _read_str(buf, pos + 4)
        enc, pos = _read_str(buf, pos)
        meta, _ = _parse_map(buf, pos)
        name, senc, data = self.schemas.get(sid, ("", "", b""))
        ch = Channel(cid, sid, topic, name, enc, meta, senc, data)
        self.channels[cid] = ch
        return ch

    def messages(
        self, want: Callable[[Channel], bool] | None = None
    ) -> Iterator[tuple[Channel, int, int, bytes]]:
        """(channel, log_time, publish_time, data) in file order; `want` filters channels."""
        rep = self.report
        with self.path.open("rb") as f:
            pos = _check_header(f, self.path)
            f.seek(0, 2)
            rep.size = f.tell()
            f.seek(pos)
            rep.good_bytes = pos
            wanted: dict[int, Channel | None] = {}

            def admit(ch: Channel) -> None:
                wanted[ch.id] = ch if want is None or want(ch) else None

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
                if op == OP_DATA_END:
                    rep.complete = True
                    rep.good_bytes = pos + 9 + n
                    f.seek(max(rep.size - 37, 0))
                    tail = f.read(37)
                    rep.footer_ok = (
                        len(tail) == 37
                        and tail[-8:] == MAGIC
                        and tail[:9] == _REC.pack(OP_FOOTER, 20)
                        and rep.size - 37 >= rep.good_bytes
                    )
                    if not rep.footer_ok:
                        rep.problems.append("the summary or footer after the data is damaged")
                    return
                if op in (OP_CHUNK, OP_MESSAGE, OP_SCHEMA, OP_CHANNEL):
                    body = f.read(n)
                    if len(body) < n:
                        rep.problems.append(f"record at byte {pos} is cut short")
                        return
                else:
                    f.seek(n, 1)
                    body = b""
                try:
                    if op == OP_CHUNK:
                        recs = self._chunk_records(body, pos)
                        if recs is not None:
                            rep.chunks += 1
                            yield from self._records(recs, wanted, admit)
                    elif op == OP_MESSAGE:
                        yield from self._records(hdr + body, wanted, admit)
                    elif op == OP_SCHEMA:
                        self._schema(body, 0)
                    elif op == OP_CHANNEL:
                        admit(self._channel(body, 0))
                except (struct.error, ValueError, UnicodeDecodeError) as e:
                    rep.problems.append(f"corrupt record 0x{op:02x} at byte {pos}: {e}")
                pos += 9 + n
                rep.good_bytes = pos

    def _chunk_records(self, body: bytes, pos: int):
        _, _, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
        comp, p = _read_str(body, 28)
        (csize,) = _U64.unpack_from(body, p)
        data = body[p + 8 : p + 8 + csize]
        self.report.compression.add(comp)
        try:
            if comp == "":
                recs = data
            elif comp == "zstd":
                recs = _zstd_decompress(data, usize)
            elif comp == "lz4":
                import lz4.frame

                recs = lz4.frame.decompress(data)
            else:
                self.report.problems.append(
                    f"chunk at byte {pos}: unsupported compression {comp!r}"
                )
                return None
        except Exception as e:  # zstd / lz4 raise their own error types
            self.report.problems.append(f"chunk at byte {pos} does not decompress: {e}")
            return None
        if len(recs) != usize or (crc and zlib.crc32(recs) != crc):
            self.report.problems.append(f"chunk at byte {pos}: size or CRC mismatch, skipped")
            return None
        return recs

    def _records(
        self, buf: bytes, wanted: dict, admit
    ) -> Iterator[tuple[Channel, int, int, bytes]]:
        rep = self.report
        counts = rep.counts
        n_buf = len(buf)
        pos = 0
        unpack = _MSG.unpack_from
        while pos < n_buf:
            op = buf[pos]
            if op == OP_MESSAGE:
                _, n, cid, _seq, lt, pt = unpack(buf, pos)
                end = pos + 9 + n
                if end > n_buf:
                    raise ValueError("message record runs past its chunk")
                rep.messages += 1
                counts[cid] = counts.get(cid, 0) + 1
                if lt < rep.start_time or rep.messages == 1:
                    rep.start_time = lt
                if lt > rep.end_time:
                    rep.end_time = lt
                ch = wanted.get(cid)
                if ch is not None:
                    yield ch, lt, pt, buf[pos + 31 : end]
                pos = end
                continue
            (n,) = _U64.unpack_from(buf, pos + 1)
            if op == OP_SCHEMA:
                self._schema(buf, pos + 9)
            elif op == OP_CHANNEL:
                admit(self._channel(buf, pos + 9))
            pos += 9 + n


def _natural_key(p: Path):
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
        files = sorted(p.glob("*.mcap"), key=_natural_key)
        if not files:
            raise BagError(f"{p} is not a rosbag2 directory (no metadata.yaml and no .mcap files)")
        return Bag(p, files, None)
    try:
        meta = yaml.safe_load(meta_path.read_text())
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

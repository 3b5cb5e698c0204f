"""`cmaml-ros bag repair DIR`: rewrite a bag whose recorder was killed as a valid bag.

Every file without a valid footer is rewritten from what is recoverable (every complete chunk:
the same schemas, channels, raw messages, log and publish times) into a valid MCAP file with a
summary, which then replaces it; files that were closed cleanly are left as they are. Then
`metadata.yaml` (rosbag2 version 9) is written from all files. The unfinished tail of a killed
recorder's file (at most its last `flush_s` of messages) cannot be recovered and is dropped.
"""

from __future__ import annotations

import os
from pathlib import Path

from cmaml_ros.bags.mcap_io import (
    Bag,
    BagError,
    FileInfo,
    McapFile,
    McapScanner,
    metadata_dict,
    natural_key,
    open_bag,
    write_metadata,
)

CHUNK_BYTES = 1 << 20


def _scan(path: Path) -> McapScanner:
    sc = McapScanner(path)
    for _ in sc.messages():
        pass
    return sc


def _rewrite(src: Path, first: McapScanner) -> McapScanner:
    """Copy what `src` holds into a new, valid MCAP file that then replaces it."""
    tmp = src.with_name(src.name + ".repair")
    if tmp.exists():
        tmp.unlink()
    compression = next((c for c in ("zstd", "lz4") if c in first.report.compression), "")
    w = McapFile(tmp, compression)
    try:
        sids = {sid: w.add_schema(*first.schemas[sid]) for sid in sorted(first.schemas)}
        cids = {
            cid: w.add_channel(ch.topic, ch.encoding, sids.get(ch.schema_id, 0), ch.metadata)
            for cid, ch in sorted(first.channels.items())
        }
        sc = McapScanner(src)
        for ch, lt, pt, data in sc.messages():
            w.write(cids[ch.id], lt, data, pt, 0)
            if w.chunk_bytes >= CHUNK_BYTES:
                w.close_chunk()
        w.close()
    except BaseException:
        w.abort()
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, src)
    return sc


def repair_bag(path: str | Path) -> dict:
    """Repair the bag directory in place; returns what was found and recovered per file."""
    p = Path(path)
    try:
        bag = open_bag(p)
    except BagError:
        found = sorted(p.glob("*.mcap"), key=natural_key) if p.is_dir() else []
        if not found:
            raise
        bag = Bag(p, found, None)  # an unreadable metadata.yaml: rebuilt from the files
    if not bag.path.is_dir():
        raise BagError(f"{bag.path}: give the bag directory, not a file")
    files, topics, report, compressions = [], {}, [], set()
    changed = not bag.has_metadata
    for f in bag.files:
        sc = _scan(f)
        rep = sc.report
        entry = {
            "file": f.name,
            "messages": rep.messages,
            "chunks": rep.chunks,
            "lost_bytes": rep.lost_bytes,
            "problems": list(rep.problems),
            "rewritten": False,
        }
        if not (rep.complete and rep.footer_ok and not rep.problems):
            sc = _rewrite(f, sc)
            entry["rewritten"], changed = True, True
        report.append(entry)
        compressions |= sc.report.compression
        files.append(FileInfo(f.name, sc.report.start_time, sc.report.end_time, sc.report.messages))
        for cid, ch in sc.channels.items():
            t = topics.setdefault(
                (ch.topic, ch.msgtype),
                {
                    "name": ch.topic,
                    "type": ch.msgtype,
                    "offered_qos": ch.offered_qos,
                    "type_hash": ch.metadata.get("topic_type_hash", ""),
                    "count": 0,
                },
            )
            t["count"] += sc.report.counts.get(cid, 0)
    if changed:
        compression = next((c for c in ("zstd", "lz4") if c in compressions), "")
        write_metadata(bag.path, metadata_dict(files, list(topics.values()), compression))
    return {
        "path": str(bag.path),
        "repaired": changed,
        "messages": sum(f.count for f in files),
        "files": report,
    }


def format_repair(r: dict) -> str:
    if not r["repaired"]:
        return f"bag {r['path']} is valid ({r['messages']:,} messages); nothing to repair"
    lines = [f"repaired bag {r['path']}: {r['messages']:,} messages in {len(r['files'])} file(s)"]
    for e in r["files"]:
        if e["rewritten"]:
            lines.append(
                f"  {e['file']}: recovered {e['messages']:,} messages from {e['chunks']} complete "
                f"chunks; {e['lost_bytes']:,} bytes of unfinished tail dropped; rewritten with a "
                "summary and footer"
            )
        else:
            lines.append(f"  {e['file']}: valid, {e['messages']:,} messages, kept")
    lines.append("  wrote metadata.yaml")
    return "\n".join(lines)

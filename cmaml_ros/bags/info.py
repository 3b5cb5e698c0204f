"""`cmaml-ros bag info DIR`: what a rosbag2 / MCAP bag holds.

Read with `mcap_io` (record by record), so a bag whose recorder was killed (no metadata.yaml,
no MCAP footer) is still described from every complete chunk, with a `BagRecoveryWarning`
saying what was recovered and lost (`cmaml-ros bag repair DIR` rewrites it as a valid bag).
"""

from __future__ import annotations

from pathlib import Path

from cmaml_ros.bags.mcap_io import BagError, BagRecoveryWarning, iter_messages, open_bag

__all__ = ["BagError", "BagRecoveryWarning", "bag_info", "format_info"]


def bag_info(path: str | Path) -> dict:
    """Topics, types, counts, duration, size; episodes and tasks from the sims' `step` topics;
    `complete` (closed cleanly) and, for a recovered bag, what was recovered per file."""
    from cmaml_ros.bags.dataset import JOINT_STATE, parse_joint_state

    path = Path(path)
    bag = open_bag(path)
    reports: list = []
    episodes, tasks = set(), set()
    index = None
    start, end, n = 0, 0, 0
    for ch, _t, _pt, raw in iter_messages(
        bag.path, lambda ch: ch.topic.endswith("/step") and ch.msgtype == JOINT_STATE, reports
    ):  # a recovered file warns (BagRecoveryWarning) when it has been read
        msg = parse_joint_state(raw)
        if index is None or msg.name is not index[0]:
            names = msg.name
            ok = "episode" in names and "task" in names
            index = (names, names.index("episode"), names.index("task")) if ok else None
        if index is not None and len(msg.position) == len(index[0]):
            episodes.add((ch.topic, int(msg.position[index[1]])))
            tasks.add(int(msg.position[index[2]]))
    topics: dict[str, dict] = {}
    recovered = []
    for _bag, sc in reports:
        rep = sc.report
        if rep.messages:
            start = rep.start_time if not n else min(start, rep.start_time)
            end = max(end, rep.end_time)
        n += rep.messages
        for cid, count in rep.counts.items():
            ch = sc.channels.get(cid)
            name, typ = (ch.topic, ch.msgtype) if ch else (f"<channel {cid}>", "?")
            t = topics.setdefault(name, {"type": typ, "count": 0})
            t["count"] += count
        for ch in sc.channels.values():
            topics.setdefault(ch.topic, {"type": ch.msgtype, "count": 0})
        if not rep.complete or not rep.footer_ok or rep.problems:
            recovered.append(
                {
                    "file": rep.path.name,
                    "messages": rep.messages,
                    "chunks": rep.chunks,
                    "bytes": rep.good_bytes,
                    "lost_bytes": rep.lost_bytes,
                    "problems": list(rep.problems),
                }
            )
    files = [p for p in (path.iterdir() if path.is_dir() else [path]) if p.is_file()]
    return {
        "path": str(path),
        "messages": n,
        "duration_s": round((end - start) / 1e9, 3) if n else 0.0,
        "size_bytes": sum(f.stat().st_size for f in files),
        "files": len(bag.files),
        "topics": dict(sorted(topics.items())),
        "episodes": len(episodes),
        "tasks": sorted(tasks),
        "complete": bag.has_metadata and not recovered,
        "recovered": recovered,
    }


def format_info(info: dict) -> str:
    lines = [
        f"bag {info['path']}: {info['messages']:,} messages, {info['duration_s']:.1f} s, "
        f"{info['size_bytes'] / 1e6:.1f} MB, {info.get('files', 1)} file(s)",
        f"  episodes: {info['episodes']}, tasks: {info['tasks']}",
    ]
    for r in info.get("recovered", []):
        lines.append(
            f"  RECOVERED {r['file']}: {r['messages']:,} messages in {r['chunks']} chunks; "
            f"{r['lost_bytes']:,} bytes at the end lost (run `cmaml-ros bag repair`)"
        )
    width = max((len(t) for t in info["topics"]), default=10)
    for topic, t in info["topics"].items():
        lines.append(f"  {topic:{width}}  {t['count']:>8,}  {t['type']}")
    return "\n".join(lines)

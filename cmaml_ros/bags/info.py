"""`cmaml-ros bag info DIR`: what a rosbag2 / MCAP bag holds (read with rosbags)."""

from __future__ import annotations

from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore


class BagError(ValueError):
    """A path that is not a readable bag."""


def bag_info(path: str | Path) -> dict:
    """Topics, types, counts, duration, size; episodes and tasks from the sim's `step` topic."""
    path = Path(path)
    if not path.is_dir() or not (path / "metadata.yaml").is_file():
        raise BagError(f"{path} is not a rosbag2 directory (no metadata.yaml)")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as e:  # rosbags raises several unrelated types for foreign/corrupt files
        raise BagError(f"cannot open {path} as a bag: {type(e).__name__}: {e}") from None
    try:
        topics = {}
        for c in reader.connections:
            t = topics.setdefault(c.topic, {"type": c.msgtype, "count": 0})
            t["count"] += c.msgcount
        episodes, tasks = set(), set()
        steps = [
            c
            for c in reader.connections
            if c.topic.endswith("/step") and c.msgtype == "sensor_msgs/msg/JointState"
        ]
        for conn, _t, raw in reader.messages(connections=steps):
            msg = reader.deserialize(raw, conn.msgtype)
            names = list(msg.name)
            if "episode" in names and "task" in names:
                episodes.add((conn.topic, int(msg.position[names.index("episode")])))
                tasks.add(int(msg.position[names.index("task")]))
        duration_s = (reader.end_time - reader.start_time) / 1e9 if reader.message_count else 0.0
        return {
            "path": str(path),
            "messages": reader.message_count,
            "duration_s": round(duration_s, 3),
            "size_bytes": sum(f.stat().st_size for f in path.iterdir() if f.is_file()),
            "topics": dict(sorted(topics.items())),
            "episodes": len(episodes),
            "tasks": sorted(tasks),
        }
    finally:
        reader.close()


def format_info(info: dict) -> str:
    lines = [
        f"bag {info['path']}: {info['messages']:,} messages, {info['duration_s']:.1f} s, {info['size_bytes'] / 1e6:.1f} MB",
        f"  episodes: {info['episodes']}, tasks: {info['tasks']}",
    ]
    width = max((len(t) for t in info["topics"]), default=10)
    for topic, t in info["topics"].items():
        lines.append(f"  {topic:{width}}  {t['count']:>8,}  {t['type']}")
    return "\n".join(lines)

"""`cmaml-ros bag info DIR`: what a rosbag2 / MCAP bag holds.

Read with `mcap_io` (record by record), so a bag whose recorder was killed (no metadata.yaml,
no MCAP footer) is still described from every complete chunk, with a `BagRecoveryWarning`
saying what was recovered and lost (`cmaml-ros bag repair DIR` rewrites it as a valid bag).
"""

from __future__ import annotations

from pathlib import Path

from cmaml_ros.bags.mcap_io import BagError, BagRecoveryWarning, iter_messages, open_bag

__all__ = ["BagError", "BagRecoveryWarning", "bag_info", "episode_summary", "format_info"]

DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"


def estop_ends(path: Path) -> dict[tuple[str, int], bool]:
    """(namespace, episode) -> whether an e-stop or the command gate ended it, from the sims'
    `<ns>/episode` end events (the sim's own account: `estop` in its values)."""
    # rclpy and the ROS messages load only for --episodes (bag info itself reads no message)
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    ends: dict[tuple[str, int], bool] = {}

    def want(ch) -> bool:
        return ch.topic.rpartition("/")[2] == "episode" and ch.msgtype == DIAGNOSTIC_ARRAY

    for ch, _t, _pt, raw in iter_messages(path, want):
        try:
            msg = deserialize_message(bytes(raw), DiagnosticArray)
        except Exception:  # not ours to judge here: an unreadable event says nothing
            continue
        ns = ch.topic.rpartition("/")[0]
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name == "episode" and st.message == "end" and "episode" in values:
                try:
                    ends[(ns, int(values["episode"]))] = values.get("estop") == "True"
                except ValueError:
                    continue
    return ends


def episode_suites(path: str | Path) -> dict[tuple[str, int], str]:
    """(namespace, episode) -> the suite its sim named in the episode's start event, in one
    pass over the bag's `<ns>/episode` topics (a bag recorded before sims named their suite
    has none)."""
    # rclpy and the ROS messages load only here (bag info itself reads no message)
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    found: dict[tuple[str, int], str] = {}
    for ch, _t, _pt, raw in iter_messages(
        path, lambda ch: ch.topic.rpartition("/")[2] == "episode"
    ):
        try:
            msg = deserialize_message(bytes(raw), DiagnosticArray)
        except Exception:  # a torn or foreign message says nothing (as estop_ends skips it)
            continue
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.message == "start" and "suite" in values and values.get("episode", "").isdigit():
                found[(ch.topic.rpartition("/")[0], int(values["episode"]))] = values["suite"]
    return found


def episode_summary(path: str | Path) -> dict:
    """Per episode of every sim in the bag (`bags.dataset.iter_episodes`, partial episodes
    too): namespace, episode, task, steps (its transitions), return and cost (their sums),
    how it ended and whether every frame and command of it is in the bag. `end` is `gated`
    (terminated by an e-stop or the sim's command gate, as the sim's `<ns>/episode` end event
    says), `terminated` (terminated otherwise, or the bag has no end event to tell),
    `truncated` (the time limit) or `open` (not ended in the bag). `events`: whether the bag
    holds the sims' episode events (without them no episode can be told `gated`)."""
    # the dataset reader deserialises with rclpy: loaded only for --episodes
    from cmaml_ros.bags.dataset import iter_episodes

    path = Path(path)
    open_bag(path)  # a BagError for what is not a bag, before any episode is read
    ends = estop_ends(path)
    rows = []
    for e in iter_episodes([path], complete_only=False):
        if e.terminated[-1]:  # its last recorded transition ended it
            end = "gated" if ends.get((e.namespace, e.episode)) else "terminated"
        elif e.truncated[-1]:
            end = "truncated"
        else:
            end = "open"
        rows.append(
            {
                "namespace": e.namespace,
                "episode": e.episode,
                "task": e.task,
                "steps": len(e),
                "return": float(e.reward.sum()),
                "cost": float(e.cost.sum()),
                "end": end,
                "complete": bool(e.complete),
            }
        )
    totals = {
        k: sum(r["end"] == k for r in rows) for k in ("gated", "terminated", "truncated", "open")
    }
    return {"episodes": rows, "ends": totals, "events": bool(ends)}


def bag_info(path: str | Path, per_episode: bool = False) -> dict:
    """Topics, types, counts, duration, size; episodes and tasks from the sims' `step` topics;
    `complete` (closed cleanly) and, for a recovered bag, what was recovered per file; with
    `per_episode`, `episode_summary`'s per-episode rows too (a second pass over the bag)."""
    # rclpy loads only when this runs (the module imports without it)
    from cmaml_ros.bags.dataset import JOINT_STATE, parse_joint_state
    from cmaml_ros.msgs_py.convert import MessageError

    path = Path(path)
    bag = open_bag(path)
    reports: list = []
    episodes, tasks = set(), set()
    index = None
    start, end, n = 0, 0, 0
    # Frames missing from each sim's step stream: within an episode episode_step counts up
    # by one per frame, so a jump of k + 1 is k frames the recorder never got.
    last: dict[str, tuple[int, int]] = {}
    missing: dict[str, int] = {}
    bad_frames: dict[str, int] = {}  # step messages that do not parse (counted, skipped)
    for ch, _t, _pt, raw in iter_messages(
        bag.path, lambda ch: ch.topic.endswith("/step") and ch.msgtype == JOINT_STATE, reports
    ):  # a recovered file warns (BagRecoveryWarning) when it has been read
        try:
            msg = parse_joint_state(raw)
        except MessageError:
            bad_frames[ch.topic] = bad_frames.get(ch.topic, 0) + 1
            continue
        if index is None or msg.name is not index[0]:
            names = msg.name
            ok = all(k in names for k in ("episode", "task", "episode_step"))
            index = (
                (names, names.index("episode"), names.index("task"), names.index("episode_step"))
                if ok
                else None
            )
        if index is not None and len(msg.position) == len(index[0]):
            ep, step = int(msg.position[index[1]]), int(msg.position[index[3]])
            episodes.add((ch.topic, ep))
            tasks.add(int(msg.position[index[2]]))
            missing.setdefault(ch.topic, 0)
            prev = last.get(ch.topic)
            if prev is not None and ep == prev[0] and step > prev[1] + 1:
                missing[ch.topic] += step - prev[1] - 1
            elif prev is not None and ep > prev[0] and step > 0:
                missing[ch.topic] += step  # the new episode's first frames
            last[ch.topic] = (ep, step)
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
    for name, k in missing.items():
        topics[name]["missing_frames"] = k
    for name, k in bad_frames.items():
        topics[name]["unreadable"] = k
    custom = (bag.metadata or {}).get("custom_data") or {} if bag.has_metadata else {}
    for key, value in custom.items() if isinstance(custom, dict) else []:
        name = str(key).removeprefix("dds_lost:")
        if str(key).startswith("dds_lost:") and name in topics and str(value).isdigit():
            topics[name]["dds_lost"] = int(value)  # as the recorder's DDS reader reported
    files = [p for p in (path.iterdir() if path.is_dir() else [path]) if p.is_file()]
    summary = episode_summary(path) if per_episode else None
    return {
        **({"episode_summary": summary} if summary is not None else {}),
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
        extra = []
        if "missing_frames" in t:  # a sim's step stream: its gaps, counted from episode_step
            extra.append(f"{t['missing_frames']:,} frames missing")
        if t.get("unreadable"):
            extra.append(f"{t['unreadable']:,} unreadable")
        if t.get("dds_lost"):
            extra.append(f"{t['dds_lost']:,} lost (DDS)")
        tail = f"  ({', '.join(extra)})" if extra else ""
        lines.append(f"  {topic:{width}}  {t['count']:>8,}  {t['type']}{tail}")
    summary = info.get("episode_summary")
    if summary is not None:
        lines += format_episodes(summary)
    return "\n".join(lines)


def format_episodes(summary: dict) -> list[str]:
    """`bag info --episodes`: a row per episode, then the ends counted."""
    rows = summary["episodes"]
    ends = summary["ends"]
    lines = [
        f"  per episode ({len(rows)}; ended: "
        + ", ".join(f"{k} {v}" for k, v in ends.items())
        + "; return and cost: sums over the episode's recorded transitions)",
    ]
    if not summary["events"] and ends["terminated"]:
        lines.append(
            "  (no episode events in the bag: a terminated episode may have been gated; "
            "record the sims' `episode` topic to tell)"
        )
    head = ("namespace", "episode", "task", "steps", "return", "cost", "end")
    table = [
        (
            r["namespace"] or "/",
            str(r["episode"]),
            str(r["task"]),
            f"{r['steps']:,}",
            f"{r['return']:.3f}",
            f"{r['cost']:.1f}",
            r["end"] + ("" if r["complete"] else " (partial)"),
        )
        for r in rows
    ]
    widths = [max(len(h), *(len(t[i]) for t in table)) for i, h in enumerate(head)]
    for row in (head, *table):
        lines.append("    " + "  ".join(f"{c:>{w}}" for c, w in zip(row, widths, strict=True)))
    return lines

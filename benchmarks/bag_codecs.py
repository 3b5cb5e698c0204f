"""A recorded bag written again with each MCAP chunk codec: its size and write time per codec.

What the recorder's default compression buys on a real recording (the 16-minute demo bag of
every topic was 963 MB uncompressed): every message of BAG (raw bytes, log times, topics)
is written with no compression, lz4 and zstd, in rounds with the codecs interleaved, and the
sizes and median write times are printed as JSON, each against no compression. The chunking
is the recorder's (`mcap_io.BagWriter` defaults: 1 MiB chunks).

    python benchmarks/bag_codecs.py BAG [--rounds 3] [--out FILE] [--label TEXT]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from cmaml_ros.bags.mcap_io import BagWriter, iter_messages

CODECS = {"none": "", "lz4": "lz4", "zstd": "zstd"}


def rewrite(rows: list, out: Path, codec: str) -> tuple[float, int]:
    t0 = time.perf_counter()
    w = BagWriter(out, compression=codec)
    ids: dict[str, int] = {}
    for channel, log_time, _publish, raw in rows:
        if channel.topic not in ids:
            ids[channel.topic] = w.add_topic(channel.topic, channel.msgtype, [])
        w.write(ids[channel.topic], log_time, raw)
    w.close()
    return time.perf_counter() - t0, sum(f.stat().st_size for f in out.iterdir())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="a bag directory (rosbag2 layout, MCAP files)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--label", default="", help="what the bag is (kept in the JSON)")
    args = ap.parse_args(argv)
    rows = list(iter_messages(args.bag))
    if not rows:
        print(f"{args.bag}: no messages", file=sys.stderr)
        return 2
    times: dict[str, list[float]] = {c: [] for c in CODECS}
    sizes: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="bag_codecs_") as d:
        for r in range(max(1, args.rounds)):
            for name, codec in CODECS.items():
                s, sizes[name] = rewrite(rows, Path(d) / f"{name}{r}", codec)
                times[name].append(s)
    med = {c: statistics.median(t) for c, t in times.items()}
    result = {
        "benchmark": "bag_codecs",
        "bag": args.label or str(args.bag),
        "messages": len(rows),
        "topics": len({c.topic for c, *_ in rows}),
        "rounds": max(1, args.rounds),
        "bytes": sizes,
        "write_s_median": {c: round(v, 4) for c, v in med.items()},
        "size_ratio": {c: round(sizes[c] / sizes["none"], 3) for c in CODECS},
        "write_time_ratio": {c: round(med[c] / med["none"], 3) for c in CODECS},
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

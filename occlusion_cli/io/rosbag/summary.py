"""What a ROS bag holds, checked: the record behind ``occlude info`` for ``.bag`` files and
rosbag2 recordings (the same fields as :func:`~occlusion_cli.io.mcap.summarize_mcap`).

Every message is read once (chunks decompressed within the reader's limits), none decoded
except the first of each point-cloud topic, so the counts and time span are what the bag
really holds; damage (a corrupt chunk, a damaged database, a message the index points at
wrongly) and counts that disagree with the index or ``metadata.yaml`` are listed under
``problems``. ``cloud_sources`` lists the point-cloud topics and the depth image topics with
the colour, CameraInfo and field topics that pair with them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from occlusion_cli.io.mcap.summary import describe_cloud_message
from occlusion_cli.io.messages import CLOUD_TYPES, Problem, normalize_type
from occlusion_cli.io.recording import ROSBAG1, cloud_sources, open_container


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.iterdir() if p.is_file())
    return path.stat().st_size


def summarize_bag(path: str | os.PathLike[str], kind: str) -> dict[str, Any]:
    """The ``info`` record of a ROS 1 bag (``kind`` "rosbag1") or rosbag2 recording
    ("rosbag2"); BagError only when it cannot be opened at all."""
    source: Any = open_container(path, kind)
    try:
        problems: list[str] = []
        channels = source.channels() or {}
        schemas = source.schemas()
        topics: dict[int, dict[str, Any]] = {}
        for cid, ch in sorted(channels.items()):
            sc = schemas.get(ch.schema_id)
            topics[cid] = {"topic": ch.topic, "type": sc.name if sc else "", "message_encoding": ch.message_encoding,
                           "messages": 0}
        start = end = None
        total = 0
        described: set[int] = set()

        def note(problem: Problem) -> None:
            problems.append(problem.describe())

        for raw in source.iter_messages(lambda c, sc: True, None, None, note):
            ch = raw.channel
            entry = topics.setdefault(ch.id, {"topic": ch.topic, "type": raw.schema.name if raw.schema else "",
                                              "message_encoding": ch.message_encoding, "messages": 0})
            entry["messages"] += 1
            total += 1
            start = raw.log_time_ns if start is None else min(start, raw.log_time_ns)
            end = raw.log_time_ns if end is None else max(end, raw.log_time_ns)
            if ch.id not in described and normalize_type(entry["type"]) in CLOUD_TYPES:
                described.add(ch.id)
                entry.update(describe_cloud_message(raw))
                if str(entry.get("problem", "")).startswith("message #"):
                    problems.append(f"{ch.topic} {entry['problem']}")
        problems += _count_problems(source, kind, topics)
        record: dict[str, Any] = {
            "path": os.fspath(path),
            "format": kind,
            "bytes": _size(Path(path)),
            "messages": total,
            "start_ns": start,
            "end_ns": end,
            "duration_s": None if start is None or end is None else (end - start) / 1e9,
            "topics": sorted(topics.values(), key=lambda t: (t["topic"], t["type"])),
            "point_cloud_topics": sorted({t["topic"] for t in topics.values() if normalize_type(t["type"]) in CLOUD_TYPES}),
            "cloud_sources": cloud_sources(source),
        }
        if kind != ROSBAG1:
            record["storage"] = getattr(source, "storage", None)
            record["files"] = [p.name for p in getattr(source, "files", [])]
        if problems:
            record["problems"] = problems
        return record
    finally:
        source.close()


def _count_problems(source: Any, kind: str, topics: dict[int, dict[str, Any]]) -> list[str]:
    """Where the bag's own counts (ROS 1 index, rosbag2 metadata.yaml) disagree with the data."""
    out = []
    if kind == ROSBAG1:
        for cid, entry in topics.items():
            claimed = source.message_count(cid)
            if claimed != entry["messages"]:
                out.append(f"the index lists {claimed} messages on {entry['topic']}, {entry['messages']} could be read")
        return out
    listed = (getattr(source, "metadata", None) or {}).get("topics_with_message_count") or []
    for item in listed:
        try:
            name, claimed = item["topic_metadata"]["name"], int(item["message_count"])
        except (KeyError, TypeError, ValueError):
            continue
        found = sum(e["messages"] for e in topics.values() if e["topic"] == name)
        if claimed != found:
            out.append(f"metadata.yaml lists {claimed} messages on {name}, the storage holds {found}")
    return out


__all__ = ["summarize_bag"]

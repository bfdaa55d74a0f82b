"""What an MCAP recording holds, checked: the record behind ``occlude info``.

:func:`summarize_mcap` reads the whole data section once (every chunk decompressed within the
container's limits and CRC-checked, no message decoded except the first of each point-cloud
topic), so counts and time span are what the file really holds, and every kind of damage is
listed under ``problems``: a corrupt chunk, a truncated tail, a summary whose CRC does not
match, statistics that disagree with the data, Schema / Channel records that contradict the
summary. Cost: one read of the file (about a second per GB here).
"""

from __future__ import annotations

import os
import struct
from typing import IO, Any

import numpy as np

from occlusion_cli.errors import OccludeError
from occlusion_cli.io import decoders
from occlusion_cli.io.mcap.container import McapContainer
from occlusion_cli.io.messages import CLOUD_TYPES, Problem, RawMessage, normalize_type
from occlusion_cli.io.pointcloud2 import ROS_DATATYPES

_ROS_TYPE_NAMES = {datatype: np.dtype(code).name for datatype, code in ROS_DATATYPES.items()}


def summarize_mcap(source: str | os.PathLike[str] | IO[bytes], *, inspect_clouds: bool = True) -> dict[str, Any]:
    """What an MCAP file holds: profile, time span, per topic the type, encoding and message
    count, for point-cloud topics the fields (name, datatype, count) and sizes (width x
    height, point_step) of their first message, and ``problems`` (present only when the file
    is damaged; see the module doc).

    Times are integer ns; ``duration_s`` is float seconds. Raises MCAPError only when the
    file cannot be opened as MCAP at all.
    """
    container = McapContainer(source)
    try:
        s = container.summary
        problems: list[str] = []
        if container.summary_problem:
            problems.append(f"{container.summary_problem}; the counts come from the data section")
        topics: dict[int, dict[str, Any]] = {}
        if s is not None:
            for cid, ch in sorted(s.channels.items()):
                sc = s.schemas.get(ch.schema_id)
                topics[cid] = _entry(ch.topic, sc.name if sc else "", ch.message_encoding)
        start = end = None
        total = 0
        described: set[int] = set()

        def note(problem: Problem) -> None:
            problems.append(problem.describe())

        for raw in container.iter_messages(lambda c, sc: True, None, None, note):
            ch = raw.channel
            entry = topics.get(ch.id)
            if entry is None:
                entry = topics[ch.id] = _entry(ch.topic, raw.schema.name if raw.schema else "", ch.message_encoding)
            entry["messages"] += 1
            total += 1
            start = raw.log_time_ns if start is None else min(start, raw.log_time_ns)
            end = raw.log_time_ns if end is None else max(end, raw.log_time_ns)
            if inspect_clouds and ch.id not in described and normalize_type(entry["type"]) in CLOUD_TYPES:
                described.add(ch.id)
                entry.update(describe_cloud_message(raw))
                if str(entry.get("problem", "")).startswith("message #"):
                    problems.append(f"{ch.topic} {entry['problem']}")
        if s is not None and s.statistics is not None and not container.summary_problem:
            problems += _statistics_problems(s.statistics, topics, total)
        clouds = [cid for cid, v in topics.items() if normalize_type(v["type"]) in CLOUD_TYPES]
        out: dict[str, Any] = {
            "path": container.name,
            "format": "mcap",
            "profile": container.profile,
            "bytes": container.size,
            "indexed": s is not None and bool(s.chunks),
            "messages": total,
            "start_ns": start,
            "end_ns": end,
            "duration_s": None if start is None or end is None else (end - start) / 1e9,
            "topics": sorted(topics.values(), key=lambda t: (t["topic"], t["type"])),
            "point_cloud_topics": sorted({topics[c]["topic"] for c in clouds}),
        }
        if problems:
            out["problems"] = problems
        return out
    finally:
        container.close()


def _entry(topic: str, type_name: str, encoding: str) -> dict[str, Any]:
    return {"topic": topic, "type": type_name, "message_encoding": encoding, "messages": 0}


def _statistics_problems(st: Any, topics: dict[int, dict[str, Any]], total: int) -> list[str]:
    """Where the summary's statistics disagree with the messages the data section holds."""
    out = []
    if st.message_count != total:
        out.append(f"the summary's statistics count {st.message_count} messages, the data section holds {total}")
    for cid, claimed in sorted(st.channel_message_counts.items()):
        entry = topics.get(cid)
        found = 0 if entry is None else entry["messages"]
        if claimed != found:
            name = entry["topic"] if entry else f"channel {cid}"
            out.append(f"the summary's statistics count {claimed} messages on {name}, the data section holds {found}")
    return out


def describe_cloud_message(raw: RawMessage) -> dict[str, Any]:
    """Fields and sizes of one cloud message (a PointCloud2 without decoding its points)."""
    try:
        parse = decoders.cloud_layout_parser(raw.channel, raw.schema)
        if parse is not None:
            m = parse(raw.data)
            return {
                "frame_id": m.frame_id,
                "width": m.width,
                "height": m.height,
                "organized": m.height > 1,
                "point_step": m.point_step,
                "points": m.width * m.height,
                "fields": [
                    {"name": f.name, "offset": f.offset,
                     "datatype": _ROS_TYPE_NAMES.get(f.datatype, str(f.datatype)), "count": f.count}
                    for f in m.fields
                ],
            }
        dec = decoders.cloud_decoder(raw.channel, raw.schema)
        if isinstance(dec, str):
            return {"problem": dec}
        cloud = dec(raw.data)
        return {
            "frame_id": cloud.frame_id,
            "width": len(cloud),
            "height": 1,
            "organized": False,
            "points": len(cloud),
            "fields": [{"name": n} for n in cloud.field_names()],
        }
    except (OccludeError, ValueError, struct.error) as exc:
        return {"problem": f"message #{raw.index}: {exc}"}

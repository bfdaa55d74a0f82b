"""MCAP recordings: the container, the cloud reader, ``info`` summaries and the results writer.

- :mod:`.records`: opcodes and bounds-checked record parsers;
- :mod:`.container`: :class:`McapContainer` (paths or ``IO[bytes]``; summary with its CRC;
  chunks decompressed within limits, CRC-checked and merged in log-time order);
- :mod:`.reader`: :class:`MCAPReader`, the :class:`~occlusion_cli.io.cloud_reader.CloudReader`
  over a container (clouds, poses, commands);
- :mod:`.summary`: :func:`summarize_mcap` (``occlude info``: a full integrity check);
- :mod:`.writer`: ``ResultMCAPWriter`` (segment / classify results for Foxglove; imported from
  its module, it is not loaded here).

Message decoders live in :mod:`occlusion_cli.io.decoders` (shared with other formats);
transforms in :mod:`occlusion_cli.io.transforms`.
"""

from __future__ import annotations

from occlusion_cli.io.cloud_reader import CloudMessage, CommandTrack, SeveralCloudTopicsError
from occlusion_cli.io.mcap.container import MAX_CHUNK_BYTES, MAX_CHUNK_RATIO, McapContainer
from occlusion_cli.io.mcap.reader import MCAPReader, read_mcap_clouds
from occlusion_cli.io.mcap.records import MAGIC
from occlusion_cli.io.mcap.summary import summarize_mcap
from occlusion_cli.io.messages import CLOUD_TYPES, RawMessage, SkippedMessage, normalize_type

__all__ = [
    "CLOUD_TYPES",
    "MAGIC",
    "MAX_CHUNK_BYTES",
    "MAX_CHUNK_RATIO",
    "CloudMessage",
    "CommandTrack",
    "MCAPReader",
    "McapContainer",
    "RawMessage",
    "SeveralCloudTopicsError",
    "SkippedMessage",
    "normalize_type",
    "read_mcap_clouds",
    "summarize_mcap",
]

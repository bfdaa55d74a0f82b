"""rosbag2 recordings as a :class:`~occlusion_cli.io.messages.MessageSource`: a folder with a
``metadata.yaml`` and its storage files (``.db3`` SQLite or ``.mcap``), or a lone ``.db3``.

- **MCAP storage** (without rosbag2's own file or message compression): each ``.mcap`` of the
  folder is read by occlude's MCAP container (:class:`~occlusion_cli.io.mcap.McapContainer`:
  CRCs, bounded chunk decompression, log-time order, reading up to the damage of a file cut
  short), one file after the other in the order ``metadata.yaml`` lists them (rosbag2 splits a
  recording by size or duration, so each file follows the one before in time).
- **SQLite storage** (and MCAP storage with rosbag2 compression): the ``rosbags`` library
  (:class:`rosbags.rosbag2.Reader`) opens the files; rows are read in timestamp order, one at a
  time. Per-message zstd compression is undone here within :data:`MAX_MESSAGE_BYTES`; whole-file
  compression is undone by rosbags into a temporary folder.

Channels are the bag's topics (one type each, as rosbag2 records them), ``cdr``-encoded; a
topic's messages are numbered from 0 in time order from the start of the bag, across files,
whatever window is read. A SQLite bag written before ROS 2 Iron stores no message definitions:
the definitions of the standard types then come from the ``rosbags`` type store (the
point-cloud and camera messages are parsed without them).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from occlusion_cli.errors import BagError, OccludeError
from occlusion_cli.io.messages import (
    Channel,
    ChannelFilter,
    Problem,
    ProblemHandler,
    RawMessage,
    Schema,
)

METADATA_FILE = "metadata.yaml"
#: A compressed message may not expand beyond this (nor 1000x its size plus 1 MiB).
MAX_MESSAGE_BYTES = 512 * 2**20


def is_rosbag2_folder(path: str | os.PathLike[str]) -> bool:
    return os.path.isfile(os.path.join(path, METADATA_FILE))


def read_metadata(folder: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` table of ``folder/metadata.yaml``; BagError when it
    is unreadable or lacks the keys occlude needs."""
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    path = folder / METADATA_FILE
    try:
        doc = YAML(typ="safe").load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(path, f"cannot read: {exc}") from None
    except YAMLError as exc:
        raise BagError(path, f"not valid YAML: {str(exc).splitlines()[0]}") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(path, "no rosbag2_bagfile_information table (not a rosbag2 metadata file)")
    files = info.get("relative_file_paths")
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files) or not files:
        raise BagError(path, "relative_file_paths is missing or not a list of file names")
    if not isinstance(info.get("storage_identifier"), str):
        raise BagError(path, "storage_identifier is missing")
    return info


def _msgdef_of(msgtype: str, fmt: Any, data: str) -> tuple[str, bytes]:
    """(schema encoding, definition) of a connection, from the bag or else the type store."""
    from rosbags.interfaces import MessageDefinitionFormat

    if fmt == MessageDefinitionFormat.MSG and data:
        return "ros2msg", data.encode("utf-8")
    if fmt == MessageDefinitionFormat.IDL and data:
        return "ros2idl", data.encode("utf-8")
    from rosbags.typesys import Stores, get_typestore

    try:
        text, _ = get_typestore(Stores.LATEST).generate_msgdef(msgtype, ros_version=2)
    except Exception:  # a custom type the store does not know: left without a definition
        return "ros2msg", b""
    return "ros2msg", text.encode("utf-8")


class Rosbag2Container:
    """An open rosbag2 recording (see the module doc); :class:`BagError` naming the folder or
    the file when it cannot be opened."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.name = os.fspath(path)
        if self.path.is_dir():
            if not is_rosbag2_folder(self.path):
                raise BagError(self.name, f"a rosbag2 folder needs {METADATA_FILE}")
            self.metadata = read_metadata(self.path)
            self.storage = str(self.metadata["storage_identifier"])
            compression = str(self.metadata.get("compression_mode") or "").lower()
            self.compression = "" if compression in ("", "none") else compression
            self.files = [self.path / Path(f).name for f in self.metadata["relative_file_paths"]]
            missing = [f.name for f in self.files if not f.is_file()]
            if missing:
                raise BagError(self.name, f"storage file(s) listed in {METADATA_FILE} are missing: {', '.join(missing)}")
        elif self.path.suffix.lower() == ".db3":
            self.metadata, self.storage, self.compression, self.files = {}, "sqlite3", "", [self.path]
        else:
            raise BagError(self.name, "not a rosbag2 folder (with metadata.yaml) nor a .db3 file")
        self._impl: _McapFiles | _RosbagsFiles
        if self.storage == "mcap" and not self.compression:
            self._impl = _McapFiles(self.name, self.files)
        elif self.storage in ("sqlite3", "mcap"):
            self._impl = _RosbagsFiles(self.name, self.path, self.files, self.compression)
        else:
            raise BagError(self.name, f"storage {self.storage!r} is not supported (sqlite3 and mcap are)")

    def close(self) -> None:
        self._impl.close()

    def __enter__(self) -> Rosbag2Container:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def channels(self) -> dict[int, Channel] | None:
        return self._impl.channels()

    def schemas(self) -> dict[int, Schema]:
        return self._impl.schemas()

    @property
    def start_time_ns(self) -> int | None:
        return self._impl.start_time_ns

    def iter_messages(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None,
                      on_bad: ProblemHandler, *, whole_later: ChannelFilter | None = None) -> Iterator[RawMessage]:
        return self._impl.iter_messages(wanted, start_ns, end_ns, on_bad, whole_later=whole_later)


# --------------------------------------------------------------------------------------------
# MCAP storage: occlude's container, file after file
# --------------------------------------------------------------------------------------------


class _McapFiles:
    def __init__(self, name: str, files: list[Path]) -> None:
        from occlusion_cli.io.mcap.container import McapContainer

        self.name, self.files = name, files
        self._ids: dict[tuple[str, str, str], int] = {}
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._counts: list[dict[int, int] | None] = []  # per file: unified channel -> messages
        self._complete = True
        self._start: int | None = None
        for file in files:
            with McapContainer(file) as c:  # raises MCAPError naming the file
                s = c.summary
                if s is None:
                    self._complete = False
                    self._counts.append(None)
                    continue
                counts: dict[int, int] | None = {}
                st = s.statistics
                for cid, ch in s.channels.items():
                    uid = self._unify(ch, s.schemas.get(ch.schema_id))
                    if st is not None and st.channel_message_counts:
                        assert counts is not None
                        counts[uid] = counts.get(uid, 0) + st.channel_message_counts.get(cid, 0)
                    else:
                        counts = None
                self._counts.append(counts)
                if c.start_time_ns is not None:
                    self._start = c.start_time_ns if self._start is None else min(self._start, c.start_time_ns)

    def _unify(self, ch: Channel, schema: Schema | None) -> int:
        key = (ch.topic, schema.name if schema else "", ch.message_encoding)
        uid = self._ids.get(key)
        if uid is None:
            uid = self._ids[key] = len(self._ids) + 1
            self._channels[uid] = Channel(uid, uid if schema else 0, ch.topic, ch.message_encoding, ch.metadata)
            if schema is not None:
                self._schemas[uid] = Schema(uid, schema.name, schema.encoding, schema.data)
        return uid

    def close(self) -> None:
        pass  # each file is open only while it is read

    def channels(self) -> dict[int, Channel] | None:
        return dict(self._channels) if self._complete else None

    def schemas(self) -> dict[int, Schema]:
        return dict(self._schemas)

    @property
    def start_time_ns(self) -> int | None:
        return self._start if self._complete else None

    def iter_messages(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None,
                      on_bad: ProblemHandler, *, whole_later: ChannelFilter | None = None) -> Iterator[RawMessage]:
        from occlusion_cli.io.mcap.container import McapContainer

        offsets: dict[int, int] = {}  # unified channel -> messages in the files before
        for i, file in enumerate(self.files):
            many = len(self.files) > 1
            base = dict(offsets)

            def local_bad(problem: Problem, file: Path = file, base: dict[int, int] = base, many: bool = many) -> None:
                uids = [u for (t, _, _), u in self._ids.items() if t == problem.topic]
                index = None if problem.index is None else problem.index + (base.get(uids[0], 0) if uids else 0)
                on_bad(Problem(problem.topic, index, f"{file.name}: {problem.reason}" if many else problem.reason))

            seen: dict[int, int] = {}
            with McapContainer(file) as c:
                later = None if whole_later is None else (
                    lambda ch, sc: whole_later(self._channels[self._unify(ch, sc)], sc))
                for raw in c.iter_messages(lambda ch, sc: wanted(self._channels[self._unify(ch, sc)], sc),
                                           start_ns, end_ns, local_bad, whole_later=later):
                    uid = self._unify(raw.channel, raw.schema)
                    seen[uid] = max(seen.get(uid, 0), raw.index + 1)
                    yield RawMessage(self._channels[uid], self._schemas.get(uid), base.get(uid, 0) + raw.index,
                                     raw.log_time_ns, raw.publish_time_ns, raw.data)
            counts = self._counts[i]
            if counts is None:  # no statistics: what was read is all that is known
                counts = seen
            for uid, n in counts.items():
                offsets[uid] = offsets.get(uid, 0) + n


# --------------------------------------------------------------------------------------------
# SQLite storage (and compressed MCAP storage): the rosbags reader
# --------------------------------------------------------------------------------------------


def _problem_text(exc: BaseException) -> str:
    text = str(exc.args[0]) if exc.args and isinstance(exc.args[0], str) else str(exc)
    text = text or type(exc).__name__
    if text.startswith("Cannot open database ") and ": " in text:  # rosbags repeats the path
        text = text.split(": ", 1)[1]
    if "malformed" in text or "not a database" in text:
        return f"corrupt or truncated SQLite database ({text})"
    return text


def _bag_problem(file: Path, exc: BaseException) -> str:
    return f"{file.name}: {_problem_text(exc)}"


class _RosbagsFiles:
    def __init__(self, name: str, path: Path, files: list[Path], compression: str) -> None:
        from rosbags.rosbag2 import Reader

        self.name, self.files, self.compression = name, files, compression
        try:
            reader = Reader(path)
            reader.open()
        except OccludeError:
            raise
        except Exception as exc:  # rosbags' ReaderError, apsw's errors, and plain damage
            where = files[0] if len(files) == 1 else path
            raise BagError(where, f"cannot open the rosbag2 recording: {_problem_text(exc)}") from None
        self._reader: Any = reader
        self._storages: list[Any] = list(getattr(reader.storage, "storages", [reader.storage]))
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._by_key: dict[tuple[str, str], int] = {}
        for conn in reader.connections:
            encoding, data = _msgdef_of(conn.msgtype, conn.msgdef.format, conn.msgdef.data)
            self._schemas[conn.id] = Schema(conn.id, conn.msgtype, encoding, data)
            self._channels[conn.id] = Channel(conn.id, conn.id, conn.topic, "cdr")
            self._by_key[(conn.topic, conn.msgtype)] = conn.id
        self._start = reader.start_time if reader.message_count else None

    def close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            try:
                reader.close()
            except Exception:
                pass

    def channels(self) -> dict[int, Channel]:
        return dict(self._channels)

    def schemas(self) -> dict[int, Schema]:
        return dict(self._schemas)

    @property
    def start_time_ns(self) -> int | None:
        return self._start

    def _counts_before(self, storage: Any, start_ns: int | None) -> dict[int, int] | None:
        """Messages per storage connection id before ``start_ns`` (None: unknown)."""
        if start_ns is None:
            return {}
        db = getattr(storage, "dbconn", None)
        if db is None:
            return None
        rows = db.execute("SELECT topic_id, COUNT(*) FROM messages WHERE timestamp < ? GROUP BY topic_id", (start_ns,))
        return {int(t): int(n) for t, n in rows}

    def iter_messages(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None,
                      on_bad: ProblemHandler, *, whole_later: ChannelFilter | None = None) -> Iterator[RawMessage]:
        offsets: dict[int, int] = {}
        for file, storage in zip(self.files, self._storages, strict=False):
            local = {}
            for sc in storage.connections:
                cid = self._by_key.get((sc.topic, sc.msgtype))
                if cid is not None:
                    local[sc.id] = cid
            chosen = [sc for sc in storage.connections if sc.id in local
                      and wanted(self._channels[local[sc.id]], self._schemas[local[sc.id]])]
            counters: dict[int, int] = {}
            try:
                before = self._counts_before(storage, start_ns) if chosen else {}
                read_from = start_ns if before is not None else None
                for sid, n in (before or {}).items():
                    if sid in local:
                        counters[local[sid]] = n
                if chosen:
                    for sconn, stamp, data in storage.messages(chosen, read_from, end_ns):
                        cid = local[sconn.id]
                        k = counters.get(cid, 0)
                        counters[cid] = k + 1
                        if start_ns is not None and stamp < start_ns:
                            continue
                        ch = self._channels[cid]
                        if self.compression == "message":
                            try:
                                data = _zstd_message(data)
                            except ValueError as exc:
                                on_bad(Problem(ch.topic, offsets.get(cid, 0) + k, f"{file.name}: {exc}"))
                                continue
                        yield RawMessage(ch, self._schemas[cid], offsets.get(cid, 0) + k, int(stamp), int(stamp),
                                         memoryview(data))
            except OccludeError:
                raise
            except Exception as exc:  # apsw / rosbags errors on a damaged file
                on_bad(Problem("", None, f"{_bag_problem(file, exc)}; the rest of this file is not read"))
            for sc in storage.connections:
                cid = local.get(sc.id)
                if cid is not None:
                    offsets[cid] = offsets.get(cid, 0) + int(sc.msgcount)


def _zstd_message(data: bytes) -> bytes:
    import zstandard

    limit = min(MAX_MESSAGE_BYTES, 1000 * len(data) + (1 << 20))
    try:
        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=limit)
    except zstandard.ZstdError as exc:
        raise ValueError(f"zstd decompression of the message failed (or it expands beyond {limit} bytes): {exc}") from None
    return out


__all__ = ["MAX_MESSAGE_BYTES", "METADATA_FILE", "Rosbag2Container", "is_rosbag2_folder", "read_metadata"]

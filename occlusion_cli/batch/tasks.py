"""The per-recording job of a batch: read its frames, process them, write its tables atomically.

:func:`run_recording` is what every backend runs, in a worker process or a Dask worker. It
never raises for a bad recording: it returns a :class:`RecordingResult` with status
``"failed"`` and the error, so that one bad recording never stops the others.

The processing is pluggable: ``RecordingJob.processor`` names a function
``"module:function"`` with the signature of :data:`Processor`. It gets the recording's frames
and a :class:`ProcessorContext`, and returns the recording's tables; it may also write extra
files (an annotated MCAP) into ``context.work_dir``. Two processors ship here:

- :func:`classify_chain` (the default): segment -> describe -> classify every frame, then
  fuse segments across frames into objects (:mod:`occlusion_cli.batch.chain`).
- :func:`frame_summary`: one row of point counts per frame and nothing else (the batch
  machinery without the algorithms: for I/O throughput and for testing the machinery).

Outputs of a recording go to ``OUT/recordings/.<slug>.tmp-<token>/`` and that folder is renamed
to ``OUT/recordings/<slug>/`` only when every file in it is complete, so a kill at any moment
leaves either the complete folder or a temporary one that the next run removes.

Frames are read on a second thread while the previous ones are processed
(:class:`~occlusion_cli.io.readahead.ReadAhead`) when the reader has a CPU of its own (for a
pool worker: one that no worker of the pool is pinned to); ``RecordingJob.read_ahead`` sets
how many frames ahead (0: read in the processing thread). It changes no output, so it is not
part of the configuration hash.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import importlib
import json
import os
import shutil
import socket
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from occlusion_cli.batch.catalog import (
    PCD_FILE,
    PCD_FOLDER,
    RECORDING_KINDS,
    RECORDINGS_DIR,
    Recording,
)
from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import OccludeError
from occlusion_cli.io.atomic import atomic_write, atomic_write_text
from occlusion_cli.io.readahead import ReadAhead, default_depth

# Bumped when the tables a recording produces change shape or meaning; part of the config hash.
OUTPUT_FORMAT_VERSION = 2  # 2: objects are tracks (occlusion_cli.track), segments carry their track
MANIFEST_NAME = "recording.json"
DEFAULT_PROCESSOR = "occlusion_cli.batch.tasks:classify_chain"
FRAME_SUMMARY_PROCESSOR = "occlusion_cli.batch.tasks:frame_summary"
TMP_MARK = ".tmp-"
OLD_MARK = ".old-"

# Set by a backend's worker set-up: called with (slug, frames done so far) while a recording
# runs, so that the parent can show frame progress before the recording finishes.
_frame_reporter: Callable[[str, int], None] | None = None
_REPORT_INTERVAL_S = 0.25


# The temporary output folder of the job running in this process, so that a signal handler
# can remove it before the process exits (see backends._exit_on_signal).
_work_dir: Path | None = None


def remove_work_dir() -> None:
    """Remove the running job's temporary output folder, if any (for signal handlers)."""
    work_dir = _work_dir
    if work_dir is not None:
        shutil.rmtree(work_dir, ignore_errors=True)


# The CPUs this worker's frames are read ahead on (a pool worker: those no worker of its pool
# is pinned to); None: wherever the reader thread may run (see io/readahead.py).
_reader_cpus: tuple[int, ...] | None = None


def set_reader_cpus(cpus: Iterable[int] | None) -> None:
    """Set the CPUs the frames of this process's jobs are read ahead on (None: not pinned)."""
    global _reader_cpus
    _reader_cpus = None if cpus is None else tuple(cpus)


def reader_cpus() -> list[int] | None:
    """The CPUs set by :func:`set_reader_cpus` (None: not pinned)."""
    return None if _reader_cpus is None else list(_reader_cpus)


def set_frame_reporter(reporter: Callable[[str, int], None] | None) -> None:
    """Install the function that forwards frame progress from this worker to the parent."""
    global _frame_reporter
    _frame_reporter = reporter


@dataclasses.dataclass(frozen=True)
class RecordingJob:
    """Everything a worker needs to process one recording; plain data, picklable.

    - ``out_dir``: the batch's output folder (absolute; shared by all workers).
    - ``options``: JSON-able processor options (segmentation and descriptor parameters, model
      path, whether to write an annotated MCAP, ...).
    - ``processor``: ``"module:function"`` of a :data:`Processor`.
    - ``read_ahead``: frames read ahead on a second thread (0: none; None:
      :func:`~occlusion_cli.io.readahead.default_depth`, decided in the worker: read ahead
      where the reader has a CPU of its own).
    """

    recording: Recording
    input_hash: str
    input_bytes: int
    config_hash: str
    out_dir: str
    options: Mapping[str, Any]
    processor: str = DEFAULT_PROCESSOR
    run_id: str = ""
    read_ahead: int | None = None

    @property
    def slug(self) -> str:
        return self.recording.slug

    @property
    def final_dir(self) -> Path:
        return Path(self.out_dir) / RECORDINGS_DIR / self.slug


@dataclasses.dataclass
class RecordingResult:
    """What a job reports back to the parent (which turns it into a catalog row).

    Times: ``started_at``/``finished_at`` UTC; ``seconds_*`` wall-clock seconds spent reading
    frames (with read-ahead: waiting for them), processing them, and writing the outputs.
    """

    input_path: str
    slug: str
    status: str  # "ok" | "failed"
    frames: int = 0
    segments: int = 0
    objects: int = 0
    error_type: str | None = None
    error: str | None = None
    started_at: _dt.datetime = dataclasses.field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc))
    finished_at: _dt.datetime = dataclasses.field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc))
    seconds_total: float = 0.0
    seconds_read: float = 0.0
    seconds_process: float = 0.0
    seconds_write: float = 0.0
    worker: str = ""


@dataclasses.dataclass
class ProcessorContext:
    """What a processor gets besides the frames.

    - ``recording``: the recording being processed.
    - ``options``: the job's options (see :class:`RecordingJob`).
    - ``work_dir``: the recording's temporary output folder; extra files go here (use
      :func:`occlusion_cli.io.atomic.atomic_write`), the tables are written by the job.
    """

    recording: Recording
    options: Mapping[str, Any]
    work_dir: Path


@dataclasses.dataclass
class RecordingTables:
    """A recording's result tables (pyarrow Tables): one row per frame, per segment, per object.

    ``frames`` must have one row per frame read; ``segments`` and ``objects`` may be empty
    tables (with their columns).
    """

    frames: Any
    segments: Any
    objects: Any


# (frames as (frame_index, PointCloud) pairs, context) -> tables
Processor = Callable[[Iterable[tuple[int, PointCloud]], ProcessorContext], RecordingTables]


def load_processor(name: str) -> Processor:
    """The processor function named ``"module:function"``."""
    module_name, _, attr = name.partition(":")
    if not attr:
        raise ValueError(f"processor must be 'module:function', got {name!r}")
    return getattr(importlib.import_module(module_name), attr)


def iter_recording_frames(recording: Recording, options: Mapping[str, Any]) -> Iterator[PointCloud]:
    """The frames of a recording, in recording order, through the project's one frame entry
    point (:func:`occlusion_cli.io.frames.iter_frames`: a folder's ``poses.csv`` gives world
    poses; an MCAP's tf / odometry does).

    ``options["topic"]`` picks the point-cloud topic of an MCAP recording (None: its only one).
    """
    from occlusion_cli.io.frames import iter_frames

    if recording.kind not in (*RECORDING_KINDS, PCD_FILE, PCD_FOLDER):
        raise ValueError(f"unknown recording kind {recording.kind!r}")
    topic = options.get("topic")
    extra: dict[str, Any] = {"topic": topic} if topic else {}
    if options.get("rgbd"):
        from occlusion_cli.io.rgbd import RgbdOptions

        extra["rgbd"] = RgbdOptions(**options["rgbd"])
    yield from iter_frames(recording.path, **extra)


class _TimedFrames:
    """Wraps the frame iterator: numbers the frames, times the reading, reports progress."""

    def __init__(self, frames: Iterator[PointCloud], slug: str) -> None:
        self._frames = frames
        self._slug = slug
        self.count = 0
        self.seconds_read = 0.0
        self._last_report = 0.0

    def __iter__(self) -> Iterator[tuple[int, PointCloud]]:
        while True:
            start = time.perf_counter()
            try:
                cloud = next(self._frames)
            except StopIteration:
                self.seconds_read += time.perf_counter() - start
                return
            self.seconds_read += time.perf_counter() - start
            index = self.count
            yield index, cloud
            self.count += 1
            now = time.monotonic()
            if _frame_reporter is not None and now - self._last_report >= _REPORT_INTERVAL_S:
                self._last_report = now
                with contextlib.suppress(Exception):  # progress must never fail a recording
                    _frame_reporter(self._slug, self.count)


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, OccludeError):
        return str(exc)
    # An unexpected error is a bug, not bad input: keep where it happened.
    last = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    where = f" (at {Path(last[0].filename).name}:{last[0].lineno})" if last else ""
    return f"{type(exc).__name__}: {exc}{where}"


def write_manifest(folder: Path, job: RecordingJob, counts: Mapping[str, int]) -> None:
    """``recording.json`` inside a recording's output folder: which input and configuration
    produced it, so the runner can check a folder against its catalog row."""
    manifest = {
        "input_path": job.recording.path,
        "kind": job.recording.kind,
        "input_hash": job.input_hash,
        "config_hash": job.config_hash,
        "run_id": job.run_id,
        "output_format_version": OUTPUT_FORMAT_VERSION,
        **counts,
    }
    atomic_write_text(folder / MANIFEST_NAME, json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def read_manifest(folder: Path) -> dict[str, Any] | None:
    """The manifest of a recording output folder, or None if it has none or it is unreadable."""
    try:
        return json.loads((folder / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def parse_work_name(name: str) -> tuple[str, str] | None:
    """``(slug, mark)`` of a recording folder name made by :func:`run_recording` or
    :func:`place_folder`: ``.<slug>.tmp-<token>`` (mark :data:`TMP_MARK`) or
    ``.<slug>.old-<token>`` (:data:`OLD_MARK`); None for any other name.

    The mark is the *last* one in the name: a slug may itself hold ``.tmp-`` or ``.old-``
    (a recording called ``day.old-2``), the random token never does.
    """
    if not name.startswith("."):
        return None
    cut, mark = max((name.rfind(m), m) for m in (TMP_MARK, OLD_MARK))
    if cut <= 1 or not name[cut + len(mark) :].isalnum():
        return None
    return name[1:cut], mark


def place_folder(tmp: Path, final: Path) -> None:
    """Move the complete ``tmp`` folder to ``final``, replacing an older ``final``.

    Two renames with an ``.old-`` name in between; a kill between them leaves the old folder
    under the ``.old-`` name, which the runner's start-up clean-up puts back.
    """
    if final.exists():
        old = final.with_name(f".{final.name}{OLD_MARK}{uuid.uuid4().hex[:8]}")
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final)


def _write_table(table: Any, path: Path) -> None:
    import pyarrow.parquet as pq

    with atomic_write(path, "wb") as handle:
        pq.write_table(table, handle)


def run_recording(job: RecordingJob) -> RecordingResult:
    """Process one recording and write its outputs; never raises for a bad recording.

    On success ``OUT/recordings/<slug>/`` holds ``frames.parquet``, ``segments.parquet``,
    ``objects.parquet``, ``recording.json`` (and whatever the processor added) and the result
    says ``"ok"``; on any error the temporary folder is removed and the result says
    ``"failed"`` with the error's type and message.
    """
    started_at = _dt.datetime.now(_dt.timezone.utc)
    t0 = time.perf_counter()
    result = RecordingResult(input_path=job.recording.path, slug=job.slug, status="failed", started_at=started_at, worker=_worker_name())
    recordings = Path(job.out_dir) / RECORDINGS_DIR
    tmp = recordings / f".{job.slug}{TMP_MARK}{uuid.uuid4().hex[:8]}"
    timed: _TimedFrames | None = None
    ahead: ReadAhead[PointCloud] | None = None
    global _work_dir
    _work_dir = tmp
    try:
        tmp.mkdir(parents=True)
        processor = load_processor(job.processor)
        context = ProcessorContext(recording=job.recording, options=job.options, work_dir=tmp)
        frames: Iterator[PointCloud] = iter_recording_frames(job.recording, job.options)
        depth = default_depth(_reader_cpus) if job.read_ahead is None else job.read_ahead
        if depth > 0:
            frames = ahead = ReadAhead(frames, depth, cpus=_reader_cpus)
        timed = _TimedFrames(frames, job.slug)
        t_process = time.perf_counter()
        tables = processor(timed, context)
        seconds_process = time.perf_counter() - t_process - timed.seconds_read
        if tables.frames.num_rows != timed.count:
            raise RuntimeError(f"the processor returned {tables.frames.num_rows} frame rows for {timed.count} frames")
        t_write = time.perf_counter()
        for name, table in (("frames", tables.frames), ("segments", tables.segments), ("objects", tables.objects)):
            _write_table(table, tmp / f"{name}.parquet")
        counts = {"frames": timed.count, "segments": tables.segments.num_rows, "objects": tables.objects.num_rows}
        write_manifest(tmp, job, counts)
        place_folder(tmp, job.final_dir)
        result.seconds_write = time.perf_counter() - t_write
        result.seconds_process = max(0.0, seconds_process)
        result.status = "ok"
        result.frames, result.segments, result.objects = counts["frames"], counts["segments"], counts["objects"]
    except Exception as exc:  # one bad recording must not stop the batch: report it
        result.error_type = type(exc).__name__
        result.error = _error_text(exc)
        if timed is not None:
            result.frames = timed.count
    finally:
        if ahead is not None:  # a processor that stopped early: stop reading too
            ahead.close()
        # Reached on success too (tmp is gone then) and on KeyboardInterrupt / SystemExit.
        shutil.rmtree(tmp, ignore_errors=True)
        _work_dir = None
    if timed is not None:
        result.seconds_read = timed.seconds_read
    result.seconds_total = time.perf_counter() - t0
    result.finished_at = _dt.datetime.now(_dt.timezone.utc)
    return result


# --------------------------------------------------------------------------------------------
# Processors


def frame_summary(frames: Iterable[tuple[int, PointCloud]], context: ProcessorContext) -> RecordingTables:
    """Frames table only (index, stamp, frame id, point counts); no segments, no objects."""
    from occlusion_cli.batch.chain import (
        empty_objects_table,
        empty_segments_table,
        frame_row,
        frames_table,
    )

    rows = [frame_row(index, cloud, n_segments=0) for index, cloud in frames]
    return RecordingTables(frames=frames_table(rows), segments=empty_segments_table(()), objects=empty_objects_table(()))


def classify_chain(frames: Iterable[tuple[int, PointCloud]], context: ProcessorContext) -> RecordingTables:
    """Segment, describe and classify every frame, then fuse segments into objects.

    See :func:`occlusion_cli.batch.chain.process_recording`.
    """
    from occlusion_cli.batch.chain import process_recording

    return process_recording(frames, context)

"""Run a batch: plan what to do, skip what is done, process the rest, keep the catalog.

:func:`run_batch` is the whole batch; the CLI command is a thin layer over it.

Safety rules, in the order they act:

1. The output folder is locked (``OUT/.batch.lock``, ``flock``) for the whole run: a second
   batch on the same folder stops with :class:`~occlusion_cli.errors.BatchError`. The lock
   is released by the kernel when the process dies, however it dies.
2. Left-overs of a killed run are cleaned: temporary recording folders and catalog temp
   files are removed; a recording folder caught between its two renames is put back.
3. A recording is *done* when its catalog row says ``ok`` with the same input hash and
   configuration hash, and its folder's ``recording.json`` says the same. Done recordings are
   skipped. A recording whose ``ok`` row has another input or configuration hash is *stale*:
   the run refuses to start unless ``overwrite`` is set (its results would be replaced).
   Failed and never-finished recordings are simply (re)run.
4. Each job writes its recording's folder atomically (see :mod:`occlusion_cli.batch.tasks`);
   only then does the parent, and only the parent, add its row to the catalog, which is
   rewritten atomically. A kill at any moment leaves no partial file under a final name and
   no catalog row for an unfinished recording.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import fcntl
import logging
import os
import shutil
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol

from occlusion_cli import __version__
from occlusion_cli.batch.catalog import (
    CATALOG_NAME,
    INPUT_HASH,
    MCAP,
    PCD_FILE,
    PCD_FOLDER,
    RECORDINGS_DIR,
    STATUS_FAILED,
    STATUS_OK,
    Catalog,
    CatalogRow,
    Recording,
    config_hash,
    discover_recordings,
    hash_algorithm,
    hash_file,
    hash_recording,
    pcd_frames_in,
)
from occlusion_cli.batch.chain import DEFAULT_FUSION_RULE
from occlusion_cli.batch.tasks import (
    DEFAULT_PROCESSOR,
    OLD_MARK,
    OUTPUT_FORMAT_VERSION,
    RecordingJob,
    RecordingResult,
    parse_work_name,
    read_manifest,
)
from occlusion_cli.errors import BatchError, InputError
from occlusion_cli.io.atomic import make_output_dir

log = logging.getLogger(__name__)

LOCK_NAME = ".batch.lock"
_HASH_THREADS = 4


@dataclasses.dataclass(frozen=True)
class BatchConfig:
    """What a batch does to every recording; everything here (plus the model file's content)
    goes into the configuration hash.

    - ``model_path``: the classifier model file (needed by the default processor).
    - ``segment``: segmentation parameters (field name -> value of
      :class:`~occlusion_cli.segment.SegmentParams`); empty means its defaults.
    - ``fusion_rule``: how a track's views are fused into its class (``log`` or ``vote``,
      :mod:`occlusion_cli.track.fusion`).
    - ``write_mcap``: also write an annotated MCAP per recording.
    - ``topic``: the cloud topic to read from recordings (None: the reader's choice).
    - ``rgbd``: how depth image topics become clouds (``color_topic``, ``pair_tolerance_ns``:
      the fields of :class:`~occlusion_cli.io.rgbd.RgbdOptions`); empty means its defaults.
    - ``processor``: ``"module:function"`` of the per-recording processing.
    """

    model_path: str | None = None
    segment: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    fusion_rule: str = DEFAULT_FUSION_RULE
    write_mcap: bool = False
    topic: str | None = None
    processor: str = DEFAULT_PROCESSOR
    rgbd: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def options(self, model_hash: str | None) -> dict[str, Any]:
        """The JSON-able options every job gets (also what the configuration hash covers)."""
        return {
            "model_path": None if self.model_path is None else os.path.abspath(self.model_path),
            "model_hash": model_hash,
            "segment": dict(sorted(self.segment.items())),
            "fusion_rule": str(self.fusion_rule),
            "write_mcap": bool(self.write_mcap),
            "topic": self.topic,
            # only when set, so that the hash of a batch without depth images is unchanged
            **({"rgbd": dict(sorted(self.rgbd.items()))} if self.rgbd else {}),
        }


def configuration_hash(options: Mapping[str, Any], processor: str) -> str:
    """The configuration hash of a batch: options without the model's path (a moved model
    file with the same content is the same model), plus processor and output format."""
    identity = {k: v for k, v in options.items() if k != "model_path"}
    identity.update(processor=processor, output_format_version=OUTPUT_FORMAT_VERSION)
    return config_hash(identity)


@dataclasses.dataclass
class PlannedRecording:
    """One recording and what the run will do with it: ``"run"``, ``"skip"`` or ``"stale"``."""

    recording: Recording
    input_hash: str
    input_bytes: int
    action: str
    reason: str
    frames_estimate: int | None = None


@dataclasses.dataclass
class BatchSummary:
    """The outcome of a run (the CLI prints :meth:`to_dict` as JSON)."""

    out_dir: str
    catalog: str
    backend: str
    workers: int
    run_id: str
    config_hash: str
    recordings: int
    processed: int
    skipped: int
    failed: int
    frames: int
    segments: int
    objects: int
    seconds: float
    failures: list[dict[str, str | None]]

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def ok(self) -> bool:
        return self.failed == 0

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["frames_per_second"] = round(self.frames_per_second, 3)
        data["seconds"] = round(self.seconds, 3)
        return data


class ProgressListener(Protocol):
    """Receives progress events (all in the calling thread)."""

    def start(self, recordings: int, to_run: int, frames_total: int | None) -> None: ...

    def frames(self, slug: str, frames_done: int) -> None: ...

    def recording_done(self, result: RecordingResult) -> None: ...

    def finish(self, summary: BatchSummary) -> None: ...


class _NoProgress:
    def start(self, recordings: int, to_run: int, frames_total: int | None) -> None:
        pass

    def frames(self, slug: str, frames_done: int) -> None:
        pass

    def recording_done(self, result: RecordingResult) -> None:
        pass

    def finish(self, summary: BatchSummary) -> None:
        pass


@contextlib.contextmanager
def locked_output(out_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on the output folder for the duration of the run."""
    make_output_dir(out_dir)
    handle = open(out_dir / LOCK_NAME, "a+b")  # noqa: SIM115 - held for the whole run
    try:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BatchError(f"{out_dir}: another batch is running on this output folder") from None
        yield
    finally:
        handle.close()


def clean_leftovers(out_dir: Path) -> list[str]:
    """Remove what a killed run left behind; return what was removed or restored.

    Called with the output folder locked, so nothing found here is being written.
    """
    actions = []
    for tmp in out_dir.glob(f".{CATALOG_NAME}.*.tmp"):
        tmp.unlink(missing_ok=True)
        actions.append(f"removed {tmp.name}")
    recordings = out_dir / RECORDINGS_DIR
    if not recordings.is_dir():
        return actions
    for entry in sorted(recordings.iterdir()):
        parsed = parse_work_name(entry.name)
        if parsed is None:
            continue
        slug, mark = parsed
        final = recordings / slug
        if mark == OLD_MARK and not final.exists():
            # Killed between the two renames: the old results are still the valid ones.
            os.replace(entry, final)
            actions.append(f"restored {slug}")
        else:
            shutil.rmtree(entry, ignore_errors=True)
            actions.append(f"removed {entry.name}")
    return actions


def estimate_frames(recording: Recording, topic: str | None = None) -> int | None:
    """How many frames a recording holds, cheaply (None when unknown): PCD folders count
    their files; MCAP files count, from the file's summary, the messages the reader will
    yield: those of ``topic``, or (None) of every point-cloud topic."""
    if recording.kind == PCD_FILE:
        return 1
    if recording.kind == PCD_FOLDER:
        return len(pcd_frames_in(recording.path))
    if recording.kind == MCAP:
        try:
            from occlusion_cli.io.mcap import CLOUD_TYPES, McapContainer, normalize_type

            with McapContainer(recording.path) as container:
                summary = container.summary
            if summary is None or summary.statistics is None:
                return None
            count = 0
            for channel_id, n in summary.statistics.channel_message_counts.items():
                channel = summary.channels.get(channel_id)
                if channel is None:
                    continue
                if topic is not None:
                    count += n if channel.topic == topic else 0
                    continue
                schema = summary.schemas.get(channel.schema_id)
                if schema is not None and normalize_type(schema.name) in CLOUD_TYPES:
                    count += n
            return count
        except Exception:  # an estimate only: the job itself reports what is wrong with the file
            return None
    return None


def plan_batch(
    recordings: Sequence[Recording],
    catalog: Catalog,
    cfg_hash: str,
    topic: str | None = None,
) -> list[PlannedRecording]:
    """Hash every recording and decide run / skip / stale against the catalog."""

    def plan_one(recording: Recording) -> PlannedRecording:
        row = catalog.get(recording.path)
        # compared with the hash the catalog holds, in its algorithm (an older catalog's blake2b)
        algorithm = (hash_algorithm(row.input_hash) if row is not None else None) or INPUT_HASH
        input_hash, size = hash_recording(recording, algorithm)
        action, reason = "run", "new"
        if row is not None:
            if row.status != STATUS_OK:
                action, reason = "run", f"previous attempt failed: {row.error_type}"
            elif row.input_hash != input_hash:
                action, reason = "stale", "the recording's content changed"
            elif row.config_hash != cfg_hash:
                action, reason = "stale", "the configuration or the model changed"
            else:
                manifest = read_manifest(catalog.out_dir / (row.output_dir or ""))
                if (
                    row.output_dir
                    and manifest is not None
                    and manifest.get("input_hash") == input_hash
                    and manifest.get("config_hash") == cfg_hash
                ):
                    action, reason = "skip", "done"
                else:
                    action, reason = "run", "its output folder is missing or does not match the catalog"
                    log.warning("%s: %s; processing it again", recording.path, reason)
        if action != "skip" and algorithm != INPUT_HASH:  # its new entry gets today's hash
            input_hash, size = hash_recording(recording, INPUT_HASH)
        estimate = estimate_frames(recording, topic) if action != "skip" else None
        return PlannedRecording(recording, input_hash, size, action, reason, estimate)

    with ThreadPoolExecutor(max_workers=_HASH_THREADS) as pool:
        return list(pool.map(plan_one, recordings))


def _new_run_id() -> str:
    return f"{_dt.datetime.now(_dt.timezone.utc):%Y%m%dT%H%M%SZ}-{uuid.uuid4().hex[:6]}"


def run_batch(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: BatchConfig,
    backend: Any = None,
    *,
    overwrite: bool = False,
    progress: ProgressListener | None = None,
    read_ahead: int | None = None,
) -> BatchSummary:
    """Process every recording of ``inputs`` into ``out_dir`` and keep its catalog.

    ``backend`` is a :mod:`~occlusion_cli.batch.backends` backend (default: a local pool of
    ``os.cpu_count()`` workers). Raises :class:`InputError` for inputs that do not exist,
    :class:`BatchError` when the output folder is busy or holds stale results and ``overwrite``
    is not set, and before anything runs when the chain cannot run at all: no model
    (:class:`BatchError`), an unreadable one (:class:`~occlusion_cli.errors.ModelFileError`),
    bad segmentation parameters (:class:`~occlusion_cli.errors.ConfigError`). A recording
    that fails does not raise: it is in ``summary.failures`` and the catalog.

    ``read_ahead``: frames each worker reads ahead of its processing on a second thread (0:
    none; None: a few where the reader has a CPU of its own, one that no worker of a local
    pool is pinned to; see :mod:`occlusion_cli.io.readahead`). Outputs are the same either way.
    """
    from occlusion_cli.batch.backends import LocalPoolBackend

    if read_ahead is not None and read_ahead < 0:
        raise ValueError(f"read_ahead must be >= 0, got {read_ahead}")
    started = time.perf_counter()
    progress = progress or _NoProgress()
    out = Path(out_dir).absolute()
    if out.exists() and not out.is_dir():
        raise InputError(out, "the output path exists and is not a folder")
    recordings = discover_recordings(inputs)
    backend = backend or LocalPoolBackend(os.cpu_count() or 1)
    model_hash = None
    if config.model_path is not None:
        if not os.path.isfile(config.model_path):
            raise InputError(config.model_path, "no such model file")
        model_hash = hash_file(config.model_path)
    options = config.options(model_hash)
    if config.processor == DEFAULT_PROCESSOR:
        from occlusion_cli.batch.chain import check_available, segment_params

        # Hash every parameter, defaults included: a changed default is a changed configuration.
        options["segment"] = dataclasses.asdict(segment_params(options))
        check_available(options)  # one clear error now rather than one per recording
    cfg_hash = configuration_hash(options, config.processor)

    with locked_output(out):
        for action in clean_leftovers(out):
            log.info("%s: %s (left by an interrupted run)", out, action)
        catalog = Catalog(out)
        plan = plan_batch(recordings, catalog, cfg_hash, config.topic)
        stale = [p for p in plan if p.action == "stale"]
        if stale and not overwrite:
            listed = "; ".join(f"{p.recording.path} ({p.reason})" for p in stale[:3])
            more = f" and {len(stale) - 3} more" if len(stale) > 3 else ""
            raise BatchError(
                f"{out}: {len(stale)} recording(s) already have results from another input or "
                f"configuration: {listed}{more}. Pass --overwrite to redo them, or choose another "
                "output folder."
            )
        run_id = _new_run_id()
        to_run = [p for p in plan if p.action in ("run", "stale")]
        estimates = [p.frames_estimate for p in to_run]
        frames_total = None if any(e is None for e in estimates) else sum(e for e in estimates if e is not None)
        make_output_dir(out / RECORDINGS_DIR)
        jobs = [
            RecordingJob(
                recording=p.recording,
                input_hash=p.input_hash,
                input_bytes=p.input_bytes,
                config_hash=cfg_hash,
                out_dir=os.fspath(out),
                options=options,
                processor=config.processor,
                run_id=run_id,
                read_ahead=read_ahead,
            )
            for p in to_run
        ]
        by_path = {job.recording.path: job for job in jobs}
        progress.start(len(plan), len(jobs), frames_total)
        results: list[RecordingResult] = []

        def on_result(result: RecordingResult) -> None:
            job = by_path[result.input_path]
            catalog.record(_catalog_row(job, result))
            if result.status != STATUS_OK:
                # The folder (if any) is from an older configuration; the catalog now says the
                # recording has no valid results, so the folder must not suggest otherwise.
                shutil.rmtree(job.final_dir, ignore_errors=True)
            results.append(result)
            progress.recording_done(result)

        backend.run(jobs, on_result, progress.frames)

    failed = [r for r in results if r.status != STATUS_OK]
    summary = BatchSummary(
        out_dir=os.fspath(out),
        catalog=os.fspath(out / CATALOG_NAME),
        backend=backend.name,
        workers=int(getattr(backend, "workers", 1)),
        run_id=run_id,
        config_hash=cfg_hash,
        recordings=len(plan),
        processed=len(results) - len(failed),
        skipped=len(plan) - len(jobs),
        failed=len(failed) + (len(jobs) - len(results)),
        frames=sum(r.frames for r in results if r.status == STATUS_OK),
        segments=sum(r.segments for r in results if r.status == STATUS_OK),
        objects=sum(r.objects for r in results if r.status == STATUS_OK),
        seconds=time.perf_counter() - started,
        failures=[{"input_path": r.input_path, "error_type": r.error_type, "error": r.error} for r in failed],
    )
    progress.finish(summary)
    return summary


def _catalog_row(job: RecordingJob, result: RecordingResult) -> CatalogRow:
    ok = result.status == STATUS_OK
    return CatalogRow(
        input_path=job.recording.path,
        kind=job.recording.kind,
        input_hash=job.input_hash,
        input_bytes=job.input_bytes,
        config_hash=job.config_hash,
        status=STATUS_OK if ok else STATUS_FAILED,
        error_type=None if ok else result.error_type,
        error=None if ok else result.error,
        output_dir=f"{RECORDINGS_DIR}/{job.slug}" if ok else None,
        frames=result.frames,
        segments=result.segments if ok else 0,
        objects=result.objects if ok else 0,
        started_at=result.started_at,
        finished_at=result.finished_at,
        seconds_total=result.seconds_total,
        seconds_read=result.seconds_read,
        seconds_process=result.seconds_process,
        seconds_write=result.seconds_write,
        run_id=job.run_id,
        worker=result.worker,
        occlude_version=__version__,
    )

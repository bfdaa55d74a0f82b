"""`occlude batch`: segment, describe and classify every frame of many recordings, resumably,
on a local process pool or a Dask cluster. A thin layer over :mod:`occlusion_cli.batch.runner`.

Progress (recordings, frames, rate, time left) goes to stderr: one redrawn line on a terminal,
plain lines otherwise; the JSON summary goes to stdout; exit code 1 if any recording failed.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import time
from collections.abc import Iterator
from typing import IO, Any

import click

from occlusion_cli.cli.options import rgbd_options, segment_options
from occlusion_cli.segment.params import SegmentParams

log = logging.getLogger(__name__)


def _duration(seconds: float) -> str:
    seconds = int(round(max(0.0, seconds)))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}"


class BatchProgress:
    """Progress on ``stream``: recordings done / to run, frames done / total, frames per second
    and time left. Redraws one line on a terminal; prints a line per finished recording (and at
    most every ``interval_s`` for frames) otherwise."""

    def __init__(self, stream: IO[str] | None = None, interval_s: float = 10.0) -> None:
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s if not self.tty else 0.1
        self._running: dict[str, int] = {}
        self._frames_finished = 0
        self._done = 0
        self._to_run = 0
        self._recordings = 0
        self._frames_total: int | None = None
        self._t0 = time.monotonic()
        self._last_draw = 0.0

    def start(self, recordings: int, to_run: int, frames_total: int | None) -> None:
        self._recordings, self._to_run, self._frames_total = recordings, to_run, frames_total
        self._t0 = time.monotonic()
        skipped = recordings - to_run
        self._line(f"batch: {recordings} recording(s), {skipped} already done, {to_run} to process"
                   + (f" ({frames_total} frames)" if frames_total is not None else ""), final=True)

    def frames(self, slug: str, frames_done: int) -> None:
        self._running[slug] = frames_done
        self._draw()

    def recording_done(self, result: Any) -> None:
        self._running.pop(result.slug, None)
        self._frames_finished += result.frames
        self._done += 1
        status = "ok" if result.status == "ok" else f"FAILED ({result.error_type})"
        self._draw(force=True, note=f"{result.input_path}: {status}")

    def finish(self, summary: Any) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def _frames_done(self) -> int:
        return self._frames_finished + sum(self._running.values())

    def status_text(self) -> str:
        elapsed = time.monotonic() - self._t0
        frames = self._frames_done()
        rate = frames / elapsed if elapsed > 0 else 0.0
        parts = [f"{self._done}/{self._to_run} recordings"]
        if self._frames_total is not None:
            parts.append(f"{frames}/{self._frames_total} frames")
            left = (self._frames_total - frames) / rate if rate > 0 else None
        else:
            parts.append(f"{frames} frames")
            per_recording = elapsed / self._done if self._done else None
            left = per_recording * (self._to_run - self._done) if per_recording else None
        parts.append(f"{rate:.2f} frames/s")
        parts.append(f"elapsed {_duration(elapsed)}")
        parts.append("left " + (_duration(left) if left is not None else "?"))
        return ", ".join(parts)

    def _draw(self, force: bool = False, note: str | None = None) -> None:
        now = time.monotonic()
        if not force and now - self._last_draw < self.interval_s:
            return
        self._last_draw = now
        if self.tty:
            if note:
                self._line(note, final=True)
            bar_width = 24
            fraction = self._done / self._to_run if self._to_run else 1.0
            if self._frames_total:
                fraction = min(1.0, self._frames_done() / self._frames_total)
            filled = int(round(bar_width * fraction))
            self.stream.write("\r\x1b[K[" + "#" * filled + "." * (bar_width - filled) + "] " + self.status_text())
            self.stream.flush()
        else:
            text = self.status_text()
            self._line(f"batch: {text}" + (f" | {note}" if note else ""), final=True)

    def _line(self, text: str, final: bool) -> None:
        if self.tty:
            self.stream.write("\r\x1b[K" + text + "\n")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the main thread is, unwinding like Ctrl-C."""


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM stops the batch like Ctrl-C: workers are stopped, temporary files removed,
    finished recordings stay in the catalog."""

    def handler(signum: int, frame: Any) -> None:
        raise _Terminated

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (embedded use): leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@click.command("batch")
@click.argument("inputs", nargs=-1, required=True)
@click.option("--model", "model_path", required=True, type=click.Path(exists=True, dir_okay=False),
              help="Classifier model file (from `occlude train`).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output folder: catalog.parquet and recordings/<name>/*.parquet; created if missing.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Local worker processes (default: the number of CPUs), or with --local-cluster "
              "the number of Dask workers (default 2). One BLAS/OpenMP thread per worker.")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Run on this Dask distributed scheduler. Workers must see the inputs and --out "
              "at the same paths (a shared file system).")
@click.option("--local-cluster", is_flag=True,
              help="Run on a Dask LocalCluster started for this batch (one thread per worker).")
@click.option("--mcap", "write_mcap", is_flag=True,
              help="Also write recordings/<name>/annotated.mcap (segments and classes for Foxglove).")
@click.option("--topic", default=None, help="Cloud topic to read from recordings: point clouds or depth images (needed when a recording has several; default: its only one).")
@rgbd_options
@click.option("--overwrite", is_flag=True,
              help="Redo recordings whose results came from another input content, configuration "
              "or model (without it such a batch refuses to start).")
@segment_options
@click.option("--fusion-rule", type=click.Choice(["log", "vote"]), default="log", show_default=True,
              help="How each object track's views are fused into its class: weighted sum of "
              "log-probabilities, or weighted majority vote (docs/study.md).")
@click.option("--read-ahead", type=click.IntRange(min=0), default=None, metavar="FRAMES",
              help="Frames each worker reads ahead on a second thread while it processes the "
              "previous ones (0: none; default: 2 where a CPU is left that no worker is pinned to, e.g. "
              "one recording on a machine of two or more CPUs, else 0). Results are the same either way.")
@click.option("--progress/--no-progress", default=True, show_default=True, help="Progress on stderr.")
def batch(
    inputs: tuple[str, ...],
    model_path: str,
    out_dir: str,
    workers: int | None,
    scheduler: str | None,
    local_cluster: bool,
    write_mcap: bool,
    topic: str | None,
    rgbd: Any,
    overwrite: bool,
    segment_params: SegmentParams,
    fusion_rule: str,
    read_ahead: int | None,
    progress: bool,
) -> None:
    """Process many recordings: INPUT is an .mcap file, a ROS 1 .bag, a rosbag2 folder or .db3, a
    folder of .pcd frames, a .pcd file, a glob pattern (quoted: 'runs/*.mcap') or a text file
    listing one of those per line.

    Every frame is segmented, each segment described and classified, and segments are fused
    across frames into objects. Per recording: frames, segments and objects as Parquet under
    OUT/recordings/; over all recordings: OUT/catalog.parquet. Rerunning the same command
    skips what is done and finishes what is not.
    """
    import dataclasses
    import os

    from occlusion_cli.batch.backends import DaskBackend, LocalPoolBackend
    from occlusion_cli.batch.runner import BatchConfig, run_batch
    from occlusion_cli.cli.output import echo_json

    if scheduler is not None and local_cluster:
        raise click.UsageError("give either --scheduler or --local-cluster, not both")
    if scheduler is not None and workers is not None:
        raise click.UsageError("--workers does not apply to --scheduler (the cluster has its own workers)")
    if scheduler is not None and "://" not in scheduler:
        raise click.BadParameter(f"expected an address like tcp://host:8786, got {scheduler!r}", param_hint="--scheduler")
    config = BatchConfig(
        model_path=model_path,
        segment=dataclasses.asdict(segment_params),
        fusion_rule=fusion_rule,
        write_mcap=write_mcap,
        topic=topic,
        rgbd={} if rgbd is None else {"color_topic": rgbd.color_topic, "pair_tolerance_ns": rgbd.pair_tolerance_ns},
    )
    if scheduler is not None:
        backend: Any = DaskBackend(scheduler=scheduler)
    elif local_cluster:
        backend = DaskBackend(workers=workers or 2)
    else:
        backend = LocalPoolBackend(workers or os.cpu_count() or 1)
    listener = BatchProgress() if progress else None  # None: run_batch reports nothing
    try:
        with _sigterm_as_interrupt():
            summary = run_batch(inputs, out_dir, config, backend, overwrite=overwrite, progress=listener,
                                read_ahead=read_ahead)
    except KeyboardInterrupt as exc:
        # Not click's "Aborted!" (exit 1): say what state the output folder is in, and exit
        # like a process stopped by the signal (128 + SIGINT / SIGTERM).
        click.echo("occlude batch: interrupted; finished recordings are in the catalog, "
                   "run the same command again to process the rest", err=True)
        raise click.exceptions.Exit(143 if isinstance(exc, _Terminated) else 130) from None
    echo_json(summary.to_dict())
    for failure in summary.failures:
        path, error = failure["input_path"] or "", failure["error"] or ""
        log.error("%s", error if error.startswith(path) else f"{path}: {error}")
    if not summary.ok:
        raise click.exceptions.Exit(1)

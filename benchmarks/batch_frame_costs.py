"""Where a batch frame's time goes: CPU milliseconds per frame of each stage of ``occlude batch``'s
chain (reading, classify_frame, tracking: observations, association, merge parts; rows,
Parquet), one recording run in this process (the serial backend), pinned to one CPU.

The recording is the one ``bench_batch.py --inputs sim-vga`` measures (``datasets/paper6.toml``
at 640 x 480, seed 0, ``--frames`` frames, as a PCD folder and as MCAP) with a model trained on
the paper6 training views, unless ``--recording`` and ``--model`` name others. The stages are
timed by wrapping the chain's functions (process time, so the other CPU's load counts little);
``other`` is the rest of the run (planning and hashing, frame iteration, tables). The process
keeps freed memory for reuse, as the ``occlude`` command and each batch worker do.

    python benchmarks/batch_frame_costs.py [--frames 120] [--runs 3] [--cpu 0] [--recording R --model M]
"""

from __future__ import annotations

import argparse
import collections
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

STAGES = ("read", "classify", "track: observe", "track: associate", "track: merge parts", "rows", "write")


def _timed(owner: object, name: str, totals: dict[str, float], key: str) -> None:
    inner: Callable = getattr(owner, name)

    def wrapper(*args, **kwargs):
        start = time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            totals[key] += time.process_time() - start

    setattr(owner, name, wrapper)


def _instrument(totals: dict[str, float]) -> None:
    from occlusion_cli.batch import chain, columns, tasks
    from occlusion_cli.track import recording, tracker

    _timed(chain, "classify_frame", totals, "classify")
    _timed(recording, "observe_frame", totals, "track: observe")
    _timed(tracker.Tracker, "update", totals, "track: associate")
    _timed(recording.RecordingTracker, "_classify_merge_parts", totals, "track: merge parts")
    _timed(columns.SegmentColumns, "add_frame", totals, "rows")
    _timed(columns.SegmentColumns, "table", totals, "rows")
    _timed(chain, "frame_row", totals, "rows")
    _timed(tasks, "_write_table", totals, "write")
    # reading: each step of the job's frame iterator (a PCD file or an MCAP's messages)
    inner_iter = tasks._TimedFrames.__iter__

    def timed_iter(self):
        frames = inner_iter(self)
        while True:
            start = time.process_time()
            try:
                item = next(frames)
            except StopIteration:
                return
            finally:
                totals["read"] += time.process_time() - start
            yield item

    tasks._TimedFrames.__iter__ = timed_iter


def _make_inputs(root: Path, frames: int) -> tuple[list[Path], Path]:
    from occlusion_cli.features.covariance import DescriptorConfig
    from occlusion_cli.learn.dataset import load_segment_folders
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import save_model, training_set_sha256
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    datasets = Path(__file__).resolve().parents[1] / "datasets"
    make_dataset(load_recipe(datasets / "paper6_train.toml"), 0, root / "train")
    config = DescriptorConfig()
    table = load_segment_folders(root / "train", config)
    model = root / "model.npz"
    save_model(model, LogEuclideanSVC(C=10.0).fit(table.vectors, table.classes), config,
               training_set_sha256(table.vectors, table.classes))
    make_dataset(load_recipe(datasets / "paper6.toml"), 0, root / "run", steps=frames,
                 sensor_overrides={"width": 640, "height": 480}, mcap=True)
    return [root / "run", root / "run" / "run.mcap"], model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--cpu", type=int, default=0)
    parser.add_argument("--recording", type=Path, action="append", help="a recording (repeatable); needs --model")
    parser.add_argument("--model", type=Path)
    args = parser.parse_args()
    os.sched_setaffinity(0, {args.cpu})
    from occlusion_cli.runtime import keep_freed_memory

    keep_freed_memory()  # as the occlude command and each batch worker do
    from occlusion_cli.batch.backends import SerialBackend
    from occlusion_cli.batch.runner import BatchConfig, run_batch
    from occlusion_cli.cli.output import format_table

    totals: dict[str, float] = collections.defaultdict(float)
    _instrument(totals)
    with tempfile.TemporaryDirectory(prefix="batch-costs-") as tmp:
        root = Path(tmp)
        if args.recording:
            if args.model is None:
                raise SystemExit("--recording needs --model")
            recordings, model = args.recording, args.model
        else:
            recordings, model = _make_inputs(root, args.frames)
        config = BatchConfig(model_path=os.fspath(model), segment={})
        columns, rows = [], {}
        for recording in recordings:
            per_run: dict[str, list[float]] = collections.defaultdict(list)
            for run in range(args.runs + 1):  # the first run warms imports and caches; not counted
                totals.clear()
                wall, cpu = time.perf_counter(), time.process_time()
                summary = run_batch([recording], root / f"out-{len(columns)}-{run}", config, SerialBackend())
                wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
                if not summary.ok:
                    raise SystemExit(f"batch failed: {summary.failures}")
                if run == 0:
                    continue
                n = summary.frames
                staged = sum(totals[s] for s in STAGES)
                for stage in STAGES:
                    per_run[stage].append(1000 * totals[stage] / n)
                per_run["other"].append(1000 * (cpu - staged) / n)
                per_run["total (CPU)"].append(1000 * cpu / n)
                per_run["total (wall)"].append(1000 * wall / n)
            columns.append(f"{recording.name} ({n} frames)")
            for stage, values in per_run.items():
                rows.setdefault(stage, []).append(round(statistics.median(values), 1))
    print(f"ms per frame, median of {args.runs} runs, one process pinned to CPU {args.cpu} (serial backend)")
    print(format_table(["stage", *columns], [[stage, *values] for stage, values in rows.items()]))


if __name__ == "__main__":
    main()

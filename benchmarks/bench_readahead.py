"""Reading ahead on a second CPU, measured in one process: one recording's whole job
(`run_recording`: read, classify, track, write the tables), with its frames read in turn and
read ahead, alternately, so that both see the same phases of a shared machine.

The processing thread is pinned to ``--cpu``; reading ahead, the reader thread to
``--reader-cpu`` (what a local pool worker does when a CPU is free of workers). Inputs: the
simulated VGA recording of ``bench_batch.py --inputs sim-vga`` (``datasets/paper6.toml`` at
640 x 480, ``--frames`` frames of the scene drawn with ``--seed``, 0 by default), as a PCD
folder and as MCAP. Prints, per input, the
median ms a frame of each way and the median of the pairs' ratios (ahead / in turn) with
their range; the tables of the two ways are checked to be the same.

    python benchmarks/bench_readahead.py [--frames 120] [--pairs 6] [--cpu 0] [--reader-cpu 1] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def job_ms(rec, options, out: Path, depth: int, frames: int) -> tuple[float, dict]:
    """Run one recording's job with ``depth`` frames read ahead: (ms a frame, its tables)."""
    import pyarrow.parquet as pq

    from occlusion_cli.batch import tasks

    job = tasks.RecordingJob(rec, "h", 0, "c", os.fspath(out), options, read_ahead=depth)
    start = time.perf_counter()
    result = tasks.run_recording(job)
    seconds = time.perf_counter() - start
    if result.status != "ok" or result.frames != frames:
        raise SystemExit(f"{rec.path}: {result.error}")
    tables = {name: pq.read_table(job.final_dir / f"{name}.parquet") for name in ("frames", "segments", "objects")}
    return 1000 * seconds / frames, tables


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--pairs", type=int, default=6)
    parser.add_argument("--cpu", type=int, default=0, help="the processing thread's CPU")
    parser.add_argument("--reader-cpu", type=int, default=1, help="the reader thread's CPU")
    parser.add_argument("--seed", type=int, default=0, help="the seed of the recording's scene")
    args = parser.parse_args()

    from bench_batch import sim_vga_setup

    from occlusion_cli.batch import tasks
    from occlusion_cli.batch.backends import limit_threads
    from occlusion_cli.batch.catalog import MCAP, PCD_FOLDER, Recording
    from occlusion_cli.cli.output import format_table
    from occlusion_cli.runtime import keep_freed_memory

    os.sched_setaffinity(0, {args.cpu})
    limit_threads()
    keep_freed_memory()
    tasks.set_reader_cpus([args.reader_cpu])
    with tempfile.TemporaryDirectory(prefix="bench-readahead-") as tmp:
        root = Path(tmp)
        model, runs = sim_vga_setup(root, (args.frames,), args.seed)
        options = {"model_path": os.fspath(model), "model_hash": "bench", "segment": {}}
        rows = []
        for kind, path in runs[args.frames].items():
            rec = Recording(os.fspath(path), MCAP if kind == "MCAP" else PCD_FOLDER)

            job_ms(rec, options, root / "out-warm", 0, args.frames)
            in_turn, ahead, reference = [], [], None
            for pair in range(args.pairs):
                order = (0, 2) if pair % 2 == 0 else (2, 0)
                for depth in order:
                    ms, tables = job_ms(rec, options, root / f"out-{kind[:3]}-{pair}-{depth}", depth, args.frames)
                    (in_turn if depth == 0 else ahead).append(ms)
                    if reference is None:
                        reference = tables
                    elif any(not tables[n].equals(reference[n]) for n in tables):
                        raise SystemExit(f"{kind}: the tables differ with read_ahead={depth}")
            ratios = sorted(a / b for a, b in zip(ahead, in_turn, strict=True))
            rows.append([kind, round(statistics.median(in_turn), 1), round(statistics.median(ahead), 1),
                         round(statistics.median(ratios), 3), f"{ratios[0]:.3f}-{ratios[-1]:.3f}",
                         round(1000 / statistics.median(in_turn), 1), round(1000 / statistics.median(ahead), 1)])
    print(f"one recording's job (read, classify, track, write), {args.frames} simulated VGA frames (seed {args.seed}); processing on "
          f"CPU {args.cpu}, reader on CPU {args.reader_cpu}; {args.pairs} interleaved pairs, medians")
    print(format_table(["recording", "ms/frame in turn", "ms/frame ahead", "ratio", "range over pairs",
                        "frames/s in turn", "frames/s ahead"], rows))


if __name__ == "__main__":
    main()

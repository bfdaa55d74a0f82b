"""Batch throughput (frames per second) with 1 and 2 local workers on the same inputs, and on a
Dask LocalCluster of 2 workers; ratio against 1 local worker measured in the same run.

Inputs:
- ``synthetic`` (default): recordings of boxes and cylinders on a floor (about 12k points a
  frame, :mod:`occlusion_cli.batch.synthetic`), with a model trained on such scenes;
- ``mosd``: recordings made of the real mOSD Kinect scenes in ../shared/data/mosd (VGA,
  about 300k points a frame; symlinked into temporary folders, never copied), classified with
  the synthetic model (the classes are meaningless there; the work per frame is real).

Times are wall-clock seconds of the whole `run_batch` call (planning, hashing, worker start-up,
processing, writing), median of ``--runs`` runs, each into a fresh output folder.

    python benchmarks/bench_batch.py [--inputs synthetic|mosd] [--recordings 6] [--frames 4] [--runs 3]

``--inputs sim-vga`` measures one worker's throughput *once started* on simulated VGA
recordings (``datasets/paper6.toml`` at 640 x 480, the scene of seed 0 or ``--seed``, as
``occlude simulate`` makes them: a PCD folder, and the same run as MCAP), classified with a
model trained on the simulator's paper6 training views (seed 0) with the default descriptor:
two recordings of ``--short`` and ``--frames`` frames are run in turn, ``--runs`` pairs of
each input, and frames/s = extra frames / extra seconds of each pair (the median over the
pairs, and their range), start-up = the rest (the process pool, imports, model, planning).
Pinned to one CPU (``--cpu``), where the worker reads in turn; with ``--second-cpu N`` every
pair also runs on the two CPUs, where the worker reads the next frames on a second thread
(``occlude batch --read-ahead``, on by default there), interleaved with the one-CPU runs:

    python benchmarks/bench_batch.py --inputs sim-vga [--short 24] [--frames 120] [--runs 3] [--second-cpu 0] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from occlusion_cli.batch import synthetic
from occlusion_cli.batch.backends import DaskBackend, LocalPoolBackend
from occlusion_cli.batch.runner import BatchConfig, run_batch
from occlusion_cli.cli.output import format_table


def synthetic_inputs(root: Path, recordings: int, frames: int) -> list[Path]:
    rng = np.random.default_rng(7)
    return [
        synthetic.write_pcd_recording(root / f"run{i}", synthetic.random_scene(rng), frames, seed=i)
        for i in range(recordings)
    ]


def mosd_inputs(root: Path, data: Path, recordings: int, frames: int) -> list[Path]:
    scenes = sorted((data / "mosd").glob("learn*.pcd"))
    if not scenes:
        raise SystemExit(f"no mOSD scenes under {data / 'mosd'}")
    folders = []
    for i in range(recordings):
        folder = root / f"mosd{i}"
        folder.mkdir(parents=True)
        for j in range(frames):
            scene = scenes[(i * frames + j) % len(scenes)]
            os.symlink(scene, folder / f"frame_{j:04d}.pcd")
        folders.append(folder)
    return folders


def sim_vga_setup(root: Path, lengths: tuple[int, ...], seed: int = 0) -> tuple[Path, dict[int, dict[str, Path]]]:
    """A model trained on the simulator's paper6 training views (seed 0, the default
    descriptor) and, per length n, the simulated VGA recording of n frames as ``occlude
    simulate`` writes it (the scene drawn with ``seed``): {n: {"PCD folder": folder, "MCAP":
    its run.mcap}}."""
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
    est = LogEuclideanSVC(C=10.0).fit(table.vectors, table.classes)
    save_model(model, est, config, training_set_sha256(table.vectors, table.classes))
    runs = {}
    for n in lengths:
        make_dataset(load_recipe(datasets / "paper6.toml"), seed, root / f"run{n}", steps=n,
                     sensor_overrides={"width": 640, "height": 480}, mcap=True)
        runs[n] = {"PCD folder": root / f"run{n}", "MCAP": root / f"run{n}" / "run.mcap"}
    return model, runs


def sim_vga_throughput(args: argparse.Namespace) -> None:
    """One local worker on simulated VGA recordings: start-up and frames/s apart (module doc)."""
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        root = Path(tmp)
        model, runs = sim_vga_setup(root, (args.short, args.frames), args.seed)
        batch = BatchConfig(model_path=os.fspath(model), segment={})
        cpu_sets = [(args.cpu,)] + ([] if args.second_cpu is None else [(args.cpu, args.second_cpu)])
        rows = []
        # The short and long runs of both inputs in turn, run after run, so that a slow phase of
        # the machine falls on both runs of a pair: frames/s comes from each pair's difference
        # (the median over the pairs), not from two medians taken minutes apart.
        seconds: dict[tuple[str, tuple[int, ...], int], list[float]] = {}
        for run in range(args.runs):
            for kind in ("PCD folder", "MCAP"):
                for cpus in cpu_sets:
                    os.sched_setaffinity(0, set(cpus))  # the worker process inherits it
                    for n in (args.short, args.frames) if run % 2 == 0 else (args.frames, args.short):
                        out = root / f"out-{kind.replace(' ', '_')}-{len(cpus)}-{n}-{run}"
                        t = time.perf_counter()
                        summary = run_batch([runs[n][kind]], out, batch, LocalPoolBackend(1))
                        seconds.setdefault((kind, cpus, n), []).append(time.perf_counter() - t)
                        if not summary.ok or summary.frames != n:
                            raise SystemExit(f"batch failed: {summary.failures}")
        for kind in ("PCD folder", "MCAP"):
            for cpus in cpu_sets:
                short, long = seconds[(kind, cpus, args.short)], seconds[(kind, cpus, args.frames)]
                per_frame = statistics.median((b - a) / (args.frames - args.short) for a, b in zip(short, long, strict=True))
                startup = statistics.median(a - args.short * per_frame for a in short)
                rates = sorted((args.frames - args.short) / (b - a) for a, b in zip(short, long, strict=True))
                reading = "in turn" if len(cpus) == 1 else "ahead"
                rows.append([kind, ",".join(map(str, cpus)), reading, args.short, round(statistics.median(short), 2),
                             args.frames, round(statistics.median(long), 2), round(1000 * per_frame, 1),
                             round(1 / per_frame, 1), f"{rates[0]:.1f}-{rates[-1]:.1f}", round(startup, 2)])
        print(f"one local worker on the CPUs listed; simulated paper6 at 640 x 480, seed {args.seed}; "
              f"{args.runs} interleaved pairs of runs, medians")
        print(format_table(["recording", "CPUs", "frames read", "frames", "s", "frames", "s", "ms/frame",
                            "frames/s once started", "range over pairs", "start-up s"], rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", choices=("synthetic", "mosd", "sim-vga"), default="synthetic")
    parser.add_argument("--short", type=int, default=24, help="sim-vga: frames of the short recording")
    parser.add_argument("--cpu", type=int, default=0, help="sim-vga: the one CPU to pin to")
    parser.add_argument("--seed", type=int, default=0,
                        help="sim-vga: the seed of the recording's scene (other objects, another cluster)")
    parser.add_argument("--second-cpu", type=int, default=None,
                        help="sim-vga: also run each pair on --cpu and this CPU (frames read ahead)")
    parser.add_argument("--recordings", type=int, default=6)
    parser.add_argument("--frames", type=int, default=4, help="frames per recording")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster row")
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data")
    args = parser.parse_args()
    if args.inputs == "sim-vga":
        args.frames = args.frames if args.frames != 4 else 120
        sim_vga_throughput(args)
        return

    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        root = Path(tmp)
        model = root / "model.npz"
        synthetic.train_synthetic_model(model, seed=0, n_scenes=6)
        if args.inputs == "synthetic":
            inputs = synthetic_inputs(root / "runs", args.recordings, args.frames)
            segment = synthetic.synthetic_segment_params()
        else:
            inputs = mosd_inputs(root / "runs", args.data, args.recordings, args.frames)
            segment = {"min_range_m": 0.0, "max_range_m": 2.0}  # tabletop scenes, 0.6-1.5 m away
        config = BatchConfig(model_path=os.fspath(model), segment=segment)
        backends = [("local pool", 1, lambda: LocalPoolBackend(1)), ("local pool", 2, lambda: LocalPoolBackend(2))]
        if not args.no_dask:
            backends.append(("dask LocalCluster", 2, lambda: DaskBackend(workers=2)))
        rows = []
        baseline = None
        for name, workers, make in backends:
            times, frames = [], 0
            for run in range(args.runs):
                out = root / f"out-{name.replace(' ', '_')}-{workers}-{run}"
                t = time.perf_counter()
                summary = run_batch(inputs, out, config, make())
                times.append(time.perf_counter() - t)
                if not summary.ok:
                    raise SystemExit(f"batch failed: {summary.failures}")
                frames = summary.frames
            median = statistics.median(times)
            fps = frames / median
            baseline = baseline or fps
            rows.append([name, workers, frames, round(median, 2), round(fps, 2), round(fps / baseline, 2)])
        print(f"inputs: {args.inputs}, {args.recordings} recordings x {args.frames} frames; "
              f"median of {args.runs} runs; cores: {os.cpu_count()}")
        print(format_table(["backend", "workers", "frames", "seconds", "frames/s", "vs 1 worker"], rows))


if __name__ == "__main__":
    main()

"""Old code against new in one process: ``occlude batch``'s per-frame CPU time, or
``classify_frame``'s, of the working tree against a git revision, interleaved.

On a shared machine the same code varies by 10-20 % from one process to the next, more than
most single changes gain; within one process, runs of the two versions taken in turn see the
same load, and the median of their per-pair ratios resolves a few per cent. The baseline is
exported from git (``git archive``) into a temporary folder as a package renamed
``occlusion_cli_baseline`` (every ``occlusion_cli`` name in its sources rewritten), its
compiled kernels built there, and both versions imported side by side.

- ``batch`` (default): one whole ``run_batch`` of each (serial backend) over the recording
  (the 120-frame simulated VGA recording of ``batch_frame_costs.py`` unless ``--recording``
  and ``--model`` name others), whose tables are compared byte for byte; then ``--pairs`` runs
  of both versions' chains side by side, frame by frame (read, classify, rows, tracking; the
  order swapped every frame), CPU ms a frame.
- ``classify``: ``classify_frame`` on each of ``--frame`` (PCD files) with the default segmentation
  parameters (the 0.8-3.5 m range crop; ``pipeline.py`` crops tabletop frames at 0-3.5 m), CPU ms.

    python benchmarks/ab_revisions.py [--baseline HEAD] [--pairs 6] [--cpu 0] [--frames 120]
    python benchmarks/ab_revisions.py classify --frame a.pcd --frame b.pcd [--model M]
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "occlusion_cli_baseline"


def export_baseline(revision: str, into: Path) -> None:
    """The package at ``revision`` under ``into`` as :data:`BASELINE`, compiled."""
    into.mkdir(parents=True, exist_ok=True)
    archive = into / "baseline.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", "-o", str(archive), revision,
                    "occlusion_cli", "setup.py"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into, filter="data")
    archive.unlink()
    (into / "occlusion_cli").rename(into / BASELINE)
    pattern = re.compile(r"\bocclusion_cli\b")
    for path in [into / "setup.py", *(into / BASELINE).rglob("*.py")]:
        path.write_text(pattern.sub(BASELINE, path.read_text()))
    for stale in (into / BASELINE / "_kernels").glob("*.so"):
        stale.unlink()
    subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=into, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _batch_run(package: str, recording: Path, model: Path, out: Path) -> tuple[float, int]:
    backends = importlib.import_module(f"{package}.batch.backends")
    runner = importlib.import_module(f"{package}.batch.runner")
    config = runner.BatchConfig(model_path=os.fspath(model), segment={})
    start = time.process_time()
    summary = runner.run_batch([recording], out, config, backends.SerialBackend())
    seconds = time.process_time() - start
    if not summary.ok:
        raise SystemExit(f"{package}: batch failed: {summary.failures}")
    return seconds, summary.frames


class _Chain:
    """One version's batch chain over a recording, a frame at a time: read, ``classify_frame``,
    the segments' rows, tracking and fusion (what ``process_recording`` does per frame; the
    Parquet tables at the end are left out)."""

    def __init__(self, package: str, recording: Path, model_path: Path) -> None:
        frames = importlib.import_module(f"{package}.io.frames")
        self.chain = importlib.import_module(f"{package}.batch.chain")
        self.pipeline = importlib.import_module(f"{package}.pipeline")
        recording_mod = importlib.import_module(f"{package}.track.recording")
        self.model = self.chain._load_model(os.fspath(model_path), "")
        self.params = self.chain.segment_params({"segment": {}})
        self.fuser = recording_mod.RecordingTracker([str(c) for c in self.model.classes],
                                                    recording_mod.FusionSettings(), model=self.model)
        self.frames = iter(frames.iter_frames(recording))
        self.index = 0
        # the segments' rows: dicts before revision 'batch: segments table kept as columns', columns after
        self.segments = None
        if not hasattr(self.chain, "_segment_rows"):
            columns = importlib.import_module(f"{package}.batch.columns")
            self.segments = columns.SegmentColumns(self.model.classes, self.model.descriptor.min_points)

    def step(self) -> float | None:
        """CPU seconds of the next frame, None at the end."""
        start = time.process_time()
        cloud = next(self.frames, None)
        if cloud is None:
            return None
        found = self.pipeline.classify_frame(cloud, self.model, self.params)
        if self.segments is None:
            self.chain._segment_rows(self.index, cloud, found, self.model.descriptor.min_points)
            self.fuser.add(self.index, cloud, found)
        else:
            observed, assigned = self.fuser.add(self.index, cloud, found)
            self.segments.add_frame(self.index, cloud, found,
                                    {o.segment_id: o.completeness for o in observed.observations}, assigned)
        self.index += 1
        return time.process_time() - start


def _tables(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in out.glob("recordings/*/*.parquet")}


def _classify_run(package: str, clouds: list, model_path: Path) -> list[float]:
    pipeline = importlib.import_module(f"{package}.pipeline")
    chain = importlib.import_module(f"{package}.batch.chain")
    model = chain._load_model(os.fspath(model_path), "")
    params = chain.segment_params({"segment": {}})
    times = []
    for cloud in clouds:
        start = time.process_time()
        pipeline.classify_frame(cloud, model, params)
        times.append(1000 * (time.process_time() - start))
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", nargs="?", choices=("batch", "classify"), default="batch")
    parser.add_argument("--baseline", default="HEAD", help="git revision to compare the working tree against")
    parser.add_argument("--pairs", type=int, default=6)
    parser.add_argument("--cpu", type=int, default=0)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--recording", type=Path, help="a recording for batch (needs --model)")
    parser.add_argument("--frame", type=Path, action="append", help="a PCD frame for classify (repeatable)")
    parser.add_argument("--model", type=Path)
    args = parser.parse_args()
    os.sched_setaffinity(0, {args.cpu})
    sys.path.insert(0, str(ROOT))
    from occlusion_cli.batch.backends import limit_threads
    from occlusion_cli.runtime import keep_freed_memory

    limit_threads()
    keep_freed_memory()
    with tempfile.TemporaryDirectory(prefix="ab-revisions-") as tmp:
        root = Path(tmp)
        export_baseline(args.baseline, root / "baseline")
        sys.path.insert(0, str(root / "baseline"))
        packages = {"baseline": BASELINE, "working tree": "occlusion_cli"}
        if args.mode == "batch":
            if args.recording is not None:
                if args.model is None:
                    raise SystemExit("--recording needs --model")
                recording, model = args.recording, args.model
            else:
                sys.path.insert(0, str(ROOT / "benchmarks"))
                from batch_frame_costs import _make_inputs

                recordings, model = _make_inputs(root, args.frames)
                recording = recordings[0]
            whole: dict[str, float] = {}
            for name, package in packages.items():  # whole runs: warms both, and their tables are compared
                seconds, frames = _batch_run(package, recording, model, root / f"whole-{package}")
                whole[name] = 1000 * seconds / frames
            tables = {name: _tables(root / f"whole-{package}") for name, package in packages.items()}
            same = tables["baseline"] == tables["working tree"]
            # then both chains side by side, frame by frame, the order swapped every frame
            totals: dict[str, list[float]] = {name: [] for name in packages}
            ratios = []
            for run in range(args.pairs):
                chains = {name: _Chain(package, recording, model) for name, package in packages.items()}
                spent = {name: 0.0 for name in packages}
                frame = 0
                while True:
                    order = list(chains) if (frame + run) % 2 == 0 else list(chains)[::-1]
                    step = {name: chains[name].step() for name in order}
                    if any(v is None for v in step.values()):
                        break
                    for name, seconds in step.items():
                        spent[name] += seconds  # type: ignore[operator]
                    frame += 1
                for name in packages:
                    totals[name].append(1000 * spent[name] / frame)
                ratios.append(spent["working tree"] / spent["baseline"])
            print(f"batch chain, {recording} ({frame} frames), CPU ms a frame, pinned to CPU {args.cpu}")
            print(f"  whole run_batch, one each: baseline {whole['baseline']:.1f}, working tree {whole['working tree']:.1f}; "
                  f"tables byte for byte the same: {same}")
            print(f"  chains frame by frame, {args.pairs} runs: baseline median {statistics.median(totals['baseline']):.1f} "
                  f"({min(totals['baseline']):.1f}-{max(totals['baseline']):.1f}), working tree "
                  f"{statistics.median(totals['working tree']):.1f} ({min(totals['working tree']):.1f}-"
                  f"{max(totals['working tree']):.1f})")
            print(f"  ratio (working tree / baseline) per run: median {statistics.median(ratios):.3f} "
                  f"({min(ratios):.3f}-{max(ratios):.3f})")
        else:
            if not args.frame or args.model is None:
                raise SystemExit("classify needs --frame (one or more) and --model")
            clouds = {}  # each version classifies the clouds its own reader made
            for name, package in packages.items():
                frames = importlib.import_module(f"{package}.io.frames")
                clouds[name] = [cloud for path in args.frame for cloud in frames.iter_frames(path)]
                _classify_run(package, clouds[name], args.model)
            names = [f"{path.name}" for path in args.frame for _ in frames.iter_frames(path)]
            times: dict[str, list[list[float]]] = {name: [] for name in packages}
            for pair in range(args.pairs):
                order = list(packages.items()) if pair % 2 == 0 else list(packages.items())[::-1]
                for name, package in order:
                    times[name].append(_classify_run(package, clouds[name], args.model))
            print(f"classify_frame, CPU ms, {args.pairs} interleaved pairs, pinned to CPU {args.cpu}")
            for k, frame_name in enumerate(names):
                old = [run[k] for run in times["baseline"]]
                new = [run[k] for run in times["working tree"]]
                ratio = statistics.median(n / o for n, o in zip(new, old, strict=True))
                print(f"  {frame_name}: baseline {statistics.median(old):.1f}, working tree {statistics.median(new):.1f}, "
                      f"ratio per pair {ratio:.3f}")


if __name__ == "__main__":
    main()

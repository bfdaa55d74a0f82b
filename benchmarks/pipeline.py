"""One frame to classified segments: occlude's classify_frame against a plain Open3D script,
per stage and end to end, in the same process, pinned to one CPU.

Both start from a frame in memory (reading is timed apart) and do the same job:

- occlude: ``pipeline.classify_frame`` with its defaults (range crop, lean RANSAC plane and
  the support rule, ``auto`` segmentation = crease on depth-camera images, grid-radius normals
  only at the segments' pixels, the default descriptor of ``occlude train``
  (normals+xyz,normals) + batched matrix log, the model's own RBF decision and Platt
  probabilities); and the exact path (full RANSAC, PCL-semantics ``euclidean``, radius-0.03 m
  normals) as reference, and classify_frame with every registered segmentation method.
- Open3D: crop (axis-aligned box on z), ``segment_plane(0.015, 3, 1000)``,
  ``cluster_dbscan(0.02, 1)`` (PCL's Euclidean partition), hybrid normals (0.03 m, 30),
  oriented to the camera, covariance of (x y z r g b nx ny nz) per cluster of >= 100 points,
  matrix log by eigh, scikit-learn ``SVC.predict``.

The process keeps freed memory for reuse as the ``occlude`` command does
(:func:`occlusion_cli.runtime.keep_freed_memory`; both sides share the process), and BLAS
runs one thread, as in a batch worker (OpenBLAS starts a thread per CPU when numpy loads,
before the pinning; the header line reports the pools).

Frames: the PCL VGA frames, mOSD scenes, one simulated VGA frame (paper6, seed 0) and a lidar
frame (unorganized: occlude takes its spatial-index path there). The two sides run
interleaved, run after run, so machine load hits both alike; medians of ``--runs``; CPU time
(``time.process_time``, all threads) beside wall time. The ratio is Open3D / occlude (> 1:
occlude is faster). Peak memory: each side in a child process of its own, ``ru_maxrss``.

    python benchmarks/pipeline.py [--runs 7] [--cpu 0] [--data ../shared/data] [--exact-runs 0] [--frames a,b]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import numpy as np  # noqa: E402

FRAMES = [
    "pcl/milk_cartoon_all_small_clorox.pcd",
    "pcl/office1.pcd",
    "pcl/frame_20121214T142255.814212.pcd",
    "mosd/learn0.pcd",
    "mosd/learn20.pcd",
    "mosd/learn33.pcd",
    "mosd/learn44.pcd",
    "sim:paper6 seed 0 640x480",
    "lidar/hesai_pandar64.pcd",
]
# Model training scenes (not in FRAMES): boxes and cylinders of mOSD.
TRAIN_SCENES = [(1, "box"), (3, "box"), (6, "box"), (9, "box"), (34, "cylinder"), (36, "cylinder"),
                (39, "cylinder"), (42, "cylinder")]
PLANE_M, TOLERANCE_M, RADIUS_M, KNN = 0.015, 0.02, 0.03, 30
MIN_POINTS = 100


def segment_params(rel: str, method: str | None = None, exact: bool = False) -> Any:
    from occlusion_cli.segment import SegmentParams

    # tabletop frames are closer than the Xtion's 0.8 m; the lidar's z is height, not depth
    max_range = 100.0 if rel.startswith("lidar/") else 3.5
    kwargs: dict[str, Any] = dict(min_range_m=0.0, max_range_m=max_range)
    if exact:
        kwargs.update(method="euclidean", plane_method="ransac")
    elif method:
        kwargs.update(method=method)
    return SegmentParams(**kwargs)


def load_frame(rel: str, data: Path, tmp: Path) -> Any:
    from occlusion_cli.io.pcd import read_pcd

    if rel.startswith("sim:"):
        from occlusion_cli.sim.recipe import load_recipe, make_dataset

        out = tmp / "sim"
        make_dataset(load_recipe(HERE.parent / "datasets" / "paper6.toml"), 0, out, steps=1,
                     sensor_overrides={"width": 640, "height": 480})
        return read_pcd(sorted(out.glob("frame_*.pcd"))[0])
    return read_pcd(data / rel)


def train_models(data: Path, tmp: Path) -> dict[str, Any]:
    """occlude models (default descriptor, and radius normals for the exact path) and the
    Open3D script's SVC, all trained on the same mOSD objects."""
    from occlusion_cli.cli.options import DEFAULT_FEATURES  # occlude train's default descriptor
    from occlusion_cli.features.covariance import DescriptorConfig
    from occlusion_cli.features.normals import NormalParams
    from occlusion_cli.learn.dataset import load_dataset
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import TrainedModel

    lines = ['object_labels = "mosd"']
    for scene, cls in TRAIN_SCENES:
        lines += ["[[scene]]", f'file = "{data / "mosd" / f"learn{scene}.pcd"}"', f'class = "{cls}"']
    manifest = tmp / "train.toml"
    manifest.write_text("\n".join(lines) + "\n")
    from sklearn.svm import SVC

    models = {}
    # frames without colour (the lidar) get models of the geometric features
    # occlude: the descriptor `occlude train` makes by default (it needs no colour); the
    # Open3D script: the paper's covariance of every feature the frame has
    for features, suffix in (("xyz,rgb,normals", ""), ("xyz,normals", "-xyz")):
        for name, config in (("default", DescriptorConfig(features=DEFAULT_FEATURES)),
                             ("exact", DescriptorConfig(features=DEFAULT_FEATURES,
                                                        normals=NormalParams(method="radius")))):
            table = load_dataset(manifest, config)
            est = LogEuclideanSVC(C=10.0, block_sizes=config.block_lengths).fit(table.vectors, table.classes)
            models[name + suffix] = TrainedModel(estimator=est, descriptor=config, training_set={}, versions={})
        hybrid = DescriptorConfig(features=features, normals=NormalParams(method="hybrid", radius_m=RADIUS_M, k=KNN))
        table = load_dataset(manifest, hybrid)
        models["open3d" + suffix] = SVC(kernel="rbf", C=10.0, gamma="scale").fit(table.vectors, table.classes)
    return models


def models_for(models: dict[str, Any], cloud: Any) -> dict[str, Any]:
    """The models a frame is classified with: all nine features, or x y z + normals without colour."""
    suffix = "" if cloud.colors is not None else "-xyz"
    return {name: models[name + suffix] for name in ("default", "exact", "open3d")}


def occlude_run(cloud: Any, model: Any, params: Any) -> dict[str, float]:
    """classify_frame end to end, then its stages again one by one (CPU ms)."""
    from occlusion_cli.features.covariance import describe_segmentation
    from occlusion_cli.pipeline import classify_frame
    from occlusion_cli.segment import segment_cloud

    w, c = time.perf_counter(), time.process_time()
    result = classify_frame(cloud, model, params)
    out = {"wall": time.perf_counter() - w, "cpu": time.process_time() - c, "segments": len(result.ids)}
    c = time.process_time()
    seg = segment_cloud(cloud, params)
    out["segment"] = time.process_time() - c
    for stage in ("crop", "plane", "cluster"):
        out[stage] = seg.timings_s[stage]  # wall: the pipeline times its own stages so
    c = time.process_time()
    _, vectors = describe_segmentation(cloud, seg, model.descriptor)
    out["describe"] = time.process_time() - c
    c = time.process_time()
    if len(vectors):
        model.estimator.predict(vectors)
        model.estimator.predict_proba(vectors)
    out["predict"] = time.process_time() - c
    return out


def open3d_run(cloud: Any, svc: Any, rel: str) -> dict[str, float]:
    """The plain Open3D script, from the frame in memory (CPU and wall seconds per stage)."""
    import open3d as o3d

    out: dict[str, float] = {}
    w0, c0 = time.perf_counter(), time.process_time()

    def lap(name: str, since: list[float]) -> None:
        now = [time.perf_counter(), time.process_time()]
        out[name] = now[1] - since[1]
        since[:] = now

    since = [w0, c0]
    finite = np.all(np.isfinite(cloud.points), axis=1)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points[finite].astype(np.float64)))
    if cloud.colors is not None:
        pc.colors = o3d.utility.Vector3dVector(cloud.colors[finite] / 255.0)
    max_z = 100.0 if rel.startswith("lidar/") else 3.5
    pc = pc.crop(o3d.geometry.AxisAlignedBoundingBox([-1e6, -1e6, 0.0], [1e6, 1e6, max_z]))
    lap("crop", since)
    _, inliers = pc.segment_plane(PLANE_M, 3, 1000)
    pc = pc.select_by_index(inliers, invert=True)
    lap("plane", since)
    labels = np.asarray(pc.cluster_dbscan(TOLERANCE_M, 1, print_progress=False))
    lap("cluster", since)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(RADIUS_M, KNN))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    pts, nrm = np.asarray(pc.points), np.asarray(pc.normals)
    feats = np.hstack([pts, np.asarray(pc.colors) * 255.0, nrm]) if pc.has_colors() else np.hstack([pts, nrm])
    d = feats.shape[1]
    vectors = []
    counts = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.zeros(0, int)
    iu = np.triu_indices(d)
    scale = np.where(iu[0] == iu[1], 1.0, np.sqrt(2.0))
    for k in np.flatnonzero(counts >= MIN_POINTS):
        cov = np.cov(feats[labels == k].T) + np.eye(d) * 1e-9
        vals, vecs = np.linalg.eigh(cov)
        log = (vecs * np.log(np.maximum(vals, 1e-12))) @ vecs.T
        vectors.append(log[iu] * scale)
    lap("describe", since)
    if vectors:
        svc.predict(np.array(vectors))
    lap("predict", since)
    out["wall"] = time.perf_counter() - w0
    out["cpu"] = time.process_time() - c0
    out["segments"] = len(vectors)
    return out


def pinning_check() -> dict[str, Any]:
    """Whether open3d is really held to one CPU: CPU time / wall time of a multi-threaded
    open3d call (normals of 300k points); about 1.0 when bound, up to the core count if not."""
    import open3d as o3d

    rng = np.random.default_rng(0)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.random((300_000, 3))))
    w, c = time.perf_counter(), time.process_time()
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    from threadpoolctl import threadpool_info

    return {"affinity": sorted(os.sched_getaffinity(0)), "open3d_cpu_per_wall": round((time.process_time() - c) / (time.perf_counter() - w), 2),
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "(unset)"), "open3d": o3d.__version__,
            "blas_threads": {p.get("internal_api"): p.get("num_threads") for p in threadpool_info()}}


def save_models(models: dict[str, Any], folder: Path) -> None:
    """The trained models as files for the memory children (which must not train: training
    with radius normals would set their peak)."""
    import pickle

    from occlusion_cli.learn.modelfile import save_model

    for name, model in models.items():
        if name.startswith("open3d"):  # a benchmark's own scikit-learn object, not a user file
            (folder / f"{name}.pkl").write_bytes(pickle.dumps(model))
        else:
            save_model(folder / f"{name}.npz", model.estimator, model.descriptor, "benchmark")


def load_models(folder: Path) -> dict[str, Any]:
    import pickle

    from occlusion_cli.learn.modelfile import load_model

    models: dict[str, Any] = {p.stem: load_model(p) for p in folder.glob("*.npz")}
    models.update({p.stem: pickle.loads(p.read_bytes()) for p in folder.glob("*.pkl")})
    return models


def memory_child(side: str, data: Path, frames: list[str], model_dir: Path) -> None:
    """Child mode: one run of every frame by one side; prints its peak RSS (MB) and what it
    had before the first frame (imports, models, frames)."""
    with tempfile.TemporaryDirectory() as tmp:
        models = load_models(model_dir)
        clouds = [(rel, load_frame(rel, data, Path(tmp))) for rel in frames]
        import open3d  # noqa: F401  (both sides pay the same imports)
        import sklearn.svm  # noqa: F401

        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        for rel, cloud in clouds:
            mine = models_for(models, cloud)
            if side == "occlude":
                from occlusion_cli.pipeline import classify_frame

                classify_frame(cloud, mine["default"], segment_params(rel))
            else:
                open3d_run(cloud, mine["open3d"], rel)
        after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"before_mb": before, "peak_mb": after}))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--exact-runs", type=int, default=3, help="runs of the exact path (0 skips it)")
    parser.add_argument("--cpu", type=int, default=0, help="the one CPU to pin to")
    parser.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    parser.add_argument("--frames", default=",".join(FRAMES))
    parser.add_argument("--memory-only", action="store_true", help="only the peak-memory line")
    parser.add_argument("--memory-child", choices=["occlude", "open3d"], help=argparse.SUPPRESS)
    parser.add_argument("--model-dir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    os.sched_setaffinity(0, {args.cpu})
    # numpy is loaded already (above), and OpenBLAS started its thread pool for every CPU: one
    # thread for BLAS (both sides), so that nothing runs on the other CPU
    from occlusion_cli.batch.backends import limit_threads

    limit_threads()
    from occlusion_cli.runtime import keep_freed_memory

    # as the occlude command does for itself (and each batch worker): both sides run with it
    keep_freed_memory()
    asked = [f for f in args.frames.split(",") if f]
    frames = [f for f in asked if f.startswith("sim:") or (args.data / f).exists()]
    missing = [f for f in asked if f not in frames]
    if missing and not args.memory_child:
        print(f"not under {args.data}, skipped: {', '.join(missing)} (names as in --frames' default)", file=sys.stderr)
    if not frames:
        parser.error(f"no frame to measure (--frames names paths under --data, e.g. {FRAMES[0]})")
    if args.memory_child:
        memory_child(args.memory_child, args.data, frames, args.model_dir)
        return 0

    from occlusion_cli.cli.output import format_table
    from occlusion_cli.io.pcd import read_pcd
    from occlusion_cli.pipeline import classify_frame
    from occlusion_cli.segment.methods import get_method, method_names

    rows, stage_rows, method_rows = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        models = train_models(args.data, Path(tmp))
        model_dir = Path(tmp) / "models"
        model_dir.mkdir()
        save_models(models, model_dir)
        memory = {}
        for side in ("occlude", "open3d"):
            child = subprocess.run([sys.executable, __file__, "--memory-child", side, "--cpu", str(args.cpu),
                                    "--data", str(args.data), "--frames", ",".join(frames),
                                    "--model-dir", str(model_dir)], capture_output=True, text=True, check=True)
            memory[side] = json.loads(child.stdout.strip().splitlines()[-1])
        memory_line = ("Peak resident memory of a process classifying every frame once (MB): " + "; ".join(
            f"{k}: {v['peak_mb']:.0f} ({v['peak_mb'] - v['before_mb']:.0f} above its imports, models and frames)"
            for k, v in memory.items()))
        if args.memory_only:
            print(memory_line)
            return 0
        check = pinning_check()
        for rel in frames:
            cloud = load_frame(rel, args.data, Path(tmp))
            read_ours = read_theirs = float("nan")
            if not rel.startswith("sim:"):
                import open3d as o3d

                ours, theirs = [], []
                for _ in range(3):
                    c = time.process_time()
                    read_pcd(args.data / rel)
                    ours.append(time.process_time() - c)
                    c = time.process_time()
                    o3d.io.read_point_cloud(str(args.data / rel))
                    theirs.append(time.process_time() - c)
                read_ours, read_theirs = statistics.median(ours), statistics.median(theirs)
            params = segment_params(rel)
            mine = models_for(models, cloud)
            occlude_run(cloud, mine["default"], params)  # warm up both
            open3d_run(cloud, mine["open3d"], rel)
            a: list[dict[str, float]] = []
            b: list[dict[str, float]] = []
            for _ in range(args.runs):  # interleaved
                a.append(occlude_run(cloud, mine["default"], params))
                b.append(open3d_run(cloud, mine["open3d"], rel))

            def med(runs: list[dict[str, float]], key: str) -> float:
                return 1000 * statistics.median(r[key] for r in runs)

            exact = float("nan")
            if args.exact_runs > 0:
                exact_params = segment_params(rel, exact=True)
                times = []
                for _ in range(args.exact_runs):
                    c = time.process_time()
                    classify_frame(cloud, mine["exact"], exact_params)
                    times.append(time.process_time() - c)
                exact = 1000 * statistics.median(times)
            name = Path(rel).stem[:24] if not rel.startswith("sim:") else rel[4:]
            kind = f"{cloud.shape[1]}x{cloud.shape[0]}" if cloud.shape else f"{len(cloud)} pts"
            rows.append([name, kind, int(a[-1]["segments"]), int(b[-1]["segments"]),
                         round(med(a, "cpu"), 1), round(med(a, "wall"), 1), round(med(b, "cpu"), 1),
                         round(med(b, "wall"), 1), round(med(b, "cpu") / med(a, "cpu"), 1),
                         round(med(b, "wall") / med(a, "wall"), 1), round(exact, 0),
                         round(1000 * read_ours, 1), round(1000 * read_theirs, 1)])
            stage_rows.append([name, *(round(med(a, s), 1) for s in ("crop", "plane", "cluster")),
                               round(med(a, "segment"), 1), round(med(a, "describe"), 1), round(med(a, "predict"), 2),
                               *(round(med(b, s), 1) for s in ("crop", "plane", "cluster", "describe", "predict"))])
            for method in method_names():
                if get_method(method).organized_only and cloud.shape is None:
                    continue
                p = segment_params(rel, method=method)
                times = []
                for _ in range(max(3, args.runs // 2)):
                    c = time.process_time()
                    classify_frame(cloud, mine["default"], p)
                    times.append(time.process_time() - c)
                method_rows.append([name, method, round(1000 * statistics.median(times), 1)])
            print(f"done {rel}: {rows[-1]} {stage_rows[-1]} {method_rows[-2:]}", file=sys.stderr, flush=True)

    print(f"pinned to CPU {args.cpu}; {json.dumps(check)}; median of {args.runs} interleaved runs "
          f"(exact path: {args.exact_runs}); ms")
    print("\nEnd to end, frame in memory -> class + probability per segment (ratio = Open3D / occlude)")
    print(format_table(["frame", "size", "segments", "o3d segs", "occlude cpu", "occlude wall", "open3d cpu",
                        "open3d wall", "ratio cpu", "ratio wall", "exact path cpu", "read occlude",
                        "read open3d"], rows))
    print("\nStages: occlude crop/plane/cluster are wall ms inside segment_cloud; the rest CPU ms")
    print(format_table(["frame", "crop", "plane", "cluster", "segment", "describe", "predict", "o3d crop",
                        "o3d plane", "o3d cluster", "o3d describe", "o3d predict"], stage_rows))
    print("\nEnd to end (CPU ms) with each registered segmentation method")
    print(format_table(["frame", "method", "cpu"], method_rows))
    print("\n" + memory_line)
    return 0


if __name__ == "__main__":
    sys.exit(main())

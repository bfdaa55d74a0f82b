"""The end-to-end experiment behind `make demo`: does circling the cluster help recognition?

From nothing: simulate isolated training views of the paper's six classes, train the
covariance SVM on them, simulate the robot circling an unseen cluster of new instances
(driven by the aiming-point law, fed by what its camera sees), then read the recorded frames
back from disk as any real log and segment + classify every frame. Each segment is scored
against the simulator's ground truth (the instance most of its points belong to), and each
object's class probabilities are fused over the views in which it was segmented, to compare
"one viewpoint" with "the robot moved around the objects". A control run holds the robot at
its start pose for as many frames (new sensor noise each frame), so that the gain of moving is
not confused with the gain of simply having more frames.

The function returns the numbers and writes files; it prints nothing (the CLI does).
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import logging
import math
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.errors import DatasetError, InputError
from occlusion_cli.io.atomic import atomic_write_text
from occlusion_cli.io.text import csv_text, to_json

log = logging.getLogger(__name__)

DEFAULT_RECIPES = Path(__file__).resolve().parent.parent / "datasets"
# Geometry only: every simulated instance draws its own colours, so colour does not carry
# over to unseen instances (docs/simulator.md; FINDINGS.md saw the same on real mOSD objects).
DEMO_FEATURES = ("x", "y", "z", "nx", "ny", "nz")
# A segment counts toward an object when at least this share of its points are that object's.
MIN_PURITY = 0.5


@dataclasses.dataclass(frozen=True)
class DemoSettings:
    """What the demo simulates and how it classifies (all defaults give `make demo`)."""

    seed: int = 0
    recipes_dir: Path = DEFAULT_RECIPES
    train_recipe: str = "paper6_train"
    run_recipe: str = "paper6"
    steps: int | None = None  # None: the recipe's number of frames
    svm_c: float = 10.0
    features: tuple[str, ...] = DEMO_FEATURES


@dataclasses.dataclass
class FrameScore:
    frame: int
    stamp_ns: int
    angle_deg: float  # robot bearing swept about the cluster centre since frame 0
    objects_visible: int  # ground-truth objects with >= 1 valid point in the frame
    segments: int
    segments_correct: int
    objects_named: int  # objects with a segment (purity >= MIN_PURITY) of the right class
    objects_fused: int = 0  # objects named correctly by fusing frames 0..this one

    @property
    def accuracy(self) -> float:
        return self.segments_correct / self.segments if self.segments else float("nan")


def _recipe(settings: DemoSettings, name: str) -> Path:
    path = settings.recipes_dir / f"{name}.toml"
    if not path.is_file():
        raise InputError(path, "demo recipe not found (run from a clone of the repository, or pass --recipes)")
    return path


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def run_demo(
    out_dir: str | Path,
    settings: DemoSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the experiment into ``out_dir``; return the summary (also written as summary.json).

    Writes ``train/`` (training views), ``model.npz``, ``run/`` (the simulated recording),
    ``static/`` (the control: as many frames from the start pose), ``per_frame.csv``,
    ``summary.json`` and ``figures/*.png``.
    """
    from occlusion_cli.features.covariance import DescriptorConfig
    from occlusion_cli.learn.dataset import load_segment_folders
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import load_model, save_model, training_set_sha256
    from occlusion_cli.segment import SegmentParams
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    settings = settings or DemoSettings()
    say = progress or (lambda message: None)
    out = Path(out_dir)
    timings: dict[str, float] = {}

    # Both recipes first: a missing or broken one fails before anything is written.
    train_recipe = load_recipe(_recipe(settings, settings.train_recipe))
    run_recipe = load_recipe(_recipe(settings, settings.run_recipe))
    t0 = time.perf_counter()
    say("simulating training views")
    make_dataset(train_recipe, settings.seed, out / "train")
    timings["simulate_training_views_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("training the covariance SVM")
    config = DescriptorConfig(features=settings.features)
    table = load_segment_folders(out / "train", config)
    try:
        model = LogEuclideanSVC(C=settings.svm_c, probability=True).fit(table.vectors, table.classes)
    except ValueError as exc:  # e.g. too few views of a class for the probability calibration
        raise DatasetError(out / "train", f"cannot train on the simulated views: {exc}") from None
    save_model(out / "model.npz", model, config, training_set_sha256(table.vectors, table.classes),
               class_counts=table.class_counts())
    trained = load_model(out / "model.npz")  # classify through the model file, as a user would
    classes = [str(c) for c in trained.estimator.classes_]
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("simulating the circling run around an unseen cluster")
    run_summary = make_dataset(run_recipe, settings.seed, out / "run", steps=settings.steps)
    timings["simulate_run_s"] = time.perf_counter() - t0

    instances = {int(k): v for k, v in run_summary["instances"].items()}
    poses = _read_csv(out / "run" / "poses.csv")
    center = _cluster_center(out / "run" / "instances.csv")

    t0 = time.perf_counter()
    say(f"segmenting and classifying {len(poses)} frames")
    seg_params = SegmentParams()
    moving = _score_recording(out / "run", poses, trained, classes, instances, seg_params, center)
    timings["classify_s"] = time.perf_counter() - t0

    # The control: as many frames, all from the start pose (independent sensor noise per
    # frame), so that "more frames" and "new viewpoints" are told apart.
    t0 = time.perf_counter()
    say(f"simulating and classifying the control: {len(poses)} frames from the start pose")
    static_summary = make_dataset(_standing_still(run_recipe, poses, out / "static_path.csv"), settings.seed,
                                  out / "static")
    static = _score_recording(out / "static", _read_csv(out / "static" / "poses.csv"), trained, classes,
                              instances, seg_params, center)
    if static_summary["instances"] != run_summary["instances"]:  # same scene, or the control means nothing
        raise InputError(out / "static", "the control run did not simulate the same objects")
    timings["static_control_s"] = time.perf_counter() - t0

    frames, views, aim_frame = moving.frames, moving.views, moving.aim_frame
    fused = moving.fused(classes)
    objects = [
        {
            "instance_id": i,
            "class": instances[i],
            "named_from_first_view": moving.first_view.get(i, False),
            "views_segmented": moving.views_seen[i],
            "views_named_correctly": moving.views_named[i],
            "fused_class": fused[i],
            "fused_correct": fused[i] == instances[i],
        }
        for i in sorted(instances)
    ]
    static_fused = static.fused(classes)
    n_obj = len(objects)
    segments_total = sum(f.segments for f in frames)
    summary = {
        "seed": settings.seed,
        "classes": classes,
        "frames": len(frames),
        "angle_swept_deg": frames[-1].angle_deg if frames else 0.0,
        "training_segments": len(table),
        "segment_accuracy_over_run": (sum(f.segments_correct for f in frames) / segments_total
                                      if segments_total else None),
        "objects": objects,
        "objects_named_from_first_view": sum(o["named_from_first_view"] for o in objects),
        "objects_named_in_mean_single_view": float(np.mean([f.objects_named for f in frames])) if frames else 0.0,
        "objects_named_in_best_single_view": max((f.objects_named for f in frames), default=0),
        "objects_named_after_fusing_the_circle": sum(bool(o["fused_correct"]) for o in objects),
        "objects_total": n_obj,
        "static_control": {
            "frames": len(static.frames),
            "objects_named_in_mean_single_view": (float(np.mean([f.objects_named for f in static.frames]))
                                                  if static.frames else 0.0),
            "objects_named_after_fusing_all_frames": sum(static_fused[i] == instances[i] for i in instances),
        },
        "visible_fraction": run_summary.get("visible_fraction"),
        "timings_s": {k: round(v, 2) for k, v in timings.items()},
    }
    _write_per_frame(out / "per_frame.csv", frames)
    t0 = time.perf_counter()
    say("drawing figures")
    figures = _figures(out, frames, aim_frame, classes, views, n_obj, static.frames)
    summary["figures"] = [str(p) for p in figures]
    summary["timings_s"]["figures_s"] = round(time.perf_counter() - t0, 2)
    atomic_write_text(out / "summary.json", to_json(summary) + "\n")
    summary["per_frame"] = [dataclasses.asdict(f) | {"accuracy": f.accuracy} for f in frames]
    return summary


@dataclasses.dataclass
class RecordingScore:
    """One recording scored frame by frame against its ground truth (see the module doc)."""

    frames: list[FrameScore]
    fused_log: dict[int, np.ndarray]  # per object: summed log-probabilities of its segments
    views_seen: dict[int, int]  # per object: frames in which it had a segment
    views_named: dict[int, int]  # per object: frames in which one of its segments got its class
    first_view: dict[int, bool]  # per object: named in the first frame
    views: dict[str, dict[str, Any]]  # class views for the figures: "first" and "best" frame
    aim_frame: dict[str, Any] | None  # the first frame the law acted on, for Fig. 5

    def fused(self, classes: list[str]) -> dict[int, str | None]:
        """Per object, the class of its summed log-probabilities (None: never segmented)."""
        return {i: (classes[int(np.argmax(v))] if self.views_seen[i] else None) for i, v in self.fused_log.items()}


def _score_recording(folder: Path, poses: list[dict[str, str]], trained: Any, classes: list[str],
                     instances: dict[int, str], seg_params: Any, center: np.ndarray) -> RecordingScore:
    """Read the recording in ``folder`` back like a real log, classify every frame and score it."""
    from occlusion_cli.io.frames import open_frames
    from occlusion_cli.pipeline import classify_frame

    score = RecordingScore([], {i: np.zeros(len(classes)) for i in instances}, {i: 0 for i in instances},
                           {i: 0 for i in instances}, {}, {}, None)
    bearing0 = None
    with open_frames(folder) as source:  # one cloud in memory at a time (120 frames of 320 x 240 are ~200 MB)
        for row, cloud in _paired(poses, source, folder):
            k = int(row["step"])
            if score.aim_frame is None and row["status"] == "ok":
                score.aim_frame = _aim_figure_data(cloud, row)
            truth = cloud.field("label").astype(np.int64)
            found = classify_frame(cloud, trained, seg_params)
            seg = found.segmentation
            visible = {int(i) for i in np.unique(truth[cloud.finite_mask()]) if i > 0}
            correct = 0
            named: set[int] = set()
            segmented: set[int] = set()  # objects with a segment in this frame (several count once)
            for seg_id, p, cls in zip(found.ids, found.probabilities, found.labels, strict=True):
                owner, purity = _majority(truth[seg.labels == seg_id])
                if owner is None or purity < MIN_PURITY:
                    continue  # floor remnant or a merge of several objects: wrong whatever it says
                if str(cls) == instances[owner]:
                    correct += 1
                    named.add(owner)
                score.fused_log[owner] += np.log(np.clip(p, 1e-6, 1.0))
                segmented.add(owner)
            for owner in segmented:
                score.views_seen[owner] += 1
            for owner in named:
                score.views_named[owner] += 1
            if k == 0:
                score.first_view = {i: i in named for i in instances}
            bearing = math.atan2(float(row["y_m"]) - center[1], float(row["x_m"]) - center[0])
            bearing0 = bearing if bearing0 is None else bearing0
            fused_now = score.fused(list(classes))
            score.frames.append(FrameScore(k, int(row["stamp_ns"]), _swept_deg(score.frames, bearing, bearing0),
                                           len(visible), len(found.ids), correct, len(named),
                                           sum(fused_now[i] == instances[i] for i in instances)))
            if not score.views or len(named) > score.views["best"]["named"]:
                truth_class = np.full(len(cloud), -1, dtype=np.int32)
                for i, name in instances.items():
                    if name in classes:
                        truth_class[truth == i] = classes.index(name)
                assert cloud.shape is not None  # simulated frames are organized
                view = {"named": len(named), "frame": k, "shape": cloud.shape, "predicted": found.point_classes(),
                        "truth": truth_class, "depth": cloud.points[:, 2].astype(np.float64)}
                score.views.setdefault("first", view)
                score.views["best"] = view
    return score


def _standing_still(run_recipe: Any, poses: list[dict[str, str]], path_csv: Path) -> Any:
    """The run recipe with the robot held at the run's start pose for as many frames (its
    ``[run] path`` option), written to ``path_csv``: the same scene, seen from one place."""
    first = poses[0]
    pose = [float(first["x_m"]), float(first["y_m"]), float(first["yaw_rad"])]
    atomic_write_text(path_csv, csv_text(["x_m", "y_m", "yaw_rad"], [pose] * len(poses)))
    tables = {**run_recipe.tables, "run": {**run_recipe.table("run"), "path": str(path_csv.resolve())}}
    tables["run"].pop("steps", None)
    return dataclasses.replace(run_recipe, tables=tables)


def _paired(rows: list[dict[str, str]], clouds: Iterable[Any], folder: Path) -> Iterator[tuple[dict[str, str], Any]]:
    """poses.csv rows with the clouds read back, in order; a count mismatch is an InputError."""
    for row, cloud in itertools.zip_longest(rows, clouds):
        if row is None or cloud is None:
            what = "more frames than" if row is None else "fewer frames than"
            raise InputError(folder, f"{what} the {len(rows)} rows of poses.csv")
        yield row, cloud


def _majority(truth: np.ndarray) -> tuple[int | None, float]:
    """The object (label > 0) most points of a segment belong to, and its share of the segment."""
    objects = truth[truth > 0]
    if len(objects) == 0:
        return None, 0.0
    values, counts = np.unique(objects, return_counts=True)
    best = int(np.argmax(counts))
    return int(values[best]), float(counts[best]) / len(truth)


def _cluster_center(instances_csv: Path) -> np.ndarray:
    rows = _read_csv(instances_csv)
    xs = [float(r["x_m"]) for r in rows]
    ys = [float(r["y_m"]) for r in rows]
    return np.array([np.mean(xs), np.mean(ys)])


def _swept_deg(previous: list[FrameScore], bearing: float, bearing0: float) -> float:
    """Unwrapped bearing change about the cluster centre since the first frame, degrees."""
    if not previous:
        return 0.0
    last = math.radians(previous[-1].angle_deg) + bearing0
    step = math.atan2(math.sin(bearing - last), math.cos(bearing - last))
    return math.degrees(last + step - bearing0)


def _write_per_frame(path: Path, frames: list[FrameScore]) -> None:
    columns = ["frame", "stamp_ns", "angle_deg", "objects_visible", "segments", "segments_correct",
               "accuracy", "objects_named", "objects_fused"]
    rows = [[f.frame, f.stamp_ns, round(f.angle_deg, 2), f.objects_visible, f.segments, f.segments_correct,
             round(f.accuracy, 4), f.objects_named, f.objects_fused] for f in frames]  # a NaN accuracy stays an empty cell
    atomic_write_text(path, csv_text(columns, rows))


def _aim_figure_data(cloud: Any, row: dict[str, str]) -> dict[str, Any]:
    """What Fig. 5 needs from one recorded frame: object points in the world and the law's state."""
    from occlusion_cli.motion.frames import transform_points

    keep = (cloud.field("label") > 0) & cloud.finite_mask()
    if cloud.world_pose is None:
        raise InputError(row["frame"], "no world pose (poses.csv lacks the tx..qw camera pose columns)")
    world = transform_points(cloud.world_pose, cloud.points[keep].astype(np.float64))
    return {
        "frame": row["step"],
        "pose": np.array([float(row["x_m"]), float(row["y_m"]), float(row["yaw_rad"])]),
        "objects_xy": world[:, :2],
        "centroid": np.array([float(row["centroid_x_m"]), float(row["centroid_y_m"])]),
        "aim": np.array([float(row["aim_x_m"]), float(row["aim_y_m"])]),
    }


def _figures(out: Path, frames: list[FrameScore], aim_frame: dict[str, Any] | None, classes: list[str],
             views: dict[str, dict[str, Any]], n_objects: int, static_frames: list[FrameScore]) -> list[Path]:
    from occlusion_cli.viz.classes import (
        plot_class_view,
        plot_fusion_against_frames,
        plot_recognition_along_run,
    )
    from occlusion_cli.viz.topdown import plot_aim

    fig_dir = out / "figures"
    written = []
    if aim_frame is not None:
        path = fig_dir / "fig5_aiming_point.png"
        radius = _law_radius(out, aim_frame["objects_xy"], aim_frame["centroid"])
        plot_aim(path, aim_frame["pose"], aim_frame["objects_xy"], aim_frame["centroid"], radius,
                 aim_frame["aim"],
                 title=f"frame {aim_frame['frame']}: aiming point (cyan), circle (yellow), centroid (red)")
        written.append(path)
    for which, view in views.items():
        path = fig_dir / f"classified_{which}_view.png"
        h, w = view["shape"]
        plot_class_view(path, view["depth"].reshape(h, w), view["truth"].reshape(h, w),
                        view["predicted"].reshape(h, w), classes,
                        title=f"{which} view (frame {view['frame']}): {view['named']} of {n_objects} "
                        "objects named correctly")
        written.append(path)
    path = fig_dir / "recognition_along_run.png"
    plot_recognition_along_run(path, [f.angle_deg for f in frames], [f.objects_named for f in frames],
                               [f.objects_visible for f in frames], objects_total=n_objects)
    written.append(path)
    path = fig_dir / "moving_vs_standing.png"
    plot_fusion_against_frames(path, {
        "circling the cluster": [f.objects_fused for f in frames],
        "standing at the start pose (control)": [f.objects_fused for f in static_frames],
    }, objects_total=n_objects)
    written.append(path)
    return written


def _law_radius(out: Path, objects_xy: np.ndarray, centroid: np.ndarray) -> float:
    """r = d_m + d_0 for the figure, with d_0 from the recording's run.json."""
    import json

    law = json.loads((out / "run" / "run.json").read_text(encoding="utf-8")).get("law") or {}
    d_m = float(np.max(np.linalg.norm(objects_xy - centroid, axis=1))) if len(objects_xy) else 0.0
    return d_m + float(law.get("d0_m", 1.0))

"""The end-to-end experiment behind `make demo`: does circling the cluster help recognition?

From nothing: simulate isolated training views of the paper's six classes, train the
covariance SVM on them, simulate the robot circling an unseen cluster of new instances (driven
by the aiming-point law fed by its own perception: each frame segmented as `occlude segment`
does), then read the recorded frames back from disk as any real log and run the occlusion study
on them (:mod:`occlusion_cli.study`): every frame segmented and classified, segments tracked
across frames and their classes fused per track, exactly as ``occlude classify --fuse`` does.
A control run holds the robot at its start pose for as many frames as the circle took (new
sensor noise each frame), so that the gain of moving is not confused with the gain of simply
having more frames. Ground truth is used only to score, after the fact.

The function returns the numbers and writes files; it prints nothing (the CLI does).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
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
# Normals from the image grid, never across a segment's border: objects in clutter touch, and a
# neighbourhood that reaches into the neighbour describes both. On the study's development runs
# (clutter_high seeds 0-4, 60 objects) grid-segment named 57-58 by fusion after one circle,
# grid-radius-segment 57 and the library default grid-radius 56 (docs/study.md).
DEMO_NORMALS = "grid-segment"
# C = 10 with gamma "scale": on the same runs C = 100, or gamma 4x scale with C = 1 or 10 (what
# cross-validation on the training views prefers), named 37-40 of 60 (docs/study.md).
DEMO_C = 10.0


@dataclasses.dataclass(frozen=True)
class DemoSettings:
    """What the demo simulates and how it classifies (all defaults give `make demo`)."""

    seed: int = 0
    recipes_dir: Path = DEFAULT_RECIPES
    train_recipe: str = "paper6_train"
    run_recipe: str = "paper6"
    steps: int | None = None  # None: the recipe's number of frames
    svm_c: float = DEMO_C
    features: tuple[str, ...] = DEMO_FEATURES
    normals: str = DEMO_NORMALS


def _recipe(settings: DemoSettings, name: str) -> Path:
    path = settings.recipes_dir / f"{name}.toml"
    if not path.is_file():
        raise InputError(path, "demo recipe not found (run from a clone of the repository, or pass --recipes)")
    return path


class _Views:
    """Keeps what the class-view figures need: the first frame and the frame with the most
    objects named in one view."""

    def __init__(self, classes: list[str], instances: dict[int, str]) -> None:
        self.classes, self.instances = classes, instances
        self.views: dict[str, dict[str, Any]] = {}

    def __call__(self, k: int, cloud: Any, found: Any, rows: list[Any]) -> None:
        named = sum(r.named for r in rows)
        if self.views and named <= self.views["best"]["named"]:
            return
        truth = cloud.field("label").astype(np.int64)
        truth_class = np.full(len(cloud), -1, dtype=np.int32)
        for i, name in self.instances.items():
            if name in self.classes:
                truth_class[truth == i] = self.classes.index(name)
        assert cloud.shape is not None  # simulated frames are organized
        view = {"named": named, "frame": k, "shape": cloud.shape, "predicted": found.point_classes(),
                "truth": truth_class, "depth": cloud.points[:, 2].astype(np.float64)}
        self.views.setdefault("first", view)
        self.views["best"] = view


def train_model(views: Path, model_path: Path, settings: DemoSettings | None = None) -> int:
    """Train the covariance SVM of the demo and the occlusion study on simulated training
    views (``settings``: features, normals, C; everything else the library's defaults) and save
    it to ``model_path``; returns the number of training segments."""
    from occlusion_cli.features.covariance import DescriptorConfig
    from occlusion_cli.features.normals import NormalParams
    from occlusion_cli.learn.dataset import load_segment_folders
    from occlusion_cli.learn.estimator import LogEuclideanSVC
    from occlusion_cli.learn.modelfile import save_model, training_set_sha256

    settings = settings or DemoSettings()
    config = DescriptorConfig(features=settings.features, normals=NormalParams(method=settings.normals))
    table = load_segment_folders(views, config)
    try:
        model = LogEuclideanSVC(C=settings.svm_c, probability=True).fit(table.vectors, table.classes)
    except ValueError as exc:  # e.g. too few views of a class for the probability calibration
        raise DatasetError(views, f"cannot train on the simulated views: {exc}") from None
    save_model(model_path, model, config, training_set_sha256(table.vectors, table.classes),
               class_counts=table.class_counts())
    return len(table)


def run_demo(
    out_dir: str | Path,
    settings: DemoSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the experiment into ``out_dir``; return the summary (also written as summary.json).

    Writes ``train/`` (training views), ``model.npz``, ``run/`` (the simulated recording),
    ``static/`` (the control), ``per_frame.csv``, ``object_frames.csv``, ``summary.json`` and
    ``figures/*.png``.
    """
    from occlusion_cli.learn.modelfile import load_model
    from occlusion_cli.sim.recipe import load_recipe, make_dataset
    from occlusion_cli.study.recording import study_recording
    from occlusion_cli.study.report import (
        StudyPair,
        object_frame_rows,
        pair_numbers,
        table_rows,
        write_figures,
    )
    from occlusion_cli.study.simulate import simulate_control
    from occlusion_cli.study.truth import load_ground_truth

    settings = settings or DemoSettings()
    say = progress or (lambda message: None)
    out = Path(out_dir)
    timings: dict[str, float] = {}

    # Both recipes first: a missing or broken one fails before anything is written.
    train_recipe = load_recipe(_recipe(settings, settings.train_recipe))
    run_path = _recipe(settings, settings.run_recipe)
    run_recipe = load_recipe(run_path)
    t0 = time.perf_counter()
    say("simulating training views")
    make_dataset(train_recipe, settings.seed, out / "train")
    timings["simulate_training_views_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("training the covariance SVM")
    n_segments = train_model(out / "train", out / "model.npz", settings)
    trained = load_model(out / "model.npz")  # classify through the model file, as a user would
    classes = [str(c) for c in trained.estimator.classes_]
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("simulating the circling run around an unseen cluster (the law fed by the robot's segmentation)")
    make_dataset(run_recipe, settings.seed, out / "run", steps=settings.steps)
    timings["simulate_run_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    truth = load_ground_truth(out / "run")
    views = _Views(classes, truth.instances)
    say("segmenting, classifying and tracking every frame of the run")
    moving = study_recording(out / "run", trained, truth, frame_hook=views)
    timings["study_run_s"] = time.perf_counter() - t0

    full = moving.frame_at_angle(360.0)
    frames = moving.frames if full is None else full + 1
    t0 = time.perf_counter()
    say(f"simulating and studying the control: {frames} frames from the start pose")
    simulate_control(run_recipe, settings.seed, out / "run", frames, out / "static")
    static = study_recording(out / "static", trained, load_ground_truth(out / "static"))
    timings["static_control_s"] = time.perf_counter() - t0

    pair = StudyPair(f"{run_recipe.name} seed {settings.seed}", moving, static)
    numbers = pair_numbers(pair)
    columns, rows = table_rows([numbers])
    t0 = time.perf_counter()
    say("drawing figures")
    figures = write_figures([pair], out / "figures")
    figures += _class_figures(out, views.views, classes, len(truth.instances))
    figures += _aim_figure(out)
    timings["figures_s"] = time.perf_counter() - t0
    cols, frame_rows = object_frame_rows([pair])
    atomic_write_text(out / "object_frames.csv", csv_text(cols, frame_rows))
    per_frame = _per_frame(moving, static)
    atomic_write_text(out / "per_frame.csv", csv_text(list(per_frame[0]), [list(r.values()) for r in per_frame]))
    last = moving.frames - 1 if full is None else full
    snap = moving.snapshots[last]
    objects = [{
        "instance_id": i, "class": truth.instances[i],
        "named_from_first_view": any(r.named for r in moving.object_frames if r.frame == 0 and r.instance == i),
        "views_in_view": sum(r.instance == i for r in moving.object_frames if r.frame <= last),
        "views_named_correctly": sum(r.named for r in moving.object_frames if r.instance == i and r.frame <= last),
        "fused_class": snap.per_object[i][0], "fused_views": snap.per_object[i][1],
        "angle_swept_deg": round(snap.per_object[i][2], 1),
        "fused_correct": snap.per_object[i][0] == truth.instances[i],
        "still_fused_class": static.snapshots[-1].per_object[i][0],
    } for i in sorted(truth.instances)]
    summary = {
        "seed": settings.seed,
        "classes": classes,
        "training_segments": n_segments,
        "study": numbers,
        "table": {"columns": columns, "rows": rows},
        "objects": objects,
        "tracks": moving.tracks,
        "objects_total": len(truth.instances),
        "perception": "segmentation (ground truth only scores)",
        "figures": [str(p) for p in figures],
        "timings_s": {k: round(v, 2) for k, v in timings.items()},
    }
    atomic_write_text(out / "summary.json", to_json(summary) + "\n")
    summary["per_frame"] = per_frame
    return summary


def _per_frame(moving: Any, static: Any) -> list[dict[str, Any]]:
    """One row per frame of the circling run: angle swept, objects in view, named in the frame,
    named by fusing the frames so far; the control's fused count at the same frame."""
    in_view = np.bincount([r.frame for r in moving.object_frames], minlength=moving.frames)
    named = np.bincount([r.frame for r in moving.object_frames if r.named], minlength=moving.frames)
    rows = []
    for k, snap in enumerate(moving.snapshots):
        rows.append({"frame": k, "angle_deg": round(float(moving.swept_deg[k]), 2), "objects_in_view": int(in_view[k]),
                     "objects_named": int(named[k]), "objects_fused": snap.named,
                     "still_objects_fused": static.snapshots[k].named if k < static.frames else ""})
    return rows


def _class_figures(out: Path, views: dict[str, dict[str, Any]], classes: list[str], n_objects: int) -> list[Path]:
    from occlusion_cli.viz.classes import plot_class_view

    written = []
    for which, view in views.items():
        path = out / "figures" / f"classified_{which}_view.png"
        h, w = view["shape"]
        plot_class_view(path, view["depth"].reshape(h, w), view["truth"].reshape(h, w),
                        view["predicted"].reshape(h, w), classes,
                        title=f"{which} view (frame {view['frame']}): {view['named']} of {n_objects} "
                        "objects named correctly")
        written.append(path)
    return written


def _aim_figure(out: Path) -> list[Path]:
    """Fig. 5 from the first frame the law acted on: the points the robot perceived as objects
    (the frame's stored cluster field), the centroid, aiming circle and aiming point it computed."""
    import csv
    import json

    from occlusion_cli.io.frames import iter_frames
    from occlusion_cli.motion.frames import transform_points
    from occlusion_cli.viz.topdown import plot_aim

    with open(out / "run" / "poses.csv", newline="", encoding="utf-8") as handle:
        row = next((r for r in csv.DictReader(handle) if r["status"] == "ok"), None)
    if row is None:
        return []
    cloud = next(iter_frames(out / "run" / row["frame"]))  # with its pose from poses.csv
    keep = (cloud.field("cluster") >= 0) & cloud.finite_mask()
    if cloud.world_pose is None:
        raise InputError(row["frame"], "no world pose (poses.csv lacks the tx..qw camera pose columns)")
    world = transform_points(cloud.world_pose, cloud.points[keep].astype(np.float64))[:, :2]
    centroid = np.array([float(row["centroid_x_m"]), float(row["centroid_y_m"])])
    aim = np.array([float(row["aim_x_m"]), float(row["aim_y_m"])])
    law = json.loads((out / "run" / "run.json").read_text(encoding="utf-8")).get("law") or {}
    radius = float(np.max(np.linalg.norm(world - centroid, axis=1))) + float(law.get("d0_m", 1.0))
    path = out / "figures" / "fig5_aiming_point.png"
    plot_aim(path, np.array([float(row["x_m"]), float(row["y_m"]), float(row["yaw_rad"])]), world, centroid, radius, aim,
             title=f"frame {row['step']}: perceived objects (green), aiming circle (yellow), centroid (red), aim (cyan)")
    return [path]

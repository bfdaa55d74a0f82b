"""TOML recipes for the simulator's named datasets, and the one function that makes them.

A recipe names a dataset and says what to simulate; ``--seed`` picks the instance. Two kinds:

``kind = "run"``: a cluster on the floor and a robot circling it::

    [dataset]
    name = "paper6"
    kind = "run"
    description = "..."
    [objects]
    classes = ["coffee_can", "paper_towel_roll", "shoe", "space_shuttle", "mug", "ball"]
    [[objects.mesh]]                 # optional user meshes, added to the cluster
    class = "ycb_can"                # its class name (appended to the class table)
    path = "../shared/data/meshes/ycb/YcbMasterChefCan/textured_simple_reoriented.obj"
    scale = 1.0                      # file units -> metres; up_axis = "z" | "y" | "x"
    [scene]
    layout = "packed"                # packed | row | ring | scatter
    spacing_m = 0.10                 # gap between footprints
    touch_fraction = 0.0             # share of objects slid into contact
    [sensor]                         # any XtionSensor field: width, height, dropout, ...
    width = 320
    height = 240
    [mount]                          # CameraMount: yaw_deg (default 90), height_m, pitch_deg
    height_m = 0.3
    [run]
    steps = 120
    rate_hz = 5.0
    start_distance_m = 2.0           # from the cluster centre, camera facing it
    start_bearing_deg = -90.0
    perception = "segmentation"      # what the law is fed: the user's segmentation (default)
                                     # or "truth" (the ground-truth labels, for comparison)
    # path = "path.csv"              # instead of the law: follow poses (columns x_m, y_m,
                                     # yaw_rad, or x, y, yaw; metres, radians; world frame)
    [law]                            # any AimingParams field: k_v, k_w, d0_m, r0_m, ...
    [segment]                        # any SegmentParams field, for the perception

``kind = "training_views"``: every class alone, ``instances_per_class`` instances, each seen
from ``[views]`` ``n_views`` viewpoints (``distance_m``, ``height_m`` ranges). ``[objects]
draw``: ``"independent"`` (default: each instance's sizes drawn on their own, uniformly in the
class's ranges) or ``"stratified"`` (a class's instances drawn together, so that each size of
the k instances falls once in each k-th of its range: they span the ranges evenly, where k
independent draws span (k - 1) / (k + 1) of a range on average; docs/simulator.md).

Class ids: the eight built-in classes keep their ids 1-8 in every dataset (so a model trained
on one dataset reads the ids of another), user-mesh classes follow from 9. Instances are drawn
from streams seeded by (seed, dataset name), so two recipes with the same seed still hold
different instances (a training set and a test run never share an object by accident).
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.errors import ConfigError, InputError, OccludeError
from occlusion_cli.sim.objects import (
    ObjectInstance,
    Strata,
    StratifiedDraws,
    class_names,
    make_object,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

KINDS = ("run", "training_views")
# [objects] draw: how a training set's instances of a class are drawn (module doc)
DRAWS = ("independent", "stratified")
_SECTIONS = {"dataset", "objects", "scene", "sensor", "mount", "run", "law", "views", "segment"}


@dataclasses.dataclass
class Recipe:
    """A parsed recipe: its tables as plain dicts, and the file it came from."""

    name: str
    kind: str
    description: str
    tables: dict[str, dict[str, Any]]
    path: Path | None = None

    def table(self, key: str) -> dict[str, Any]:
        return dict(self.tables.get(key, {}))


def load_recipe(path: str | os.PathLike[str]) -> Recipe:
    """Read and check a recipe file; :class:`ConfigError` / :class:`InputError` name the file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(p, "recipe file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(p, f"not a valid TOML recipe: {exc}") from None
    return parse_recipe(data, p)


def parse_recipe(data: dict[str, Any], path: Path | None = None) -> Recipe:
    where = f"{path}: " if path else ""
    unknown = set(data) - _SECTIONS
    if unknown:
        raise ConfigError(f"{where}unknown recipe tables {sorted(unknown)} (known: {sorted(_SECTIONS)})")
    ds = data.get("dataset", {})
    name = ds.get("name")
    kind = ds.get("kind")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}[dataset] needs a name")
    if kind not in KINDS:
        raise ConfigError(f"{where}[dataset] kind must be one of {KINDS}, got {kind!r}")
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    classes = tables.get("objects", {}).get("classes", [])
    known = class_names()
    for c in classes:
        if c not in known:
            raise ConfigError(f"{where}unknown object class {c!r} (built in: {', '.join(known)})")
    draw = tables.get("objects", {}).get("draw", DRAWS[0])
    if draw not in DRAWS:
        raise ConfigError(f"{where}[objects] draw must be one of {', '.join(DRAWS)}, got {draw!r}")
    if draw != DRAWS[0] and kind != "training_views":
        raise ConfigError(f"{where}[objects] draw = {draw!r} is for training views (a run draws one instance a class)")
    return Recipe(name, kind, str(ds.get("description", "")), tables, path)


def _sub_seed(seed: int, name: str, *more: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode("utf-8")), *more])


def _mesh_objects(recipe: Recipe) -> list[tuple[str, ObjectInstance]]:
    from occlusion_cli.sim.meshes import load_mesh_object

    out = []
    for i, spec in enumerate(recipe.table("objects").get("mesh", [])):
        try:
            cls, rel = spec["class"], spec["path"]
        except (KeyError, TypeError):
            raise ConfigError(f"[[objects.mesh]] {i} needs class and path") from None
        mesh_path = _relative(recipe, rel)
        try:
            scale = float(spec.get("scale", 1.0))
            r, g, b = (int(c) for c in spec.get("color", (170, 170, 170)))
        except (TypeError, ValueError):
            raise ConfigError(f"[[objects.mesh]] {i}: scale must be a number and color 3 values 0-255") from None
        obj = load_mesh_object(mesh_path, cls, f"{cls}_{i:03d}", scale=scale, up_axis=spec.get("up_axis"),
                               color=(r, g, b))
        out.append((cls, obj))
    return out


def _relative(recipe: Recipe, name: str) -> Path:
    """A path from a recipe: environment variables expanded, relative to the recipe file."""
    p = Path(os.path.expandvars(name))
    if not p.is_absolute():
        p = (recipe.path.parent if recipe.path else Path.cwd()) / p
    return p


def read_path(path: Path) -> np.ndarray:
    """A path of robot poses from CSV (header x_m,y_m,yaw_rad or x,y,yaw): (T, 3) float64."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.DictReader(line for line in fh if not line.lstrip().startswith("#"))]
    except OSError as exc:
        raise InputError(path, f"cannot read the path: {exc.strerror}") from None
    out = []
    for line, row in enumerate(rows, start=2):
        try:
            out.append([_number(row, "x_m", "x"), _number(row, "y_m", "y"), _number(row, "yaw_rad", "yaw")])
        except (TypeError, ValueError):
            raise InputError(path, f"row {line}: needs numbers in x_m, y_m, yaw_rad (or x, y, yaw)") from None
    poses = np.array(out, dtype=np.float64).reshape(-1, 3)
    if len(poses) == 0 or not np.all(np.isfinite(poses)):
        raise InputError(path, "the path needs at least one finite pose")
    return poses


def _number(row: dict[str, str | None], *names: str) -> float:
    """The first of ``names`` present in a CSV row, as a float (ValueError when none is)."""
    for name in names:
        value = row.get(name)
        if value:  # neither missing nor empty
            return float(value)
    raise ValueError(f"none of {names} in the row")


def class_table(recipe: Recipe) -> list[str]:
    """The dataset's class names in id order: the built-ins, then user-mesh classes."""
    names = class_names()
    for spec in recipe.table("objects").get("mesh", []):
        cls = spec.get("class") if isinstance(spec, dict) else None
        if cls and cls not in names:
            names.append(cls)
    return names


def _build(cls: type, table: dict[str, Any], what: str, renames: dict[str, tuple[str, Any]] | None = None) -> Any:
    table = dict(table)
    for key, (target, convert) in (renames or {}).items():
        if key in table:
            value = table.pop(key)
            try:
                table[target] = convert(value)
            except (TypeError, ValueError):
                raise ConfigError(f"[{what}] {key} must be a number, got {value!r}") from None
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = set(table) - fields
    if unknown:
        raise ConfigError(f"[{what}] unknown keys {sorted(unknown)} (known: {sorted(fields)})")
    try:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in table.items()})
    except (TypeError, ValueError, OccludeError) as exc:  # the classes' own checks say what is wrong
        raise ConfigError(f"[{what}] {exc}") from None


def _run_value(run_t: dict[str, Any], key: str, default: Any, kind: type) -> Any:
    """A [run] setting as ``kind`` (int or float), ConfigError when it is not one."""
    value = run_t.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and not isinstance(value, int)):
        raise ConfigError(f"[run] {key} must be a{'' if kind is float else ' whole'} number, got {value!r}")
    return kind(value)


def make_dataset(
    recipe: Recipe, seed: int, out_dir: str | os.PathLike[str], *, steps: int | None = None,
    sensor_overrides: dict[str, Any] | None = None, mcap: bool = False,
    recordings: tuple[str, ...] = (), depth_encoding: str = "16UC1",
) -> dict[str, Any]:
    """Simulate ``recipe`` with ``seed`` into ``out_dir``; returns the dataset summary.

    ``mcap``: a run is also written as ``OUT/run.mcap`` (ROS 2 recording, see ``record.py``);
    ``recordings``: also as depth + colour images in the recordings named there
    (:data:`occlusion_cli.sim.record.SIMULATE_RECORDINGS`: ``bag``, ``rosbag2``, ``mcap-images``).
    A setting that cannot be used is a :class:`ConfigError` naming the recipe file.
    """
    from occlusion_cli.errors import MotionError

    try:
        return _make_dataset(recipe, seed, out_dir, steps=steps, sensor_overrides=sensor_overrides, mcap=mcap,
                             recordings=recordings, depth_encoding=depth_encoding)
    except (ConfigError, MotionError) as exc:  # one place says which recipe the setting is in
        where = str(recipe.path) if recipe.path else f"recipe {recipe.name!r}"
        raise ConfigError(f"{where}: {exc}") from None


def _make_dataset(
    recipe: Recipe, seed: int, out_dir: str | os.PathLike[str], *, steps: int | None,
    sensor_overrides: dict[str, Any] | None, mcap: bool,
    recordings: tuple[str, ...] = (), depth_encoding: str = "16UC1",
) -> dict[str, Any]:
    from occlusion_cli.motion.frames import CameraMount
    from occlusion_cli.motion.law import AimingParams
    from occlusion_cli.segment.params import SegmentParams
    from occlusion_cli.sim.run import (
        PERCEPTIONS,
        ViewSampling,
        simulate_run,
        start_pose_facing,
        write_run,
        write_training_views,
    )
    from occlusion_cli.sim.scene import Scene, place_cluster
    from occlusion_cli.sim.sensor import XtionSensor

    sensor = _build(XtionSensor, {**recipe.table("sensor"), **(sensor_overrides or {})}, "sensor")
    names = class_table(recipe)
    meta = {"dataset": recipe.name, "description": recipe.description, "seed": int(seed)}
    objects_t = recipe.table("objects")
    classes = list(objects_t.get("classes", []))
    meshes = _mesh_objects(recipe)

    if recipe.kind == "training_views":
        per_class = int(objects_t.get("instances_per_class", 4))
        if per_class < 1 or (not classes and not meshes):
            raise ConfigError("training views need classes and instances_per_class >= 1")
        stratified = objects_t.get("draw", DRAWS[0]) == "stratified"
        objs = []
        for ci, cls in enumerate(classes):
            # a class's instances drawn together, each size in its own part of the range (a
            # Latin hypercube), or each on its own; the instance streams are the same either way
            strata = Strata(_sub_seed(seed, recipe.name, 4, ci), per_class) if stratified else None
            for j in range(per_class):
                rng = _sub_seed(seed, recipe.name, 1, ci, j)
                objs.append(make_object(cls, rng if strata is None else StratifiedDraws(rng, j, strata),
                                        f"{cls}_{j:03d}"))
        objs += [obj for _, obj in meshes]
        sampling = _build(ViewSampling, recipe.table("views"), "views")
        return write_training_views(objs, names, sensor, sampling, seed, out_dir, meta)

    scene_t = recipe.table("scene")
    count = int(scene_t.pop("count", len(classes)))
    if count < len(classes):
        classes = classes[:count]
    elif count > len(classes):
        if not classes:
            raise ConfigError("[scene] count needs [objects] classes to draw from")
        pick = _sub_seed(seed, recipe.name, 2)
        classes = classes + [classes[int(i)] for i in pick.integers(len(classes), size=count - len(classes))]
    objs = [make_object(c, _sub_seed(seed, recipe.name, 1, i), f"{c}_{i:03d}") for i, c in enumerate(classes)]
    objs += [obj for _, obj in meshes]
    layout_rng = _sub_seed(seed, recipe.name, 3)
    try:
        placed = place_cluster(objs, layout_rng, names, **scene_t)
    except TypeError as exc:
        raise ConfigError(f"[scene] {exc}") from None
    scene = Scene(placed, names)
    mount = _build(CameraMount, recipe.table("mount"), "mount", {
        "yaw_deg": ("yaw_rad", math.radians), "pitch_deg": ("pitch_rad", math.radians)})
    params = _build(AimingParams, recipe.table("law"), "law")
    run_t = recipe.table("run")
    known_run = {"steps", "rate_hz", "start_distance_m", "start_bearing_deg", "path", "perception"}
    if set(run_t) - known_run:
        raise ConfigError(f"[run] unknown keys {sorted(set(run_t) - known_run)} (known: {sorted(known_run)})")
    start = start_pose_facing(scene, _run_value(run_t, "start_distance_m", 2.0, float),
                              _run_value(run_t, "start_bearing_deg", -90.0, float), mount)
    path = None
    if "path" in run_t:
        path = read_path(_relative(recipe, str(run_t["path"])))
        if steps:
            path = path[:steps]
        start = path[0]
    perception = run_t.get("perception", "segmentation")
    if perception not in PERCEPTIONS:
        raise ConfigError(f"[run] perception must be one of {', '.join(PERCEPTIONS)}, got {perception!r}")
    segment_params = _build(SegmentParams, recipe.table("segment"), "segment") if recipe.table("segment") else None
    result = simulate_run(scene, sensor, start, seed=seed, n_steps=steps or _run_value(run_t, "steps", 120, int),
                          rate_hz=_run_value(run_t, "rate_hz", 5.0, float), mount=mount, params=params, path=path,
                          perception=perception, segment_params=segment_params)
    summary = write_run(result, out_dir, meta)
    if mcap:
        from occlusion_cli.sim.record import write_run_mcap

        write_run_mcap(result, Path(out_dir) / "run.mcap")
        summary["mcap"] = str(Path(out_dir) / "run.mcap")
    if recordings:
        from occlusion_cli.sim.record import SIMULATE_RECORDINGS, write_run_recording

        for name in recordings:
            kind, file_name = SIMULATE_RECORDINGS[name]
            write_run_recording(result, Path(out_dir) / file_name, kind, depth_encoding=depth_encoding)
            summary.setdefault("recordings", {})[name] = str(Path(out_dir) / file_name)
    return summary

"""Training and evaluation data a user lays out by hand, turned into descriptor tables.

Two layouts (docs/classification.md):

1. **Segment folders** (like the Washington RGB-D object dataset)::

       DATASET/<class>/<instance>/*.pcd

   Every PCD file is one segment (all its finite points). Its normals are estimated over the
   file's own points. The group of a sample (for leave-one-instance-out) is ``<class>/<instance>``.

2. **Labelled scenes**: a TOML manifest naming scene PCD files that carry a per-point integer
   ``label`` field, and which class each object is::

       object_labels = "mosd"     # "mosd": label 10*k + j is part j of object k, labels < 10
                                  # are not objects (0 invalid, 1-9 table); "exact": every
                                  # label value except 0 is its own object
       min_points = 50            # objects with fewer valid points are left out (logged)

       [[scene]]
       file = "learn0.pcd"        # relative to the manifest
       class = "box"              # every object of this scene...

       [[scene]]
       file = "mixed.pcd"
       objects = { "1" = "box", "2" = "cylinder" }   # ...or one class per object id
       physical = { "1" = "red_box", "2" = "tin" }   # optional: which physical object each
                                                     # is (names shared across scenes)

   With ``"mosd"``, the disjoint parts of one object (10*k + j) are one object: the object is
   what the dataset's author segmented as one thing, which is also what a classifier is asked
   to name. Normals are estimated once per scene over the object points only (the table and
   invalid points removed), as CORE estimates them over the plane-removed cloud. The group of
   a sample is its scene (for leave-one-scene-out): the same physical objects reappear across
   scenes, so splitting one scene's objects across folds would overstate accuracy.

``physical`` names let the unseen-object protocol (``cross_validate(..., "object")``) keep
every view of one physical object on one side of each split: mOSD's learn scenes show the
same few boxes and cylinders again and again, so leave-one-scene-out measures recognition of
objects already seen. For segment folders the physical object is the instance folder.

Each file is reduced once to its segments' moments (:func:`load_moments`, cached by
:class:`~occlusion_cli.learn.cache.DescriptorCache` when one is given), from which any
descriptor setting is derived (:meth:`MomentTable.describe`).

Unlabelled PCD frames (:func:`load_frames`) give the same kind of table: each frame is
segmented (:func:`~occlusion_cli.segment.segment_cloud`) and every cluster described, with an
empty class.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from occlusion_cli.errors import (
    DatasetError,
    InputError,
    MissingFieldError,
    OccludeError,
)
from occlusion_cli.features.covariance import (
    WITH_NORMALS,
    WITHOUT_NORMALS,
    DescriptorConfig,
    SegmentMoments,
    describe_segmentation,
    descriptors_from_moments,
    segment_moments,
    usable,
)
from occlusion_cli.features.normals import NormalParams

if TYPE_CHECKING:
    from occlusion_cli.learn.cache import DescriptorCache

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger(__name__)

OBJECT_LABEL_SCHEMES = ("mosd", "exact")


@dataclasses.dataclass
class DescriptorTable:
    """Descriptors of many labelled segments.

    ``vectors`` (n, m) float64; ``classes``, ``groups``, ``instances``, ``sources``,
    ``physical`` (n,) str: class name, group for grouped cross-validation (instance or scene),
    a unique segment name, the file it came from, and the physical object the segment shows
    ("" when the dataset does not say).
    """

    vectors: np.ndarray
    classes: np.ndarray
    groups: np.ndarray
    instances: np.ndarray
    sources: np.ndarray
    physical: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=str))

    def __post_init__(self) -> None:
        if len(self.physical) != len(self.vectors):  # not given: unknown for every segment
            self.physical = np.full(len(self.vectors), "", dtype=str)

    def __len__(self) -> int:
        return len(self.vectors)

    def class_counts(self) -> dict[str, int]:
        names, counts = np.unique(self.classes, return_counts=True)
        return {str(n): int(c) for n, c in zip(names, counts, strict=True)}


def mosd_object_ids(labels: np.ndarray) -> np.ndarray:
    """mOSD labels (N,) -> object id per point (N,) int64: label // 10 for labels >= 10, else -1."""
    lab = np.asarray(labels).astype(np.int64)
    return np.where(lab >= 10, lab // 10, -1)


def object_ids(labels: np.ndarray, scheme: str) -> np.ndarray:
    """Object id per point, -1 for points that belong to no object; see the module doc."""
    if scheme == "mosd":
        return mosd_object_ids(labels)
    if scheme == "exact":
        lab = np.asarray(labels).astype(np.int64)
        return np.where(lab > 0, lab, -1)
    raise DatasetError(None, f"object_labels must be one of {', '.join(OBJECT_LABEL_SCHEMES)}, not {scheme!r}")


def _read(path: Path) -> Any:
    from occlusion_cli.io.pcd import read_pcd

    return read_pcd(path)


@dataclasses.dataclass
class MomentTable:
    """The segments of a dataset reduced to moments, with their labels: everything a
    :class:`DescriptorTable` of any descriptor setting is made from (:meth:`describe`).

    ``moments`` holds k segments; ``classes``, ``groups``, ``instances``, ``sources``,
    ``physical`` (k,) str as in :class:`DescriptorTable`. ``strict``: a segment that cannot be
    described is an error naming its file (segment folders) instead of being left out (scenes).
    """

    moments: SegmentMoments
    classes: np.ndarray
    groups: np.ndarray
    instances: np.ndarray
    sources: np.ndarray
    physical: np.ndarray
    strict: bool
    where: Path

    def __len__(self) -> int:
        return len(self.classes)

    def describe(self, config: DescriptorConfig) -> DescriptorTable:
        """The descriptor table of ``config`` (its normals must be the ones the moments were
        computed with). Segments with too few valid points are left out (logged), or, when
        ``strict``, raise :class:`DatasetError` naming the file."""
        if config.uses_colour and not np.all(self.moments.has_colour):
            first = int(np.flatnonzero(~self.moments.has_colour)[0])
            raise DatasetError(self.sources[first], "the descriptor uses colour (r, g, b) but the cloud has no colours")
        if config.support_height and not np.all(np.isfinite(self.moments.top_heights)):
            first = int(np.flatnonzero(~np.isfinite(self.moments.top_heights))[0])
            raise DatasetError(self.sources[first], "the descriptor uses the height above the support "
                               "(support_height), but the dataset gives no support plane for this segment "
                               "(simulated training views carry one in views.csv; scene manifests do not yet)")
        ok = usable(self.moments, config)
        if not np.all(ok):
            v = WITH_NORMALS if config.uses_normals else WITHOUT_NORMALS
            bad = np.flatnonzero(~ok)
            if self.strict:
                i = int(bad[0])
                n = int(self.moments.counts[i, v])
                problem = "no finite points" if self.moments.counts[i, WITHOUT_NORMALS] == 0 else (
                    f"{n} valid points (of {int(self.moments.counts[i, WITHOUT_NORMALS])}), "
                    f"at least {config.min_points} needed")
                raise DatasetError(self.sources[i], problem)
            log.info("leaving out %d segments with fewer than %d valid points: %s", len(bad), config.min_points,
                     ", ".join(self.instances[bad].tolist()))
        _, vectors = descriptors_from_moments(self.moments.select(ok), config)
        if len(vectors) == 0:
            raise DatasetError(self.where, "the dataset holds no usable segments")
        return DescriptorTable(
            vectors=vectors,
            classes=self.classes[ok],
            groups=self.groups[ok],
            instances=self.instances[ok],
            sources=self.sources[ok],
            physical=self.physical[ok],
        )


def load_dataset(
    path: str | os.PathLike[str], config: DescriptorConfig, cache: DescriptorCache | None = None
) -> DescriptorTable:
    """Describe every segment of a dataset (a folder, or a ``.toml`` scene manifest)."""
    return load_moments(path, config.normals if config.uses_normals else None, cache).describe(config)


def load_moments(
    path: str | os.PathLike[str], normals: NormalParams | None, cache: DescriptorCache | None = None
) -> MomentTable:
    """The moments of every segment of a dataset, with normals made with ``normals`` (None:
    no normals, for descriptors that do not use them), read from ``cache`` when it has them."""
    p = Path(path)
    if p.is_file() and p.suffix.lower() == ".toml":
        return load_scene_manifest(p, normals, cache)
    if p.is_dir():
        return load_segment_folders(p, normals, cache)
    raise DatasetError(p, "not a dataset: give a DATASET/<class>/<instance>/*.pcd folder or a .toml scene manifest")


def _moments_of(
    file: Path, cut: dict[str, Any], normals: NormalParams | None, cache: DescriptorCache | None,
    compute: Any,
) -> SegmentMoments:
    if cache is None:
        return compute()
    return cache.moments(file, cut, normals, compute)


def _table(rows: list[tuple[SegmentMoments, str, str, str, str, str]], strict: bool, where: Path) -> MomentTable:
    """Rows (moments of one segment, class, group, instance, source, physical) as a table."""
    if not rows:
        raise DatasetError(where, "the dataset holds no usable segments")
    return MomentTable(
        moments=SegmentMoments.concatenate([r[0] for r in rows]),
        classes=np.array([r[1] for r in rows], dtype=str),
        groups=np.array([r[2] for r in rows], dtype=str),
        instances=np.array([r[3] for r in rows], dtype=str),
        sources=np.array([r[4] for r in rows], dtype=str),
        physical=np.array([r[5] for r in rows], dtype=str),
        strict=strict,
        where=where,
    )


def load_segment_folders(
    root: Path, normals: NormalParams | DescriptorConfig | None, cache: DescriptorCache | None = None
) -> Any:
    """Layout 1: ``root/<class>/<instance>/*.pcd``, one segment per file; the physical object
    of each is its instance folder. Normals over each file's own points.

    Given a :class:`DescriptorConfig` instead of normal settings, returns its
    :class:`DescriptorTable` (the first version's signature); else a :class:`MomentTable`.
    """
    if isinstance(normals, DescriptorConfig):
        config = normals
        return load_segment_folders(root, config.normals if config.uses_normals else None, cache).describe(config)
    planes = support_planes(root)
    rows: list[tuple[SegmentMoments, str, str, str, str, str]] = []
    class_dirs = sorted(d for d in root.iterdir() if d.is_dir() and not d.name.startswith("."))
    if not class_dirs:
        raise DatasetError(root, "no class folders (expected DATASET/<class>/<instance>/*.pcd)")
    for class_dir in class_dirs:
        for inst_dir in sorted(d for d in class_dir.iterdir() if d.is_dir() and not d.name.startswith(".")):
            for pcd in sorted(inst_dir.glob("*.pcd")):
                plane = planes.get(pcd.relative_to(root).as_posix())

                def compute(pcd: Path = pcd, plane: np.ndarray | None = plane) -> SegmentMoments:
                    cloud = _read(pcd)
                    labels = np.where(cloud.finite_mask(), 0, -1)
                    moments = segment_moments(cloud, labels, normals, support_plane=plane)
                    if len(moments) == 0:
                        raise DatasetError(pcd, "no finite points")
                    return moments
                cut: dict[str, Any] = {"kind": "segment"}
                if plane is not None:  # moments with the heights above it are cached apart
                    cut["support_plane"] = [float(v) for v in plane]
                moments = _moments_of(pcd, cut, normals, cache, compute)
                group = f"{class_dir.name}/{inst_dir.name}"
                rows.append((moments, class_dir.name, group, f"{group}/{pcd.stem}", str(pcd), group))
        stray = sorted(class_dir.glob("*.pcd"))
        if stray:
            raise DatasetError(stray[0], "segment files must sit in an instance folder: DATASET/<class>/<instance>/*.pcd")
    return _table(rows, True, root)


def support_planes(root: Path) -> dict[str, np.ndarray]:
    """The floor of every view listed in ``root/views.csv`` (the simulator's training views:
    each view file's camera pose, world <- camera, the floor at world z = 0), as the plane
    (4,) ``a x + b y + c z + d = 0`` in the view's camera frame with its normal up; empty
    without the file. A row that cannot be read is a :class:`DatasetError` naming the table."""
    import csv

    from occlusion_cli.io.pcd import viewpoint_to_pose

    table = root / "views.csv"
    if not table.is_file():
        return {}
    planes: dict[str, np.ndarray] = {}
    try:
        with open(table, newline="", encoding="utf-8") as handle:
            for line, row in enumerate(csv.DictReader(handle), start=2):
                try:
                    pose = viewpoint_to_pose(tuple(float(row[k]) for k in ("tx", "ty", "tz", "qw", "qx", "qy", "qz")))
                    view = str(row["view"])
                except (KeyError, TypeError, ValueError) as exc:
                    raise DatasetError(table, f"line {line}: not a view and its camera pose ({exc})") from None
                if not np.all(np.isfinite(pose)):
                    raise DatasetError(table, f"line {line}: the camera pose is not finite")
                # a point's world height is row 2 of the pose applied to it
                planes[view] = np.array([pose[2, 0], pose[2, 1], pose[2, 2], pose[2, 3]])
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(table, f"cannot read the table ({exc})") from None
    return planes


def _parse_manifest(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise DatasetError(path, f"not valid TOML: {exc}") from None
    except OSError as exc:
        raise DatasetError(path, f"cannot read: {exc.strerror}") from None
    known = {"object_labels", "min_points", "scene"}
    unknown = set(data) - known
    if unknown:
        raise DatasetError(path, f"unknown keys {', '.join(sorted(unknown))} (known: {', '.join(sorted(known))})")
    scenes = data.get("scene")
    if not isinstance(scenes, list) or not scenes:
        raise DatasetError(path, "no [[scene]] tables")
    for i, scene in enumerate(scenes):
        if not isinstance(scene, dict) or "file" not in scene:
            raise DatasetError(path, f"scene {i + 1} has no 'file'")
        if ("class" in scene) == ("objects" in scene):
            raise DatasetError(path, f"scene {scene['file']!r} needs exactly one of 'class' or 'objects'")
        extra = set(scene) - {"file", "class", "objects", "physical"}
        if extra:
            raise DatasetError(path, f"scene {scene['file']!r} has unknown keys {', '.join(sorted(extra))}")
        if "physical" in scene and not isinstance(scene["physical"], dict):
            raise DatasetError(path, f"scene {scene['file']!r}: physical must be a table of object id = name")
    return data


def _object_table(path: Path, scene: dict[str, Any], key: str) -> dict[int, str]:
    table: dict[int, str] = {}
    for k, value in dict(scene[key]).items():
        try:
            table[int(k)] = str(value)
        except ValueError:
            raise DatasetError(path, f"object id {k!r} in {key} of {scene['file']!r} is not an integer") from None
    return table


def load_scene_manifest(
    path: Path, normals: NormalParams | DescriptorConfig | None, cache: DescriptorCache | None = None
) -> Any:
    """Layout 2: a TOML manifest of labelled scenes (see the module doc). Returns a
    :class:`MomentTable`, or the :class:`DescriptorTable` of a given :class:`DescriptorConfig`."""
    if isinstance(normals, DescriptorConfig):
        config = normals
        return load_scene_manifest(path, config.normals if config.uses_normals else None, cache).describe(config)
    data = _parse_manifest(path)
    scheme = str(data.get("object_labels", "mosd"))
    min_points = int(data.get("min_points", 50))
    if scheme not in OBJECT_LABEL_SCHEMES:
        raise DatasetError(path, f"object_labels must be one of {', '.join(OBJECT_LABEL_SCHEMES)}, not {scheme!r}")
    rows: list[tuple[SegmentMoments, str, str, str, str, str]] = []
    for scene in data["scene"]:
        file = (path.parent / scene["file"]).resolve()
        per_object = _object_table(path, scene, "objects") if "objects" in scene else None
        physical = _object_table(path, scene, "physical") if "physical" in scene else {}
        cut = {"kind": "scene", "object_labels": scheme, "min_points": min_points,
               "objects": "all" if per_object is None else sorted(per_object)}

        def compute(file: Path = file, per_object: dict[int, str] | None = per_object,
                    name: str = str(scene["file"])) -> SegmentMoments:
            cloud = _read(file)
            try:
                ids = object_ids(cloud.field("label"), scheme)
            except MissingFieldError as exc:
                raise DatasetError(file, str(exc)) from None
            ids = np.where(cloud.finite_mask(), ids, -1)
            present, counts = np.unique(ids[ids >= 0], return_counts=True)
            small = present[counts < min_points]
            if len(small):
                log.info("%s: leaving out objects %s (fewer than %d points)", file.name, small.tolist(), min_points)
                ids = np.where(np.isin(ids, small), -1, ids)
            if per_object is not None:
                missing = sorted(set(per_object) - set(present.tolist()))
                if missing:
                    raise DatasetError(path, f"{name!r} has no objects {missing}")
                ids = np.where(np.isin(ids, list(per_object)), ids, -1)
            support = ids >= 0  # normals over the object points: table and invalid points removed
            return segment_moments(cloud, ids, normals, normal_support=support)

        moments = _moments_of(file, cut, normals, cache, compute)
        group = file.stem
        stray = sorted(set(physical) - set(moments.ids.tolist()))
        if stray:  # e.g. an object left out for having fewer than min_points points
            log.info("%s: physical names objects %s that are not described", scene["file"], stray)
        for row, seg in enumerate(moments.ids.tolist()):
            cls = str(scene["class"]) if per_object is None else per_object.get(seg)
            if cls is None:
                continue
            rows.append((moments.select(np.array([row])), cls, group, f"{group}:{seg}", str(file),
                         physical.get(seg, "")))
    return _table(rows, False, path)


def load_frames(
    paths: list[Path], config: DescriptorConfig, segment_params: Any, topic: str | None = None,
    rgbd: Any = None,
) -> tuple[DescriptorTable, list[dict[str, Any]]]:
    """Segment unlabelled frames with ``segment_params`` (a
    :class:`~occlusion_cli.segment.SegmentParams`) and describe every cluster. A path is a PCD
    frame or an MCAP recording (every cloud of its point-cloud topic, or ``topic``), opened
    through :func:`occlusion_cli.io.frames.open_frames`.

    Rows follow the scene-manifest convention: class ``""`` (unknown), group = the frame's
    file stem (``<stem>_<message index:06d>`` for a recorded message), instance
    ``"<group>:<cluster id>"`` (the id of the ``cluster`` field that `occlude segment` writes
    with the same parameters), source = the file. Clusters with too few valid points are left
    out. Returns the table (possibly empty) and one record per frame: ``file``, ``frame``,
    ``n_clusters``, ``described``, ``skipped_clusters`` (ids) and ``warnings`` (the
    segmentation's, e.g. a range crop that removed most points).
    """
    from occlusion_cli.io.frames import RECORDING_KINDS, input_kind, open_frames
    from occlusion_cli.segment.pipeline import segment_cloud

    rows: list[tuple[np.ndarray, str, str, str, str]] = []
    frames: list[dict[str, Any]] = []
    m = config.vector_length
    for path in paths:
        recording = input_kind(path) in RECORDING_KINDS
        with open_frames(path, topic=topic if recording else None, rgbd=rgbd if recording else None) as source:
            for frame in source.frames():
                cloud = frame.cloud
                seg = segment_cloud(cloud, segment_params)
                try:
                    ids, vectors = describe_segmentation(cloud, seg, config)
                except OccludeError as exc:  # e.g. colour features on a cloud without colours
                    raise InputError(path, str(exc)) from None
                group = Path(path).stem if frame.topic is None else f"{Path(path).stem}_{frame.index:06d}"
                rows += [(vec, "", group, f"{group}:{i}", str(path)) for i, vec in zip(ids.tolist(), vectors, strict=True)]
                frames.append({
                    "file": str(path),
                    "frame": frame.name,
                    "n_clusters": len(seg.clusters),
                    "described": int(len(ids)),
                    "skipped_clusters": sorted(set(range(len(seg.clusters))) - set(ids.tolist())),
                    "warnings": list(seg.warnings),
                })
    table = DescriptorTable(
        vectors=np.stack([r[0] for r in rows]).reshape(len(rows), m) if rows else np.zeros((0, m)),
        classes=np.array([r[1] for r in rows], dtype=str),
        groups=np.array([r[2] for r in rows], dtype=str),
        instances=np.array([r[3] for r in rows], dtype=str),
        sources=np.array([r[4] for r in rows], dtype=str),
    )
    return table, frames

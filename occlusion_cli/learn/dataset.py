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

   With ``"mosd"``, the disjoint parts of one object (10*k + j) are one object: the object is
   what the dataset's author segmented as one thing, which is also what a classifier is asked
   to name. Normals are estimated once per scene over the object points only (the table and
   invalid points removed), as CORE estimates them over the plane-removed cloud. The group of
   a sample is its scene (for leave-one-scene-out): the same physical objects reappear across
   scenes, so splitting one scene's objects across folds would overstate accuracy.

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
from typing import Any

import numpy as np

from occlusion_cli.errors import (
    DatasetError,
    InputError,
    MissingFieldError,
    OccludeError,
    SegmentTooSmallError,
)
from occlusion_cli.features.covariance import DescriptorConfig, describe, describe_segmentation

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger(__name__)

OBJECT_LABEL_SCHEMES = ("mosd", "exact")


@dataclasses.dataclass
class DescriptorTable:
    """Descriptors of many labelled segments.

    ``vectors`` (n, m) float64; ``classes``, ``groups``, ``instances``, ``sources`` (n,) str:
    class name, group for grouped cross-validation (instance or scene), a unique segment name
    and the file it came from.
    """

    vectors: np.ndarray
    classes: np.ndarray
    groups: np.ndarray
    instances: np.ndarray
    sources: np.ndarray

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


def load_dataset(path: str | os.PathLike[str], config: DescriptorConfig) -> DescriptorTable:
    """Describe every segment of a dataset (a folder, or a ``.toml`` scene manifest)."""
    p = Path(path)
    if p.is_file() and p.suffix.lower() == ".toml":
        return load_scene_manifest(p, config)
    if p.is_dir():
        return load_segment_folders(p, config)
    raise DatasetError(p, "not a dataset: give a DATASET/<class>/<instance>/*.pcd folder or a .toml scene manifest")


def _table(rows: list[tuple[np.ndarray, str, str, str, str]], config: DescriptorConfig,
           where: Path | None) -> DescriptorTable:
    """The rows (vector, class, group, instance, source) as a table; no rows is an error
    naming ``where``, or an empty table when ``where`` is None."""
    if not rows and where is not None:
        raise DatasetError(where, "the dataset holds no usable segments")
    m = config.vector_length
    return DescriptorTable(
        vectors=np.stack([r[0] for r in rows]).reshape(len(rows), m) if rows else np.zeros((0, m)),
        classes=np.array([r[1] for r in rows], dtype=str),
        groups=np.array([r[2] for r in rows], dtype=str),
        instances=np.array([r[3] for r in rows], dtype=str),
        sources=np.array([r[4] for r in rows], dtype=str),
    )


def load_segment_folders(root: Path, config: DescriptorConfig) -> DescriptorTable:
    """Layout 1: ``root/<class>/<instance>/*.pcd``, one segment per file."""
    rows: list[tuple[np.ndarray, str, str, str, str]] = []
    class_dirs = sorted(d for d in root.iterdir() if d.is_dir() and not d.name.startswith("."))
    if not class_dirs:
        raise DatasetError(root, "no class folders (expected DATASET/<class>/<instance>/*.pcd)")
    for class_dir in class_dirs:
        for inst_dir in sorted(d for d in class_dir.iterdir() if d.is_dir() and not d.name.startswith(".")):
            for pcd in sorted(inst_dir.glob("*.pcd")):
                cloud = _read(pcd)
                labels = np.where(cloud.finite_mask(), 0, -1)
                try:
                    _, vec = describe(cloud, labels, config)
                except (SegmentTooSmallError, MissingFieldError) as exc:
                    raise DatasetError(pcd, str(exc)) from None
                if len(vec) == 0:
                    raise DatasetError(pcd, "no finite points")
                group = f"{class_dir.name}/{inst_dir.name}"
                rows.append((vec[0], class_dir.name, group, f"{group}/{pcd.stem}", str(pcd)))
        stray = sorted(class_dir.glob("*.pcd"))
        if stray:
            raise DatasetError(stray[0], "segment files must sit in an instance folder: DATASET/<class>/<instance>/*.pcd")
    return _table(rows, config, root)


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
        extra = set(scene) - {"file", "class", "objects"}
        if extra:
            raise DatasetError(path, f"scene {scene['file']!r} has unknown keys {', '.join(sorted(extra))}")
    return data


def load_scene_manifest(path: Path, config: DescriptorConfig) -> DescriptorTable:
    """Layout 2: a TOML manifest of labelled scenes (see the module doc)."""
    data = _parse_manifest(path)
    scheme = str(data.get("object_labels", "mosd"))
    min_points = int(data.get("min_points", 50))
    rows: list[tuple[np.ndarray, str, str, str, str]] = []
    for scene in data["scene"]:
        file = (path.parent / scene["file"]).resolve()
        cloud = _read(file)
        try:
            ids = object_ids(cloud.field("label"), scheme)
        except MissingFieldError as exc:
            raise DatasetError(file, str(exc)) from None
        except DatasetError as exc:
            raise DatasetError(path, exc.problem) from None
        ids = np.where(cloud.finite_mask(), ids, -1)
        present, counts = np.unique(ids[ids >= 0], return_counts=True)
        small = present[counts < min_points]
        if len(small):
            log.info("%s: leaving out objects %s (fewer than %d points)", file.name, small.tolist(), min_points)
            ids = np.where(np.isin(ids, small), -1, ids)
        if "class" in scene:
            wanted = {int(o): str(scene["class"]) for o in present if o not in small}
        else:
            wanted = {}
            for key, cls in dict(scene["objects"]).items():
                try:
                    wanted[int(key)] = str(cls)
                except ValueError:
                    raise DatasetError(path, f"object id {key!r} in {scene['file']!r} is not an integer") from None
            missing = sorted(set(wanted) - set(present.tolist()))
            if missing:
                raise DatasetError(path, f"{scene['file']!r} has no objects {missing}")
            ids = np.where(np.isin(ids, list(wanted)), ids, -1)
        support = ids >= 0  # normals over the object points: table and invalid points removed
        try:
            seg_ids, vecs = describe(cloud, ids, config, normal_support=support, skip_small=True)
        except OccludeError as exc:
            raise DatasetError(file, str(exc)) from None
        group = file.stem
        for seg, vec in zip(seg_ids.tolist(), vecs, strict=True):
            if seg in wanted:
                rows.append((vec, wanted[seg], group, f"{group}:{seg}", str(file)))
    return _table(rows, config, path)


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
    return _table(rows, config, None), frames

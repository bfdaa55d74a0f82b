"""Checking that a grouping of segments into physical objects keeps every object in one group.

The unseen-object protocol is only as honest as its groups: if one physical object carries two
names, its views land on both sides of a split and the protocol measures recognition of a seen
object again. Names are given by hand (from the colour images); this module measures whether
two segments of *different* names could still be the same object.

Each segment of a labelled scene gets a signature that does not depend much on the view:

- ``height_m``: its height above the support plane (99th percentile of the points' distances
  to the table): an object resting the same way has the same height in every scene (mOSD's
  gittis box: 0.214-0.215 m in nine scenes);
- ``footprint_m``: its largest extent along the plane (1st to 99th percentile);
- ``colour``: a hue-saturation-value histogram (12 x 4 x 4 bins, sum 1).

Two segments *look alike* when they agree in all three: height within ``height_tol_m``
(0.02 m), footprint within ``footprint_tol_m`` (0.03 m) and colour within
``colour_tol`` (Bhattacharyya distance 0.65, about the 90th percentile of the distances
between views of one mOSD object). :func:`lookalike_pairs` lists the pairs of the same class,
from different scenes, with different names, that look alike: a good grouping has none.
The test is loose on purpose (it links views of one object in one pose across scenes, and
flags anything similar), so an empty list is evidence that no object crosses a split.

:func:`manifest_from_objects` turns an object list (``datasets/mosd_learn_objects.toml``)
into a scene manifest with ``physical`` names.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from occlusion_cli.errors import DatasetError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

HEIGHT_TOL_M = 0.02
FOOTPRINT_TOL_M = 0.03
COLOUR_TOL = 0.65
_BINS = (12, 4, 4)


@dataclasses.dataclass
class Signatures:
    """Per segment (n,): ``names`` (scene:object), ``scenes``, ``classes``, ``physical``;
    ``height_m`` (n,), ``footprint_m`` (n,), ``colour`` (n, 192) HSV histograms."""

    names: np.ndarray
    scenes: np.ndarray
    classes: np.ndarray
    physical: np.ndarray
    height_m: np.ndarray
    footprint_m: np.ndarray
    colour: np.ndarray


def colour_histogram(colors: np.ndarray) -> np.ndarray:
    """HSV histogram (12 hue x 4 saturation x 4 value bins, sum 1) of uint8 colours (n, 3)."""
    from matplotlib.colors import rgb_to_hsv

    hsv = rgb_to_hsv(np.asarray(colors, dtype=np.float64) / 255.0)
    hist, _ = np.histogramdd(hsv, bins=_BINS, range=((0, 1), (0, 1), (0, 1)))
    total = hist.sum()
    return (hist / total).ravel() if total > 0 else hist.ravel()


def support_plane(points: np.ndarray, viewpoint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane of ``points`` (m, 3): (a point on it, unit normal toward ``viewpoint``)."""
    pts = np.asarray(points, dtype=np.float64)
    centre = pts.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((pts - centre).T))
    normal = vecs[:, 0]
    if normal @ (np.asarray(viewpoint) - centre) < 0:
        normal = -normal
    return centre, normal


def segment_signature(points: np.ndarray, colors: np.ndarray, centre: np.ndarray,
                      normal: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(height above the plane, footprint along it, colour histogram) of one segment."""
    pts = np.asarray(points, dtype=np.float64)
    above = (pts - centre) @ normal
    flat = pts - np.outer(above, normal)
    flat -= flat.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov(flat.T))
    spans = [np.percentile(flat @ vecs[:, k], 99) - np.percentile(flat @ vecs[:, k], 1) for k in (1, 2)]
    return float(np.percentile(above, 99)), float(max(spans)), colour_histogram(colors)


def manifest_signatures(path: str | os.PathLike[str]) -> Signatures:
    """Signatures of every object of a scene manifest with ``object_labels = "mosd"`` (the
    table, labels 1-9, is the support plane)."""
    from occlusion_cli.io.pcd import read_pcd
    from occlusion_cli.learn.dataset import _object_table, _parse_manifest, mosd_object_ids

    p = Path(path)
    data = _parse_manifest(p)
    if str(data.get("object_labels", "mosd")) != "mosd":
        raise DatasetError(p, "signatures need mOSD labels (the table is labels 1-9)")
    min_points = int(data.get("min_points", 50))
    rows: dict[str, list[Any]] = {k: [] for k in ("names", "scenes", "classes", "physical", "h", "f", "c")}
    for scene in data["scene"]:
        file = (p.parent / scene["file"]).resolve()
        cloud = read_pcd(file)
        labels = cloud.field("label").astype(np.int64)
        finite = cloud.finite_mask()
        table = finite & (labels >= 1) & (labels <= 9)
        if table.sum() < 3 or cloud.colors is None:
            raise DatasetError(file, "needs colours and table points (labels 1-9)")
        centre, normal = support_plane(cloud.points[table], cloud.sensor_pose[:3, 3])
        ids = np.where(finite, mosd_object_ids(labels), -1)
        per_object = _object_table(p, scene, "objects") if "objects" in scene else None
        physical = _object_table(p, scene, "physical") if "physical" in scene else {}
        for obj in np.unique(ids[ids >= 0]).tolist():
            members = ids == obj
            if members.sum() < min_points:
                continue
            cls = str(scene["class"]) if per_object is None else per_object.get(obj)
            if cls is None:
                continue
            h, f, c = segment_signature(cloud.points[members], cloud.colors[members], centre, normal)
            for key, value in zip(("names", "scenes", "classes", "physical", "h", "f", "c"),
                                  (f"{file.stem}:{obj}", file.stem, cls, physical.get(obj, ""), h, f, c),
                                  strict=True):
                rows[key].append(value)
    return Signatures(
        names=np.array(rows["names"], dtype=str), scenes=np.array(rows["scenes"], dtype=str),
        classes=np.array(rows["classes"], dtype=str), physical=np.array(rows["physical"], dtype=str),
        height_m=np.array(rows["h"]), footprint_m=np.array(rows["f"]), colour=np.array(rows["c"]),
    )


def colour_distances(histograms: np.ndarray) -> np.ndarray:
    """Bhattacharyya (Hellinger) distances between histograms (n, b): (n, n) in [0, 1]."""
    root = np.sqrt(np.asarray(histograms, dtype=np.float64))
    return np.sqrt(np.clip(1.0 - root @ root.T, 0.0, 1.0))


def look_alike(sig: Signatures, *, height_tol_m: float = HEIGHT_TOL_M, footprint_tol_m: float = FOOTPRINT_TOL_M,
               colour_tol: float = COLOUR_TOL) -> np.ndarray:
    """(n, n) bool: segments of the same class, from different scenes, that agree in height,
    footprint and colour within the tolerances."""
    same_class = sig.classes[:, None] == sig.classes[None, :]
    other_scene = sig.scenes[:, None] != sig.scenes[None, :]
    height = np.abs(sig.height_m[:, None] - sig.height_m[None, :]) < height_tol_m
    foot = np.abs(sig.footprint_m[:, None] - sig.footprint_m[None, :]) < footprint_tol_m
    colour = colour_distances(sig.colour) < colour_tol
    return same_class & other_scene & height & foot & colour


def lookalike_pairs(sig: Signatures, **tolerances: float) -> list[tuple[str, str]]:
    """Pairs (segment names) that look alike but carry different physical names: candidates
    for one object split across groups. Empty for a grouping that keeps look-alikes together."""
    alike = look_alike(sig, **tolerances)
    differ = sig.physical[:, None] != sig.physical[None, :]
    i, j = np.nonzero(np.triu(alike & differ, 1))
    return [(str(sig.names[a]), str(sig.names[b])) for a, b in zip(i, j, strict=True)]


def manifest_from_objects(objects_toml: str | os.PathLike[str], scene_dir: str | os.PathLike[str],
                          scenes: list[str] | None = None) -> str:
    """A scene manifest (TOML text) from an object list such as
    ``datasets/mosd_learn_objects.toml``: one ``[[scene]]`` per listed scene (all, or
    ``scenes`` by stem, e.g. ``["learn0", "learn33"]``) with its class and ``physical`` names,
    files under ``scene_dir`` (absolute paths)."""
    src = Path(objects_toml)
    try:
        with open(src, "rb") as handle:
            data = tomllib.load(handle)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise DatasetError(src, f"cannot read the object list: {exc}") from None
    listed = [k for k in data if k != "names"]
    chosen = listed if scenes is None else list(scenes)
    missing = sorted(set(chosen) - set(listed))
    if missing:
        raise DatasetError(src, f"no scenes {missing}")
    lines = ['object_labels = "mosd"']
    for stem in chosen:
        entry = data[stem]
        names = ", ".join(f'"{k}" = "{v}"' for k, v in dict(entry["physical"]).items())
        file = (Path(scene_dir) / f"{stem}.pcd").resolve()
        lines += ["[[scene]]", f"file = {str(file)!r}".replace("'", '"'), f'class = "{entry["class"]}"',
                  f"physical = {{ {names} }}"]
    return "\n".join(lines) + "\n"

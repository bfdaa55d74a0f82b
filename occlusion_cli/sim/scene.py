"""Scenes: a floor plane z = 0 and clusters of objects standing on it without interpenetration.

World frame (REP-103): x forward, y left, z up, metres. Each placed object has an instance
id (1, 2, ...; 0 means floor / nothing) and a class id (1-based position in the scene's class
table). Objects are kept apart by a 2-D test on their convex footprints (the separating-axis
gap, which never exceeds the true distance, so a positive gap guarantees no contact). The
amount of mutual occlusion is controlled by the layout, the number of objects and the spacing
between footprints; ``touch_fraction`` of the objects are slid into contact with a neighbour.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from occlusion_cli.errors import ConfigError
from occlusion_cli.io.transforms import planar_from_pose, planar_pose
from occlusion_cli.sim.objects import ObjectInstance, Texture

LAYOUTS = ("packed", "row", "ring", "scatter")

# Clearance kept between "touching" objects, so that their surfaces never coincide.
CONTACT_CLEARANCE_M = 0.0005


# A (4, 4) pose: rotation yaw_rad about z, then translation (x, y, z) metres (the one helper).
yaw_pose = planar_pose


@dataclasses.dataclass(eq=False)
class PlacedObject:
    """An object instance at ``pose`` (4, 4), local -> world, with its ids."""

    instance_id: int
    class_id: int
    obj: ObjectInstance
    pose: np.ndarray

    def world_vertices(self) -> np.ndarray:
        """Mesh vertices in the world frame, (V, 3) metres."""
        v = self.obj.mesh.vertices
        return v @ self.pose[:3, :3].T + self.pose[:3, 3]

    def footprint_world(self) -> np.ndarray:
        """The convex footprint (K, 2) in world x, y, counter-clockwise."""
        fp = self.obj.mesh.footprint()
        return fp @ self.pose[:2, :2].T + self.pose[:2, 3]


@dataclasses.dataclass(frozen=True)
class Floor:
    """A square floor of side ``size_m`` centred at ``center_xy`` on z = 0."""

    size_m: float = 12.0
    center_xy: tuple[float, float] = (0.0, 0.0)
    texture: Texture = Texture((150, 140, 125), (120, 112, 100), "checker", period_m=0.3, speckle=0.2)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Two triangles: vertices (4, 3), triangles (2, 3)."""
        h = self.size_m / 2
        cx, cy = self.center_xy
        v = np.array([[cx - h, cy - h, 0], [cx + h, cy - h, 0], [cx + h, cy + h, 0], [cx - h, cy + h, 0]], float)
        return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)


@dataclasses.dataclass(eq=False)
class Scene:
    """Objects on a floor, plus the class table ``class_names[class_id - 1]``."""

    objects: list[PlacedObject]
    class_names: list[str]
    floor: Floor | None = dataclasses.field(default_factory=Floor)
    _raycaster: Any = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        ids = [o.instance_id for o in self.objects]
        if len(set(ids)) != len(ids) or any(i < 1 for i in ids):
            raise ConfigError("instance ids must be unique and >= 1")
        for o in self.objects:
            if not 1 <= o.class_id <= len(self.class_names):
                raise ConfigError(f"object {o.obj.name}: class id {o.class_id} not in the class table")

    @property
    def center_xy(self) -> np.ndarray:
        """Centroid (2,) of the objects' footprint centres, metres (origin if empty)."""
        if not self.objects:
            return np.zeros(2)
        return np.mean([o.pose[:2, 3] for o in self.objects], axis=0)

    def object_by_id(self, instance_id: int) -> PlacedObject:
        for o in self.objects:
            if o.instance_id == instance_id:
                return o
        raise KeyError(instance_id)

    def instance_table(self) -> list[dict[str, Any]]:
        """One row per object: ids, names, pose on the floor and size (metres)."""
        rows = []
        for o in self.objects:
            ext = o.obj.mesh.extent_m
            rows.append({
                "instance_id": o.instance_id,
                "class_id": o.class_id,
                "class_name": o.obj.class_name,
                "instance_name": o.obj.name,
                "x_m": float(o.pose[0, 3]),
                "y_m": float(o.pose[1, 3]),
                "yaw_rad": planar_from_pose(o.pose)[2],
                "size_x_m": float(ext[0]),
                "size_y_m": float(ext[1]),
                "size_z_m": float(ext[2]),
            })
        return rows

    def min_gap_m(self) -> float:
        """Smallest footprint separation between any two objects (inf with fewer than two)."""
        fps = [o.footprint_world() for o in self.objects]
        best = math.inf
        for i in range(len(fps)):
            for j in range(i + 1, len(fps)):
                best = min(best, polygon_gap(fps[i], fps[j]))
        return best

    def raycaster(self):  # -> occlusion_cli.sim.sensor.Raycaster (import cycle avoided)
        """The cached ray-casting structure of this scene (built on first use)."""
        if self._raycaster is None:
            from occlusion_cli.sim.sensor import Raycaster

            self._raycaster = Raycaster(self)
        return self._raycaster


def polygon_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Separating-axis gap (metres) between convex polygons (K, 2) and (M, 2).

    Positive: the polygons are apart by at least this much (it is a lower bound of their
    distance). Zero or negative: they touch or overlap.
    """
    best = -math.inf
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        lengths = np.linalg.norm(normals, axis=1)
        normals = normals[lengths > 1e-12] / lengths[lengths > 1e-12, None]
        pa = a @ normals.T
        pb = b @ normals.T
        gaps = np.maximum(pb.min(axis=0) - pa.max(axis=0), pa.min(axis=0) - pb.max(axis=0))
        best = max(best, float(gaps.max()))
    return best


def _min_gap_to(fp: np.ndarray, others: Sequence[np.ndarray]) -> float:
    return min((polygon_gap(fp, o) for o in others), default=math.inf)


def _clear(fp: np.ndarray, others: Sequence[np.ndarray], wanted_m: float) -> bool:
    """True if ``fp`` is at least ``wanted_m`` from every polygon in ``others``.

    Bounding circles first (their gap is also a lower bound of the distance), SAT only for
    the near ones.
    """
    c = fp.mean(axis=0)
    r = float(np.linalg.norm(fp - c, axis=1).max())
    for o in others:
        co = o.mean(axis=0)
        ro = float(np.linalg.norm(o - co, axis=1).max())
        if float(np.linalg.norm(c - co)) - r - ro >= wanted_m:
            continue
        if polygon_gap(fp, o) < wanted_m:
            return False
    return True


def _footprint_at(obj: ObjectInstance, x: float, y: float, yaw: float) -> np.ndarray:
    pose = yaw_pose(x, y, yaw)
    return obj.mesh.footprint() @ pose[:2, :2].T + pose[:2, 3]


def _centered(obj: ObjectInstance) -> np.ndarray:
    """Offset (2,) that moves the footprint's bounding-box centre to the local origin."""
    fp = obj.mesh.footprint()
    return -(fp.min(axis=0) + fp.max(axis=0)) / 2


def place_cluster(
    objects: Sequence[ObjectInstance],
    rng: np.random.Generator,
    class_names: Sequence[str],
    layout: str = "packed",
    spacing_m: float = 0.05,
    touch_fraction: float = 0.0,
    center_xy: tuple[float, float] = (0.0, 0.0),
    spread_m: float = 0.6,
) -> list[PlacedObject]:
    """Place ``objects`` on the floor around ``center_xy`` without interpenetration.

    ``layout``:
    - ``packed``: each object comes in from a random direction toward the cluster until its
      footprint is ``spacing_m`` from the nearest one (0 if it is one of the ``touch_fraction``
      that touch) — a compact cluster; small spacing means heavy mutual occlusion.
    - ``row``: a line along world y with gaps ``spacing_m`` (touching ones gap 0): heavy
      occlusion seen along the row, none across it.
    - ``ring``: evenly spaced on the smallest circle that keeps neighbours ``spacing_m`` apart.
    - ``scatter``: uniformly in a disc of radius ``spread_m``, at least ``spacing_m`` apart.

    Every object gets a random yaw. Instance ids are 1..len(objects) in order; class ids
    index ``class_names`` (1-based).
    """
    if layout not in LAYOUTS:
        raise ConfigError(f"unknown layout {layout!r} (known: {', '.join(LAYOUTS)})")
    if spacing_m < 0 or not 0 <= touch_fraction <= 1:
        raise ConfigError("spacing_m must be >= 0 and touch_fraction within 0-1")
    n = len(objects)
    yaws = rng.uniform(-math.pi, math.pi, size=n)
    touches = rng.uniform(size=n) < touch_fraction
    gaps = np.where(touches, CONTACT_CLEARANCE_M, max(spacing_m, CONTACT_CLEARANCE_M))
    cx, cy = center_xy
    positions: list[tuple[float, float]] = []
    placed_fps: list[np.ndarray] = []
    offsets = [_centered(o) for o in objects]

    def fp_at(i: int, x: float, y: float) -> np.ndarray:
        off = yaw_pose(0, 0, yaws[i])[:2, :2] @ offsets[i]
        return _footprint_at(objects[i], x + off[0], y + off[1], yaws[i])

    if layout == "packed":
        for i in range(n):
            if i == 0:
                positions.append((cx, cy))
                placed_fps.append(fp_at(0, cx, cy))
                continue
            theta = rng.uniform(-math.pi, math.pi)
            target = np.mean(positions, axis=0)
            direction = np.array([math.cos(theta), math.sin(theta)])
            # March in from far away, then bisect the last step to the wanted gap.
            step = 0.02
            reach = max(float(np.linalg.norm(f - target, axis=1).max()) for f in placed_fps)
            own = float(np.linalg.norm(objects[i].mesh.footprint(), axis=1).max()) + float(np.linalg.norm(offsets[i]))
            t = reach + own + gaps[i] + 2 * step
            while t > 0 and _clear(fp_at(i, *(target + direction * (t - step))), placed_fps, gaps[i]):
                t -= step
            lo, hi = t - step, t  # gap(hi) >= wanted, gap(lo) < wanted
            for _ in range(16):
                mid = (lo + hi) / 2
                if _clear(fp_at(i, *(target + direction * mid)), placed_fps, gaps[i]):
                    hi = mid
                else:
                    lo = mid
            p = target + direction * hi
            positions.append((float(p[0]), float(p[1])))
            placed_fps.append(fp_at(i, *p))
    elif layout == "row":
        y, prev_max = 0.0, 0.0
        for i in range(n):
            fp = fp_at(i, 0.0, 0.0)
            if i > 0:
                y_min = fp[:, 1].min()
                y = prev_max - y_min + gaps[i]
            positions.append((0.0, y))
            prev_max = y + fp[:, 1].max()
        shift = (positions[0][1] + positions[-1][1]) / 2
        positions = [(cx + x, cy + y - shift) for x, y in positions]
        # Nudge apart if the yawed hulls still cross (the row test is along y only).
        for i in range(1, n):
            while _min_gap_to(fp_at(i, *positions[i]), [fp_at(j, *positions[j]) for j in range(i)]) < gaps[i] - 1e-9:
                positions = positions[:i] + [(x, y + 0.002) for x, y in positions[i:]]
    elif layout == "ring":
        angles = np.arange(n) * 2 * math.pi / max(n, 1)

        def ring_at(radius: float) -> list[tuple[float, float]]:
            return [(cx + radius * math.cos(a), cy + radius * math.sin(a)) for a in angles]

        def ring_ok(radius: float) -> bool:
            fps = [fp_at(i, *p) for i, p in enumerate(ring_at(radius))]
            return all(_clear(fps[i], fps[:i], max(gaps[: i + 1])) for i in range(1, n))

        # Grow until feasible, then bisect down (the last feasible radius is kept).
        hi = 0.05
        while n > 1 and not ring_ok(hi):
            hi *= 1.5
        lo = hi / 1.5 if n > 1 and hi > 0.05 else 0.0
        for _ in range(14 if n > 1 else 0):
            mid = (lo + hi) / 2
            if ring_ok(mid):
                hi = mid
            else:
                lo = mid
        positions = ring_at(hi)
    else:  # scatter
        for i in range(n):
            for _attempt in range(2000):
                r = spread_m * math.sqrt(rng.uniform())
                a = rng.uniform(-math.pi, math.pi)
                p = (cx + r * math.cos(a), cy + r * math.sin(a))
                if _clear(fp_at(i, *p), placed_fps, gaps[i]):
                    break
            else:
                raise ConfigError(f"cannot scatter {n} objects {spacing_m} m apart within {spread_m} m")
            positions.append(p)
            placed_fps.append(fp_at(i, *p))

    if n:
        # Put the centroid of the footprint centres on center_xy (packing drifts it).
        mean = np.mean(positions, axis=0)
        positions = [(x - mean[0] + cx, y - mean[1] + cy) for x, y in positions]
    name_to_id = {name: k + 1 for k, name in enumerate(class_names)}
    placed = []
    for i, obj in enumerate(objects):
        if obj.class_name not in name_to_id:
            raise ConfigError(f"class {obj.class_name!r} is not in the class table")
        off = yaw_pose(0, 0, yaws[i])[:2, :2] @ offsets[i]
        pose = yaw_pose(positions[i][0] + off[0], positions[i][1] + off[1], yaws[i])
        placed.append(PlacedObject(i + 1, name_to_id[obj.class_name], obj, pose))
    return placed

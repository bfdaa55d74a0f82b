"""The procedural object library: household objects made by code, no files needed.

Every object lives in its own local frame: origin at the centre of its footprint on the floor,
z up, all lengths in metres. A shape is a triangle mesh whose triangles belong to *parts*
(can wall, lid, handle, ...); each part has a procedural :class:`Texture` evaluated at the 3-D
point a ray hits, so colour does not depend on tessellation. User meshes (``meshes.py``) may
carry per-face colours instead.

Eight classes with realistic sizes (ranges below, metres) and colour palettes; each instance
draws its size, colours and texture parameters from a seeded ``numpy.random.Generator``:

==================  ===============================================================
coffee_can          diameter 0.100-0.155, height 0.120-0.180, labelled wall, metal lid
paper_towel_roll    outer diameter 0.110-0.140, hollow cardboard core 0.040-0.046, height 0.22-0.28
shoe                length 0.24-0.31, width 0.085-0.110, height 0.09-0.13
space_shuttle       toy orbiter, length 0.22-0.34, wingspan 0.65 x length
cereal_box          height 0.25-0.33, width 0.17-0.22, depth 0.05-0.08
mug                 diameter 0.075-0.092, height 0.085-0.110, open top, handle
bottle              diameter 0.060-0.090, height 0.20-0.32, neck and cap
ball                diameter 0.065-0.220
==================  ===============================================================
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from occlusion_cli.errors import ConfigError

Color = tuple[int, int, int]

PATTERNS = ("solid", "stripes", "checker", "band", "sectors", "split")


@dataclasses.dataclass(frozen=True)
class Texture:
    """A procedural colour pattern over an object's local coordinates (metres).

    - ``solid``: ``base`` everywhere.
    - ``stripes``: ``accent`` where ``frac(coord[axis] / period_m) < duty``.
    - ``checker``: 3-D checkerboard of cell size ``period_m``.
    - ``band``: ``accent`` where ``lo_m <= coord[axis] <= hi_m`` (a label on a can).
    - ``sectors``: ``sectors`` alternating azimuthal slices about the local z axis (beach ball).
    - ``split``: ``accent`` where ``coord[axis] >= lo_m`` (a shuttle's black nose).

    ``speckle`` (0-1) adds a deterministic grain from an integer hash of 4 mm cells, so that
    surfaces are not perfectly uniform (as cardboard, paper and fabric are not).
    """

    base: Color
    accent: Color = (0, 0, 0)
    pattern: str = "solid"
    axis: int = 2
    period_m: float = 0.02
    duty: float = 0.5
    lo_m: float = 0.0
    hi_m: float = 0.0
    sectors: int = 6
    speckle: float = 0.0

    def __post_init__(self) -> None:
        if self.pattern not in PATTERNS:
            raise ConfigError(f"unknown texture pattern {self.pattern!r} (known: {', '.join(PATTERNS)})")

    def colors(self, local_points: np.ndarray) -> np.ndarray:
        """Colours at ``local_points`` (N, 3) metres -> (N, 3) float64 in 0-255."""
        p = np.asarray(local_points, dtype=np.float64)
        n = len(p)
        base = np.asarray(self.base, dtype=np.float64)
        accent = np.asarray(self.accent, dtype=np.float64)
        if self.pattern == "solid":
            use_accent = np.zeros(n, dtype=bool)
        elif self.pattern == "stripes":
            use_accent = np.mod(p[:, self.axis] / self.period_m, 1.0) < self.duty
        elif self.pattern == "checker":
            cells = np.floor(p / self.period_m).astype(np.int64)
            use_accent = (cells.sum(axis=1) % 2) == 1
        elif self.pattern == "band":
            c = p[:, self.axis]
            use_accent = (c >= self.lo_m) & (c <= self.hi_m)
        elif self.pattern == "sectors":
            angle = np.arctan2(p[:, 1], p[:, 0]) + np.pi
            use_accent = (np.floor(angle / (2 * np.pi / self.sectors)).astype(np.int64) % 2) == 1
        else:  # split
            use_accent = p[:, self.axis] >= self.lo_m
        out = np.where(use_accent[:, None], accent[None, :], base[None, :])
        if self.speckle > 0:
            out = out * (1.0 + self.speckle * (_cell_hash(p, 0.004)[:, None] - 0.5))
        return np.clip(out, 0.0, 255.0)


def _cell_hash(points: np.ndarray, cell_m: float) -> np.ndarray:
    """A deterministic value in [0, 1) per ``cell_m`` cube: integer hashing, no RNG state."""
    cells = np.floor(points / cell_m).astype(np.int64)
    h = (cells[:, 0] * 73856093) ^ (cells[:, 1] * 19349663) ^ (cells[:, 2] * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h >> 8) & 0xFFFF).astype(np.float64) / 65536.0


@dataclasses.dataclass(eq=False)
class ObjectMesh:
    """A triangle mesh in the object's local frame (origin on the floor, z up, metres).

    - ``vertices``: (V, 3) float64.
    - ``triangles``: (T, 3) int32 vertex indices.
    - ``parts``: (T,) int32, index into ``textures`` for each triangle.
    - ``textures``: one :class:`Texture` per part.
    - ``face_colors``: optional (T, 3) uint8 colours that override the textures (user meshes).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    parts: np.ndarray
    textures: tuple[Texture, ...]
    face_colors: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int32)
        self.parts = np.ascontiguousarray(self.parts, dtype=np.int32)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices must have shape (V, 3), got {self.vertices.shape}")
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3 or len(self.triangles) == 0:
            raise ValueError(f"triangles must have shape (T, 3), T > 0, got {self.triangles.shape}")
        if self.parts.shape != (len(self.triangles),):
            raise ValueError("parts must hold one part index per triangle")
        if self.face_colors is None and (self.parts.min() < 0 or self.parts.max() >= len(self.textures)):
            raise ValueError("a part index has no texture")

    @property
    def extent_m(self) -> np.ndarray:
        """Axis-aligned size (3,) metres: x, y, z."""
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)

    def footprint(self) -> np.ndarray:
        """Convex hull of the mesh projected on the floor: (K, 2) metres, counter-clockwise."""
        return convex_hull_2d(self.vertices[:, :2])

    def colors_at(self, local_points: np.ndarray, triangle_ids: np.ndarray) -> np.ndarray:
        """Surface colour (N, 3) float64 0-255 at local points (N, 3) on triangles (N,)."""
        if self.face_colors is not None:
            return self.face_colors[triangle_ids].astype(np.float64)
        out = np.empty((len(local_points), 3), dtype=np.float64)
        part_of_point = self.parts[triangle_ids]
        for part, texture in enumerate(self.textures):
            sel = part_of_point == part
            if sel.any():
                out[sel] = texture.colors(local_points[sel])
        return out


@dataclasses.dataclass(eq=False)
class ObjectInstance:
    """One object: a unique ``name`` (e.g. ``coffee_can_003``), its class, mesh and the size
    parameters it was drawn with (metres, for the dataset tables)."""

    name: str
    class_name: str
    mesh: ObjectMesh
    params: dict[str, float] = dataclasses.field(default_factory=dict)


# --- mesh building blocks ---------------------------------------------------------------


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Convex hull of (N, 2) points, (K, 2) counter-clockwise (Andrew's monotone chain)."""
    pts = np.unique(np.round(np.asarray(points, dtype=np.float64), 9), axis=0)
    if len(pts) < 3:
        return pts

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


@dataclasses.dataclass
class _Builder:
    """Accumulates triangle soups with a part index per triangle."""

    vertices: list[np.ndarray] = dataclasses.field(default_factory=list)
    triangles: list[np.ndarray] = dataclasses.field(default_factory=list)
    parts: list[np.ndarray] = dataclasses.field(default_factory=list)
    count: int = 0

    def add(self, vertices: np.ndarray, triangles: np.ndarray, part: int | np.ndarray) -> None:
        self.vertices.append(vertices)
        self.triangles.append(triangles + self.count)
        self.parts.append(np.broadcast_to(np.asarray(part, dtype=np.int32), (len(triangles),)))
        self.count += len(vertices)

    def build(self, textures: Sequence[Texture]) -> ObjectMesh:
        return ObjectMesh(
            np.concatenate(self.vertices),
            np.concatenate(self.triangles),
            np.concatenate(self.parts),
            tuple(textures),
        )


def lathe(
    profile_rz: Sequence[tuple[float, float]],
    segments: int = 48,
    closed: bool = False,
    edge_parts: Sequence[int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface of revolution about z of a profile of (radius, z) points (metres).

    Returns vertices (K*segments, 3), triangles and a part per triangle (the part of the
    profile edge it comes from; ``edge_parts`` has one entry per edge, default 0). A closed
    profile (a hollow tube) joins the last point back to the first.
    """
    prof = np.asarray(profile_rz, dtype=np.float64)
    k = len(prof)
    phi = np.arange(segments) * (2 * np.pi / segments)
    verts = np.stack(
        [
            (prof[:, 0:1] * np.cos(phi)[None, :]).ravel(),
            (prof[:, 0:1] * np.sin(phi)[None, :]).ravel(),
            np.repeat(prof[:, 1], segments),
        ],
        axis=1,
    )
    n_edges = k if closed else k - 1
    parts_per_edge = np.zeros(n_edges, dtype=np.int32) if edge_parts is None else np.asarray(edge_parts)
    if len(parts_per_edge) != n_edges:
        raise ValueError(f"edge_parts needs {n_edges} entries")
    tris, parts = [], []
    j = np.arange(segments)
    jn = (j + 1) % segments
    for e in range(n_edges):
        a, b = e, (e + 1) % k
        q00, q01 = a * segments + j, a * segments + jn
        q10, q11 = b * segments + j, b * segments + jn
        tris.append(np.stack([q00, q01, q11], axis=1))
        tris.append(np.stack([q00, q11, q10], axis=1))
        parts.append(np.full(2 * segments, parts_per_edge[e], dtype=np.int32))
    return verts, np.concatenate(tris).astype(np.int32), np.concatenate(parts)


def box(lo: Sequence[float], hi: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box from corner ``lo`` to ``hi`` (metres): 8 vertices, 12 triangles."""
    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
    verts = lo_a + corners * (hi_a - lo_a)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return verts, np.array(tris, dtype=np.int32)


def prism(polygon: np.ndarray, lo: float, hi: float, axes: tuple[int, int, int] = (0, 1, 2)) -> tuple[np.ndarray, np.ndarray]:
    """Extrude a convex polygon (K, 2) from ``lo`` to ``hi`` along axis ``axes[2]``.

    The polygon's coordinates go to ``axes[0]`` and ``axes[1]``.
    """
    poly = np.asarray(polygon, dtype=np.float64)
    k = len(poly)
    verts = np.zeros((2 * k, 3))
    for layer, h in enumerate((lo, hi)):
        verts[layer * k : (layer + 1) * k, axes[0]] = poly[:, 0]
        verts[layer * k : (layer + 1) * k, axes[1]] = poly[:, 1]
        verts[layer * k : (layer + 1) * k, axes[2]] = h
    tris = []
    for i in range(k):
        a, b = i, (i + 1) % k
        tris += [(a, b, k + b), (a, k + b, k + a)]
    for i in range(1, k - 1):
        tris += [(0, i + 1, i), (k, k + i, k + i + 1)]
    return verts, np.array(tris, dtype=np.int32)


def _jitter(rng: np.random.Generator, color: Color, amount: int = 14) -> Color:
    c = np.clip(np.asarray(color) + rng.integers(-amount, amount + 1, size=3), 0, 255)
    return (int(c[0]), int(c[1]), int(c[2]))


def _pick(rng: np.random.Generator, palette: Sequence[Color]) -> Color:
    return _jitter(rng, palette[int(rng.integers(len(palette)))])


# --- the classes ------------------------------------------------------------------------


def _coffee_can(rng: np.random.Generator) -> tuple[ObjectMesh, dict[str, float]]:
    d = float(rng.uniform(0.100, 0.155))
    h = float(rng.uniform(0.120, 0.180))
    r = d / 2
    lip = 0.003
    prof = [(0.0, 0.0), (r - lip, 0.0), (r, lip), (r, h - lip), (r - lip, h), (0.0, h)]
    v, t, p = lathe(prof, 48, edge_parts=[1, 1, 0, 1, 1])
    label = _pick(rng, [(200, 30, 30), (20, 40, 140), (25, 25, 25), (210, 170, 40), (30, 110, 50)])
    accent = _pick(rng, [(235, 225, 200), (240, 240, 240), (200, 160, 60), (120, 20, 20)])
    lo = float(rng.uniform(0.15, 0.35)) * h
    hi = float(rng.uniform(0.65, 0.85)) * h
    wall = Texture(label, accent, "band", axis=2, lo_m=lo, hi_m=hi, speckle=0.08)
    lid = Texture(_pick(rng, [(170, 170, 175), (120, 120, 125), (190, 160, 90)]), speckle=0.05)
    b = _Builder()
    b.add(v, t, p)
    return b.build([wall, lid]), {"diameter_m": d, "height_m": h}


def _paper_towel_roll(rng: np.random.Generator) -> tuple[ObjectMesh, dict[str, float]]:
    ro = float(rng.uniform(0.110, 0.140)) / 2
    ri = float(rng.uniform(0.040, 0.046)) / 2
    h = float(rng.uniform(0.22, 0.28))
    # Closed profile: bottom ring, outer wall, top ring, inner (cardboard) wall.
    v, t, p = lathe([(ri, 0.0), (ro, 0.0), (ro, h), (ri, h)], 48, closed=True, edge_parts=[0, 0, 0, 1])
    paper = _pick(rng, [(240, 240, 235), (235, 232, 220), (225, 235, 240)])
    print_color = _pick(rng, [(120, 170, 210), (160, 200, 140), (230, 180, 190), (230, 230, 225)])
    sheet = Texture(paper, print_color, "stripes", axis=2, period_m=float(rng.uniform(0.02, 0.03)),
                    duty=0.12, speckle=0.06)
    core = Texture(_jitter(rng, (150, 110, 70)), speckle=0.15)
    b = _Builder()
    b.add(v, t, p)
    return b.build([sheet, core]), {"outer_diameter_m": 2 * ro, "core_diameter_m": 2 * ri, "height_m": h}


def _dome(a: float, b: float, c: float, cx: float, z0: float, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Upper half ellipsoid with semi-axes a, b, c (metres), base centre (cx, 0, z0)."""
    ang = np.linspace(0.0, np.pi / 2, 9)
    v, t, _ = lathe(list(zip(np.cos(ang), np.sin(ang), strict=True)), segments)
    v = v * np.array([a, b, c]) + np.array([cx, 0.0, z0])
    return v, t


def _shoe(rng: np.random.Generator) -> tuple[ObjectMesh, dict[str, float]]:
    length = float(rng.uniform(0.24, 0.31))
    width = float(rng.uniform(0.085, 0.110))
    height = float(rng.uniform(0.09, 0.13))
    sole_h = float(rng.uniform(0.018, 0.03))
    b = _Builder()
    v, t = box((-length / 2, -width / 2, 0.0), (length / 2, width / 2, sole_h))
    b.add(v, t, 0)
    v, t = _dome(0.42 * length, 0.48 * width, 0.45 * (height - sole_h), 0.06 * length, sole_h)
    b.add(v, t, 1)
    v, t = _dome(0.26 * length, 0.46 * width, height - sole_h, -0.22 * length, sole_h)
    b.add(v, t, 1)
    sole = Texture(_pick(rng, [(240, 240, 240), (30, 30, 30), (110, 80, 60)]), speckle=0.05)
    upper_c = _pick(rng, [(30, 60, 150), (200, 40, 40), (40, 40, 40), (150, 110, 70), (230, 230, 230)])
    accent = _pick(rng, [(240, 240, 240), (20, 20, 20), (240, 200, 40)])
    upper = Texture(upper_c, accent, "stripes", axis=0, period_m=float(rng.uniform(0.03, 0.05)),
                    duty=0.2, speckle=0.15)
    return b.build([sole, upper]), {"length_m": length, "width_m": width, "height_m": height}


def _space_shuttle(rng: np.random.Generator) -> tuple[ObjectMesh, dict[str, float]]:
    length = float(rng.uniform(0.22, 0.34))
    radius = float(rng.uniform(0.075, 0.09)) * length
    gear = 0.012 * length
    span = float(rng.uniform(0.6, 0.7)) * length
    x0 = -length / 2
    # Fuselage: lathe along its own axis s (tail 0 -> nose length), then s -> x.
    prof = [(0.0, 0.0), (radius, 0.0), (radius, 0.70 * length), (0.8 * radius, 0.85 * length),
            (0.45 * radius, 0.95 * length), (0.0, length)]
    v, t, _ = lathe(prof, 32)
    fus = np.stack([v[:, 2] + x0, v[:, 0], v[:, 1] + radius + gear], axis=1)
    b = _Builder()
    b.add(fus, t, 0)
    zw = gear + 0.45 * radius
    wing = np.array([[x0 + 0.02 * length, -span / 2], [x0 + 0.16 * length, -span / 2],
                     [x0 + 0.66 * length, 0.0], [x0 + 0.16 * length, span / 2],
                     [x0 + 0.02 * length, span / 2]])
    v, t = prism(wing, zw, zw + 0.035 * length)
    b.add(v, t, 1)
    zt = gear + 1.6 * radius
    fin = np.array([[x0, zt], [x0 + 0.25 * length, zt], [x0 + 0.06 * length, zt + 0.3 * length],
                    [x0, zt + 0.3 * length]])
    v, t = prism(fin, -0.012 * length, 0.012 * length, axes=(0, 2, 1))
    b.add(v, t, 2)
    white = _pick(rng, [(235, 235, 235), (215, 215, 220)])
    black = _jitter(rng, (35, 35, 40), 10)
    nose = Texture(white, black, "split", axis=0, lo_m=float(rng.uniform(0.25, 0.32)) * length, speckle=0.05)
    wings = Texture(white, black, "split", axis=0, lo_m=float(rng.uniform(0.05, 0.12)) * length, speckle=0.05)
    tail = Texture(white, _pick(rng, [(30, 30, 120), (180, 30, 30), (35, 35, 40)]), "band", axis=2,
                   lo_m=zt + 0.2 * length, hi_m=zt + 0.3 * length, speckle=0.05)
    return b.build([nose, wings, tail]), {"length_m": length, "wingspan_m": span, "height_m": zt + 0.3 * length}


def _cereal_box(rng: np.random.Generator) -> tuple[ObjectMesh, dict[str, float]]:
    h = float(rng.uniform(0.25, 0.33))
    w = float(rng.uniform(0.17, 0.22))
    d = float(rng.uniform(0.05, 0.08))
    v, t = box((-d / 2, -w / 2, 0.0), (d / 2, w / 2, h))
    base = _pick(rng, [(220, 180, 30), (200, 40, 40), (40, 120, 200), (240, 120, 20), (60, 160, 60)])
    accent = _pick(rng, [(250, 250, 250), (200, 40, 40), (30, 30, 120), (240, 220, 60)])
    if rng.uniform() < 0.5:
        tex = Texture(base, accent, "checker", period_m=float(rng.uniform(0.03, 0.06)), speckle=0.1)
    else:
        tex = Texture(base, accent, "band", axis=2, lo_m=float(rng.uniform(0.3, 0.5)) * h,
                      hi_m=float(rng.uniform(0.6, 0.85)) * h, speckle=0.1)
    b = _Builder()
    b.add(v, t, 0)
    return b.build([tex]), {"height_m": h, "width_m": w, "depth_m": d}


def _mug(rng: np.random.Generator) -> tuple[ObjectMesh, dict[str, float]]:
    d = float(rng.uniform(0.075, 0.092))
    h = float(rng.uniform(0.085, 0.110))
    r = d / 2
    wall = 0.005
    prof = [(0.0, 0.0), (r, 0.0), (r, h), (r - wall, h), (r - wall, 0.008), (0.0, 0.008)]
    v, t, p = lathe(prof, 48, edge_parts=[0, 0, 0, 1, 1])
    b = _Builder()
    b.add(v, t, p)
    # Handle: a torus about y, centred on the wall at x = r.
    hr = float(rng.uniform(0.28, 0.36)) * h
    a = 0.006
    ang = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    tv, tt, _ = lathe(list(zip(hr + a * np.cos(ang), a * np.sin(ang), strict=True)), 24, closed=True)
    handle = np.stack([tv[:, 0] + r, tv[:, 2], tv[:, 1] + h / 2], axis=1)
    b.add(handle, tt, 0)
    outer = _pick(rng, [(240, 240, 240), (200, 40, 40), (40, 80, 160), (30, 30, 30), (230, 200, 60)])
    accent = _pick(rng, [(30, 30, 30), (240, 240, 240), (200, 40, 40)])
    if rng.uniform() < 0.5:
        tex = Texture(outer, accent, "band", axis=2, lo_m=0.4 * h, hi_m=0.6 * h, speckle=0.04)
    else:
        tex = Texture(outer, speckle=0.04)
    inside = Texture(_jitter(rng, (235, 235, 230)), speckle=0.03)
    return b.build([tex, inside]), {"diameter_m": d, "height_m": h}


def _bottle(rng: np.random.Generator) -> tuple[ObjectMesh, dict[str, float]]:
    d = float(rng.uniform(0.060, 0.090))
    h = float(rng.uniform(0.20, 0.32))
    r = d / 2
    rn = float(rng.uniform(0.28, 0.38)) * r
    shoulder = float(rng.uniform(0.55, 0.68)) * h
    prof = [(0.0, 0.0), (r, 0.0), (r, shoulder), (rn, shoulder + 0.18 * h), (rn, 0.93 * h),
            (rn + 0.002, 0.93 * h), (rn + 0.002, h), (0.0, h)]
    v, t, p = lathe(prof, 40, edge_parts=[0, 0, 0, 0, 1, 1, 1])
    body = _pick(rng, [(40, 140, 60), (120, 70, 30), (200, 200, 210), (40, 90, 170), (230, 200, 40)])
    label = _pick(rng, [(240, 240, 240), (200, 30, 30), (30, 30, 30), (250, 200, 40)])
    tex = Texture(body, label, "band", axis=2, lo_m=float(rng.uniform(0.15, 0.25)) * h,
                  hi_m=float(rng.uniform(0.4, 0.5)) * h, speckle=0.05)
    cap = Texture(_pick(rng, [(250, 250, 250), (200, 30, 30), (30, 60, 160), (20, 20, 20)]))
    b = _Builder()
    b.add(v, t, p)
    return b.build([tex, cap]), {"diameter_m": d, "height_m": h}


def _ball(rng: np.random.Generator) -> tuple[ObjectMesh, dict[str, float]]:
    d = float(rng.uniform(0.065, 0.220))
    r = d / 2
    ang = np.linspace(0.0, np.pi, 25)
    v, t, _ = lathe(list(zip(r * np.sin(ang), r - r * np.cos(ang), strict=True)), 48)
    base = _pick(rng, [(210, 220, 40), (220, 40, 40), (40, 90, 200), (240, 240, 240), (240, 130, 20)])
    accent = _pick(rng, [(240, 240, 240), (30, 30, 30), (40, 160, 60), (230, 200, 40)])
    choice = int(rng.integers(3))
    if choice == 0:
        tex = Texture(base, accent, "sectors", sectors=int(rng.choice([4, 6, 8])), speckle=0.04)
    elif choice == 1:
        tex = Texture(base, accent, "band", axis=2, lo_m=0.4 * d, hi_m=0.6 * d, speckle=0.04)
    else:
        tex = Texture(base, speckle=0.08)
    b = _Builder()
    b.add(v, t, 0)
    return b.build([tex]), {"diameter_m": d}


# Class ids are the 1-based positions in this table; 0 means "no object" (floor, nothing).
OBJECT_CLASSES: dict[str, Callable[[np.random.Generator], tuple[ObjectMesh, dict[str, float]]]] = {
    "coffee_can": _coffee_can,
    "paper_towel_roll": _paper_towel_roll,
    "shoe": _shoe,
    "space_shuttle": _space_shuttle,
    "cereal_box": _cereal_box,
    "mug": _mug,
    "bottle": _bottle,
    "ball": _ball,
}


def class_names() -> list[str]:
    """Names of the built-in classes, in class-id order (id = position + 1)."""
    return list(OBJECT_CLASSES)


class Strata:
    """The strata of ``count`` instances drawn together: for the k-th scalar uniform draw of
    every instance, a random permutation of 0..count-1 (made from ``rng`` the first time any
    instance asks for draw k), so that instance j's k-th draw falls in part ``perm_k[j]`` of
    ``count`` equal parts of its range: a Latin hypercube over the instances."""

    def __init__(self, rng: np.random.Generator, count: int) -> None:
        if count < 1:
            raise ConfigError(f"stratified draws need at least one instance, got {count}")
        self.count = count
        self._rng = rng
        self._perms: list[np.ndarray] = []

    def part(self, k: int, index: int) -> int:
        while len(self._perms) <= k:
            self._perms.append(self._rng.permutation(self.count))
        return int(self._perms[k][index])


class StratifiedDraws:
    """Instance ``index`` of ``strata.count``'s generator, its scalar ``uniform(low, high)``
    draws stratified across the instances (:class:`Strata`): its k-th lies uniformly within
    part ``strata.part(k, index)`` of ``count`` equal parts of [low, high). Each instance's
    parameters keep their uniform distribution, while the instances together cover every
    range evenly (independent draws of five instances span two thirds of a range on average;
    docs/simulator.md). The builders draw their sizes first, so size k is the same quantity
    in every instance of a class; every other method is the wrapped generator's."""

    def __init__(self, rng: np.random.Generator, index: int, strata: Strata) -> None:
        if not 0 <= index < strata.count:
            raise ConfigError(f"instance {index} of {strata.count} stratified draws")
        self._rng, self._index, self._strata, self._k = rng, index, strata, 0

    def uniform(self, low: float = 0.0, high: float = 1.0, size: Any = None) -> Any:
        if size is not None:  # arrays are not stratified
            return self._rng.uniform(low, high, size)
        part = self._strata.part(self._k, self._index)
        self._k += 1
        return low + (high - low) * ((part + float(self._rng.uniform())) / self._strata.count)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._rng, name)


def make_object(class_name: str, rng: np.random.Generator | StratifiedDraws, name: str | None = None) -> ObjectInstance:
    """Draw one instance of ``class_name`` (size, colours, texture) from ``rng`` (a Generator,
    or a :class:`StratifiedDraws` for one of a class's instances drawn together)."""
    try:
        builder = OBJECT_CLASSES[class_name]
    except KeyError:
        raise ConfigError(
            f"unknown object class {class_name!r} (built in: {', '.join(OBJECT_CLASSES)})"
        ) from None
    mesh, params = builder(rng)  # type: ignore[arg-type]  # StratifiedDraws stands in for a Generator
    return ObjectInstance(name or class_name, class_name, mesh, params)

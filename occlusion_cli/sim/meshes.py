"""User meshes as simulator objects: OBJ, PLY, STL, OFF or glTF files read with open3d.

A loaded mesh is moved into the object convention (z up, footprint centred on the origin, lowest
point on the floor z = 0) and scaled by ``scale`` (file units -> metres). Colour comes from the
file when it has any (per-vertex colours averaged per face, or a texture image sampled at each
face's mean UV), else from ``color`` (a solid :class:`~occlusion_cli.sim.objects.Texture`).
glTF is y-up by specification, so ``up_axis`` defaults to ``"y"`` for .gltf/.glb and ``"z"``
otherwise (the scanned YCB meshes are z-up, in metres).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from occlusion_cli.errors import InputError
from occlusion_cli.sim.objects import ObjectInstance, ObjectMesh, Texture

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".gltf", ".glb")


def load_mesh_object(
    path: str | os.PathLike[str],
    class_name: str,
    name: str | None = None,
    *,
    scale: float = 1.0,
    up_axis: str | None = None,
    color: tuple[int, int, int] = (170, 170, 170),
    use_file_colors: bool = True,
) -> ObjectInstance:
    """Read a triangle mesh file as an :class:`ObjectInstance` of class ``class_name``.

    Raises :class:`InputError` naming the file when it is missing, of an unknown kind, or
    holds no triangles.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(p, f"not a mesh file this simulator reads (suffix {suffix!r}; known: {', '.join(MESH_SUFFIXES)})")
    if not p.is_file():
        raise InputError(p, "mesh file not found")
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(p, f"scale must be > 0, got {scale}")
    up = up_axis or ("y" if suffix in (".gltf", ".glb") else "z")
    if up not in ("x", "y", "z"):
        raise InputError(p, f"up_axis must be x, y or z, got {up!r}")

    import open3d as o3d

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh = o3d.io.read_triangle_mesh(str(p), enable_post_processing=False)  # type: ignore[arg-type]
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    triangles = np.asarray(mesh.triangles, dtype=np.int64)
    if len(vertices) == 0 or len(triangles) == 0:
        raise InputError(p, "the file holds no triangles")
    if not np.all(np.isfinite(vertices)):
        raise InputError(p, "the mesh has non-finite vertex coordinates")
    if triangles.min() < 0 or triangles.max() >= len(vertices):
        raise InputError(p, "a triangle refers to a vertex that does not exist")

    # Rotate the file's up axis onto z (right-handed, a quarter turn).
    if up == "y":
        vertices = np.column_stack([vertices[:, 0], -vertices[:, 2], vertices[:, 1]])
    elif up == "x":
        vertices = np.column_stack([vertices[:, 1], vertices[:, 2], vertices[:, 0]])
    vertices = vertices * scale
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    vertices = vertices - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])

    face_colors = None
    if use_file_colors:
        face_colors = _face_colors(mesh, triangles, color)
    params = {"size_x_m": float(hi[0] - lo[0]), "size_y_m": float(hi[1] - lo[1]), "size_z_m": float(hi[2] - lo[2])}
    obj_mesh = ObjectMesh(
        vertices,
        triangles.astype(np.int32),
        np.zeros(len(triangles), dtype=np.int32),
        (Texture(tuple(int(c) for c in color), speckle=0.05),),  # type: ignore[arg-type]
        face_colors=face_colors,
    )
    return ObjectInstance(name or p.stem, class_name, obj_mesh, params)


def _face_colors(mesh, triangles: np.ndarray, fallback: tuple[int, int, int]) -> np.ndarray | None:
    """Per-face colours (T, 3) uint8 from vertex colours or texture images, or None.

    Texture images are picked per face by its material id; open3d has already flipped the
    image rows to match the UVs, so row = v * (height - 1) (checked on the YCB banana, whose
    faces come out yellow this way and dark the other way).
    """
    if mesh.has_vertex_colors():
        vc = np.asarray(mesh.vertex_colors, dtype=np.float64)
        return np.clip(np.round(vc[triangles].mean(axis=1) * 255), 0, 255).astype(np.uint8)
    uvs = np.asarray(mesh.triangle_uvs, dtype=np.float64)
    images = [np.asarray(t) for t in mesh.textures]
    if len(uvs) != 3 * len(triangles) or not any(im.ndim == 3 and im.size for im in images):
        return None
    material = np.asarray(mesh.triangle_material_ids, dtype=np.int64)
    if material.shape != (len(triangles),):
        material = np.zeros(len(triangles), dtype=np.int64)
    mean_uv = np.mod(uvs.reshape(-1, 3, 2).mean(axis=1), 1.0)
    out = np.tile(np.asarray(fallback, dtype=np.uint8), (len(triangles), 1))
    for mid, image in enumerate(images):
        sel = material == mid
        if not sel.any() or image.ndim != 3 or image.shape[0] < 2 or image.shape[1] < 2:
            continue
        if image.dtype != np.uint8:
            image = np.clip(image * (255.0 if image.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
        h, w = image.shape[:2]
        cols = np.clip(np.round(mean_uv[sel, 0] * (w - 1)).astype(int), 0, w - 1)
        rows = np.clip(np.round(mean_uv[sel, 1] * (h - 1)).astype(int), 0, h - 1)
        out[sel] = image[rows, cols, :3]
    return out

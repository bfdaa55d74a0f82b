"""Top-down figures of a circling robot, in the world frame (metres).

- :func:`plot_aim`: one frame like the paper's Fig. 5: robot blue (with its heading and the
  camera's field of view), objects green, their convex hull, centroid red, aiming circle yellow,
  aiming point cyan, and the line R -> A.
- :func:`plot_trajectories`: recorded and what-if paths around the objects and the circle.

Both write PNG (or any format matplotlib knows from the suffix) atomically and import matplotlib
(Agg backend) only when called.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence

import numpy as np

from occlusion_cli.io.atomic import atomic_write_bytes

ROBOT = "tab:blue"
OBJECTS = "tab:green"
CENTROID = "red"
CIRCLE = "gold"
AIM = "cyan"


def _figure():
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.5, 5.0), dpi=100)
    return fig, fig.add_subplot(1, 1, 1)


def _save(fig, path: str | os.PathLike[str]) -> None:
    buffer = io.BytesIO()
    suffix = os.fspath(path).rsplit(".", 1)[-1].lower()
    fig.savefig(buffer, format=suffix if suffix in ("png", "svg", "pdf") else "png", bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())


def _thin(points_xy: np.ndarray, limit: int = 4000) -> np.ndarray:
    if len(points_xy) <= limit:
        return points_xy
    return points_xy[np.linspace(0, len(points_xy) - 1, limit).astype(int)]


def _objects_and_circle(ax, objects_xy: np.ndarray, centroid_xy: np.ndarray, radius_m: float) -> None:
    """The object points (N, 2), the aiming circle and its centre C (world, metres)."""
    pts = _thin(np.asarray(objects_xy, dtype=float).reshape(-1, 2))
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], ".", color=OBJECTS, markersize=2, label="objects")
    t = np.linspace(0, 2 * math.pi, 200)
    cx, cy = (float(v) for v in centroid_xy)
    ax.plot(cx + radius_m * np.cos(t), cy + radius_m * np.sin(t), "-", color=CIRCLE, lw=2,
            label=f"aiming circle r = {radius_m:.2f} m")
    ax.plot([cx], [cy], "o", color=CENTROID, markersize=6, label="centroid C")


def _finish(fig, ax, path: str | os.PathLike[str], title: str) -> None:
    """Equal axes in metres, grid, legend, title; then write the file."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=7, framealpha=0.8)
    if title:
        ax.set_title(title, fontsize=9)
    _save(fig, path)


def _robot(ax, pose: np.ndarray, camera_yaw_rad: float | None, h_fov_deg: float, size: float) -> None:
    x, y, yaw = (float(v) for v in pose)
    ax.plot([x], [y], "o", color=ROBOT, markersize=8, label="robot R", zorder=5)
    ax.annotate("", xy=(x + size * math.cos(yaw), y + size * math.sin(yaw)), xytext=(x, y),
                arrowprops={"arrowstyle": "->", "color": ROBOT, "lw": 1.5}, zorder=5)
    if camera_yaw_rad is not None:
        half = math.radians(h_fov_deg) / 2
        for side in (-half, half):
            a = yaw + camera_yaw_rad + side
            ax.plot([x, x + 1.6 * size * math.cos(a)], [y, y + 1.6 * size * math.sin(a)],
                    color=ROBOT, lw=0.8, ls=":", zorder=4)


def plot_aim(
    path: str | os.PathLike[str],
    pose: np.ndarray,
    objects_xy: np.ndarray,
    centroid_xy: np.ndarray,
    radius_m: float,
    aim_xy: np.ndarray,
    hull_xy: np.ndarray | None = None,
    *,
    camera_yaw_rad: float | None = math.pi / 2,
    h_fov_deg: float = 58.0,
    title: str = "",
) -> None:
    """One frame's aiming geometry (world frame, metres); see the module docstring.

    ``pose`` (3,); ``objects_xy`` (N, 2); ``centroid_xy``, ``aim_xy`` (2,); ``hull_xy`` (H, 2).
    """
    fig, ax = _figure()
    _objects_and_circle(ax, objects_xy, centroid_xy, radius_m)
    if hull_xy is not None and len(hull_xy) >= 2:
        h = np.vstack([hull_xy, hull_xy[:1]])
        ax.plot(h[:, 0], h[:, 1], "-", color=OBJECTS, lw=1)
    ax.plot([pose[0], aim_xy[0]], [pose[1], aim_xy[1]], "--", color="gray", lw=1)
    ax.plot([aim_xy[0]], [aim_xy[1]], "o", color=AIM, markeredgecolor="k", markersize=8, label="aiming point A")
    _robot(ax, np.asarray(pose, dtype=float), camera_yaw_rad, h_fov_deg, 0.25 * max(radius_m, 0.4))
    _finish(fig, ax, path, title)


def plot_trajectories(
    path: str | os.PathLike[str],
    paths: Sequence[tuple[str, np.ndarray]],
    objects_xy: np.ndarray,
    centroid_xy: np.ndarray,
    radius_m: float,
    *,
    title: str = "",
) -> None:
    """Several labelled paths, each (T, 3) or (T, 2) world poses, around the objects and circle."""
    fig, ax = _figure()
    _objects_and_circle(ax, objects_xy, centroid_xy, radius_m)
    styles = ["-", "--", "-.", ":"]
    colors = [ROBOT, "tab:purple", "tab:orange", "tab:brown"]
    for i, (label, poses) in enumerate(paths):
        p = np.asarray(poses, dtype=float)
        if len(p) == 0:
            continue
        ax.plot(p[:, 0], p[:, 1], styles[i % 4], color=colors[i % 4], lw=1.3, label=label)
        ax.plot([p[0, 0]], [p[0, 1]], "s", color=colors[i % 4], markersize=5)
    _finish(fig, ax, path, title)

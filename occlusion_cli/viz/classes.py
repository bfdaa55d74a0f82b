"""Figures of classification results: camera views coloured by class (like the paper's
Figs. 6-8), recognition along a circling run, and recognition against the number of frames
fused (moving against standing still).

matplotlib (Agg backend) is imported only when a function is called; files are written
atomically through :mod:`occlusion_cli.viz.topdown`'s helpers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from occlusion_cli.viz.topdown import _save

# One colour per class index, as the paper's Fig. 3 gives each object a colour code.
CLASS_COLORS = np.array([
    [0.12, 0.47, 0.71], [1.00, 0.50, 0.05], [0.17, 0.63, 0.17], [0.84, 0.15, 0.16],
    [0.58, 0.40, 0.74], [0.55, 0.34, 0.29], [0.89, 0.47, 0.76], [0.74, 0.74, 0.13],
    [0.09, 0.75, 0.81], [0.50, 0.50, 0.50],
])


def _class_image(depth: np.ndarray, class_index: np.ndarray) -> np.ndarray:
    """RGB image (H, W, 3): class colours where class_index >= 0, grey depth shading elsewhere,
    white where there is no return."""
    h, w = depth.shape
    img = np.ones((h, w, 3))
    finite = np.isfinite(depth)
    if finite.any():
        lo, hi = np.nanpercentile(depth[finite], [1, 99])
        shade = 0.85 - 0.5 * np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
        img[finite] = shade[finite, None]
    labelled = class_index >= 0
    img[labelled] = CLASS_COLORS[class_index[labelled] % len(CLASS_COLORS)]
    return img


def _object_window(*class_images: np.ndarray, margin: float = 0.25) -> tuple[slice, slice]:
    """Rows and columns around every labelled pixel (plus a margin), so small objects far away
    fill the picture; the whole image when nothing is labelled."""
    labelled = np.zeros_like(class_images[0], dtype=bool)
    for img in class_images:
        labelled |= img >= 0
    if not labelled.any():
        return slice(None), slice(None)
    h, w = labelled.shape
    r = np.flatnonzero(labelled.any(axis=1))
    c = np.flatnonzero(labelled.any(axis=0))
    pad_r = int(margin * (r[-1] - r[0] + 1)) + 2
    pad_c = int(margin * (c[-1] - c[0] + 1)) + 2
    return (slice(max(r[0] - pad_r, 0), min(r[-1] + pad_r + 1, h)),
            slice(max(c[0] - pad_c, 0), min(c[-1] + pad_c + 1, w)))


def plot_class_view(
    path: str | os.PathLike[str],
    depth: np.ndarray,
    truth_class: np.ndarray,
    predicted_class: np.ndarray,
    classes: Sequence[str],
    *,
    title: str = "",
) -> None:
    """Ground truth beside prediction for one organized frame.

    ``depth`` (H, W) metres (NaN = no return); ``truth_class``, ``predicted_class`` (H, W) int
    class indices into ``classes`` (-1 = none).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    rows, cols = _object_window(truth_class, predicted_class)
    fig = Figure(figsize=(10, 4.3), dpi=100)
    for i, (img, name) in enumerate([(truth_class, "ground truth"), (predicted_class, "predicted class")]):
        ax = fig.add_subplot(1, 2, i + 1)
        ax.imshow(_class_image(depth, img)[rows, cols], interpolation="nearest")
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    handles = [Patch(color=CLASS_COLORS[i % len(CLASS_COLORS)], label=c) for i, c in enumerate(classes)]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(classes), 6), fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.02, right=0.98, top=0.88, bottom=0.12, wspace=0.04)
    _save(fig, path)


def _count_plot(path: str | os.PathLike[str], xlabel: str, ylabel: str, objects_total: int | None,
                draw: Callable[[Any], None]) -> None:
    """A small count-against-progress figure: ``draw(ax)`` adds the lines; the cluster's object
    count, grid, labels and legend are common to both such figures."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 3.4), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    draw(ax)
    if objects_total is not None:
        ax.axhline(objects_total, color="k", lw=0.8, ls=":", label="objects in the cluster")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def plot_recognition_along_run(
    path: str | os.PathLike[str],
    angle_deg: Sequence[float],
    objects_named: Sequence[int],
    objects_visible: Sequence[int],
    *,
    objects_total: int | None = None,
) -> None:
    """Objects named correctly per frame against the angle swept about the cluster."""

    def draw(ax: Any) -> None:
        ax.step(angle_deg, objects_visible, where="mid", color="0.6", label="objects in view")
        ax.step(angle_deg, objects_named, where="mid", color="tab:green", label="objects named correctly")

    _count_plot(path, "angle swept about the cluster (deg)", "objects", objects_total, draw)


def plot_fusion_against_frames(
    path: str | os.PathLike[str],
    curves: dict[str, Sequence[int]],
    *,
    objects_total: int | None = None,
) -> None:
    """Objects named correctly by fusing the first k frames, against k, one line per run
    (``curves``: label -> counts per frame)."""

    def draw(ax: Any) -> None:
        colors = ["tab:green", "tab:red", "tab:blue", "tab:purple"]
        for (label, counts), color in zip(curves.items(), colors, strict=False):
            ax.step(range(1, len(counts) + 1), counts, where="post", color=color, label=label)

    _count_plot(path, "frames fused", "objects named correctly", objects_total, draw)

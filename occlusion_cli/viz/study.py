"""Figures of the occlusion study: single-view accuracy and segmentation outcome against the
visible fraction, fused accuracy against views and angle swept, objects named against frames.

matplotlib (Agg backend) is imported only when a function is called; files are written
atomically through :mod:`occlusion_cli.viz.topdown`'s helpers.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from occlusion_cli.viz.topdown import _save

STATUS_COLORS = {"alone": "tab:green", "split": "tab:orange", "merged": "tab:red", "missed": "0.7"}
RUN_COLORS = ["tab:green", "tab:red", "tab:blue", "tab:purple"]


def _figure(width: float, height: float) -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=90)


def plot_single_view_vs_visible(
    path: str | os.PathLike[str],
    edges: Sequence[float],
    accuracy: Mapping[str, Sequence[float]],
    counts: Mapping[str, Sequence[int]],
    status_shares: Mapping[str, Sequence[float]],
) -> None:
    """Top: share of object-views named correctly per visible-fraction bin, one line per run
    kind (``accuracy``: label -> per bin, NaN = empty bin; ``counts`` the views per bin).
    Bottom: what segmentation made of the objects per bin (``status_shares``: status -> share)."""
    fig = _figure(6.8, 5.2)
    centres = (np.asarray(edges[:-1]) + np.asarray(edges[1:])) / 2
    width = float(np.diff(edges).min())
    ax = fig.add_subplot(2, 1, 1)
    for (label, acc), color in zip(accuracy.items(), RUN_COLORS, strict=False):
        n = counts[label]
        ax.plot(centres, acc, "o-", color=color, label=f"{label} ({sum(n)} object-views)")
    ax.set_ylabel("named correctly\nin a single view")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax)
    bottom = np.zeros(len(centres))
    for status, shares in status_shares.items():
        ax2.bar(centres, shares, width * 0.9, bottom=bottom, color=STATUS_COLORS.get(status, "0.5"), label=status)
        bottom += np.nan_to_num(np.asarray(shares, dtype=np.float64))
    ax2.set_xlabel("visible fraction of the object in the frame")
    ax2.set_ylabel("segmented")
    ax2.set_ylim(0, 1.0)
    ax2.legend(fontsize=8, ncol=4, loc="upper left", frameon=False)
    fig.tight_layout()
    _save(fig, path)


def plot_fused_vs_evidence(
    path: str | os.PathLike[str],
    by_views: Mapping[str, tuple[Sequence[str], Sequence[float], Sequence[int]]],
    by_angle: Mapping[str, tuple[Sequence[str], Sequence[float], Sequence[int]]],
) -> None:
    """Fused accuracy (objects named by their track's fused class) against the evidence views
    fused so far (left) and the angle swept around the object by them (right); per run kind
    (bin labels, accuracy per bin, samples per bin)."""
    fig = _figure(9.0, 3.4)
    for col, (data, xlabel) in enumerate(((by_views, "views fused"), (by_angle, "angle swept around the object (deg)"))):
        ax = fig.add_subplot(1, 2, col + 1)
        for (label, (names, acc, n)), color in zip(data.items(), RUN_COLORS, strict=False):
            x = np.arange(len(names))
            ax.plot(x, acc, "o-", color=color, label=f"{label}")
            ax.set_xticks(x)
            ax.set_xticklabels(names, fontsize=7, rotation=30)
            del n
        ax.set_xlabel(xlabel)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, lw=0.3)
        if col == 0:
            ax.set_ylabel("objects named by fusion")
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    _save(fig, path)


def plot_named_vs_frames(path: str | os.PathLike[str], curves: Mapping[str, Sequence[float]],
                         marks: Mapping[str, int] | None = None) -> None:
    """Mean share of the objects named by fusing the first k frames, against k (``curves``:
    label -> share per frame); ``marks``: label -> frame to mark with a vertical line."""
    fig = _figure(6.5, 3.4)
    ax = fig.add_subplot(1, 1, 1)
    for (label, share), color in zip(curves.items(), RUN_COLORS, strict=False):
        ax.step(np.arange(1, len(share) + 1), share, where="post", color=color, label=label)
    for label, frame in (marks or {}).items():
        ax.axvline(frame + 1, color="0.4", lw=0.8, ls="--")
        ax.text(frame + 1, 0.03, f" {label}", fontsize=7, color="0.3", rotation=90, va="bottom")
    ax.set_xlabel("frames fused")
    ax.set_ylabel("objects named correctly (share)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    _save(fig, path)

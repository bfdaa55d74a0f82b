"""Segmentation: range crop, voxel grid, support-plane removal and Euclidean clustering
(PCL's semantics), and scoring of a segmentation against ground-truth labels.

Names are imported lazily (PEP 562), so that ``occlusion_cli.segment.params`` can be read
without loading scipy.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SegmentParams": "occlusion_cli.segment.params",
    "ClusterInfo": "occlusion_cli.segment.pipeline",
    "Segmentation": "occlusion_cli.segment.pipeline",
    "segment_cloud": "occlusion_cli.segment.pipeline",
    "euclidean_clusters": "occlusion_cli.segment.euclidean",
    "PlaneFit": "occlusion_cli.segment.filters",
    "fit_plane_ransac": "occlusion_cli.segment.filters",
    "range_mask": "occlusion_cli.segment.filters",
    "voxel_downsample": "occlusion_cli.segment.filters",
    "ScoreReport": "occlusion_cli.segment.scoring",
    "score_segmentation": "occlusion_cli.segment.scoring",
    "combine_reports": "occlusion_cli.segment.scoring",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

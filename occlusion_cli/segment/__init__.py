"""Segmentation: range crop, voxel grid, support-plane removal and Euclidean clustering
(PCL's semantics), and scoring of a segmentation against ground-truth labels."""

from __future__ import annotations

from occlusion_cli.segment.euclidean import euclidean_clusters
from occlusion_cli.segment.filters import PlaneFit, fit_plane_ransac, range_mask, voxel_downsample
from occlusion_cli.segment.pipeline import ClusterInfo, Segmentation, SegmentParams, segment_cloud

__all__ = [
    "ClusterInfo",
    "PlaneFit",
    "SegmentParams",
    "Segmentation",
    "euclidean_clusters",
    "fit_plane_ransac",
    "range_mask",
    "segment_cloud",
    "voxel_downsample",
]

"""The names of the normal-estimation methods and the default one, free of heavy imports so
that the command line can offer them without loading numpy (see
:mod:`occlusion_cli.features.normals`)."""

from __future__ import annotations

NORMAL_METHODS = ("radius", "knn", "hybrid", "grid", "grid-segment", "grid-radius", "grid-radius-segment")
# Methods that use the organized image grid (occlusion_cli.features.grid_normals).
GRID_METHODS = ("grid", "grid-segment", "grid-radius", "grid-radius-segment")
DEFAULT_NORMAL_METHOD = "grid-radius"
# grid-radius: lattice half size of a neighbourhood scan, and the block of pixels sharing a normal
# (docs/performance.md: chosen by classification accuracy against radius normals).
DEFAULT_SAMPLE_HALF_PX = 8
DEFAULT_CENTRE_STEP_PX = 1
# ...and only where the block spans at most this many metres (its far corner from its first
# pixel, at the block's depth); None: at every depth.
DEFAULT_SHARE_WITHIN_M: float | None = None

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
DEFAULT_CENTRE_STEP_PX = 2
# ...and only where the block spans at most this many metres (its far corner from its first
# pixel, at the block's depth; None: at every depth): 3 mm is a tenth of the 3 cm radius, about
# the depth noise at 1 m, so a shared ball keeps over 90 % of its volume in common. On a VGA
# frame that is nearer than 1.1 m; the simulator's 320 x 240 views never share.
DEFAULT_SHARE_WITHIN_M: float | None = 0.003

"""Covariance descriptors of point-cloud segments (paper eqs. 14-16).

Each segment is described by the covariance of per-point features
``f = [x, y, z, R, G, B, n_x, n_y, n_z]`` (any subset, in that order), then by the
``d (d + 1) / 2`` numbers of its matrix logarithm (:mod:`occlusion_cli.features.spd`).

A descriptor may also be the concatenation of several such vectors, one per *block* (a
feature subset): ``blocks = (("nx", "ny", "nz"), ("x", "y", "z", "nx", "ny", "nz"))`` gives
the 6 numbers of the normals' own covariance followed by the 21 of the geometric one. An
RBF on the concatenation with a weight per block (chosen by the classifier's grid search)
is a product of the paper's kernels, one per block.

Normalisations (``DescriptorConfig.normalisation``):

- ``"raw"`` — the paper as written: x, y, z in metres, R, G, B in 0-255, unit normals.
- ``"core"`` — the authors' engine (CORE): positions divided by one scalar per segment, the
  largest |x|, |y| or |z| of the segment's raw camera coordinates; colour / 255; unit normals.

Every descriptor is SPD, finite and well defined:

- Points whose used features are not all finite (NaN position, NaN normal) are dropped, and
  a segment with fewer than ``min_points`` valid points raises :class:`SegmentTooSmallError`.
- The covariance is regularised against a *resolution floor*: each feature is a measurement
  known only to a resolution q (positions ``position_resolution_m``, colours one 8-bit step,
  normals ``normal_resolution``); rounding to a grid of step q adds independent error of
  variance q^2 / 12 (expressed in the chosen normalisation's units). Two regularisers
  (``DescriptorConfig.regulariser``):

  - ``"clip"`` (default): in the frame where the floor is the identity,
    ``M = D^-1/2 C D^-1/2`` with ``D = diag(q^2 / 12)``, eigenvalues below 1 are raised to 1.
    Only directions in which the segment varies less than the sensor can resolve are
    touched; a covariance that already exceeds the floor in every direction (``C >= D``) is
    returned unchanged, so real objects get exactly the authors' (unregularised) descriptor,
    however close two of their channels are.
  - ``"additive"`` (the first version, kept so old model files describe as they were
    trained): ``C + D``. It moves every descriptor, and dominates a real object's smallest
    eigenvalue when two channels are almost equal (a mug whose red and green channels
    correlate at 0.99986: 0.26 log-Euclidean units from CORE's descriptor).

  Both give SPD matrices (smallest eigenvalue at least ``min(q^2 / 12)``) for any segment —
  collinear, one colour, planar, three points or one point repeated — and, being per feature,
  do not let the large colour variance (0-255 units) swamp positions.

The work is split in two so that one pass over a segment serves every descriptor setting:
:func:`segment_moments` reduces each segment to raw-unit moments (point counts, the 9 x 9
covariance of all features, the largest coordinate), the expensive part being the normals;
:func:`descriptors_from_moments` turns moments into any configuration's vectors (feature
subset, normalisation, regulariser, blocks). The descriptor cache
(:mod:`occlusion_cli.learn.cache`) stores moments.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import (
    ConfigError,
    DescriptorError,
    MissingFieldError,
    SegmentTooSmallError,
)
from occlusion_cli.features.normals import NormalParams, cloud_normals_at
from occlusion_cli.features.spd import log_euclidean_vectors

if TYPE_CHECKING:
    from occlusion_cli.features.grid_normals import Intrinsics
    from occlusion_cli.segment.pipeline import Segmentation

FEATURE_NAMES = ("x", "y", "z", "r", "g", "b", "nx", "ny", "nz")
FEATURE_GROUPS = {
    "xyz": ("x", "y", "z"),
    "rgb": ("r", "g", "b"),
    "normals": ("nx", "ny", "nz"),
}
NORMALISATIONS = ("raw", "core")
REGULARISERS = ("clip", "additive")
# What a model file written before a setting existed was computed with.
LEGACY_SETTINGS = {"regulariser": "additive", "blocks": None}
# Block separator in feature specs: "normals+xyz,normals" is two blocks.
BLOCK_SEPARATOR = "+"
# support_height: a segment's top is this percentile of its points' heights above the support
# (a stray return above the object does not move it), and heights are floored at this many
# metres before the log (a segment at or below the plane, noise).
TOP_PERCENTILE = 95.0
MIN_TOP_HEIGHT_M = 0.01


def parse_features(spec: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Feature names from ``"xyz,rgb,normals"``-style text or a list; groups expand; result in
    the canonical order of :data:`FEATURE_NAMES`. Unknown names raise :class:`ConfigError`.
    A spec of several blocks (``"normals+xyz,normals"``) gives the union of its blocks."""
    if isinstance(spec, str) and BLOCK_SEPARATOR in spec:
        return _union(parse_blocks(spec))
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    chosen: set[str] = set()
    for raw in items:
        name = raw.strip().lower()
        if not name:
            continue
        if name in FEATURE_GROUPS:
            chosen.update(FEATURE_GROUPS[name])
        elif name in FEATURE_NAMES:
            chosen.add(name)
        else:
            known = ", ".join(list(FEATURE_GROUPS) + list(FEATURE_NAMES))
            raise ConfigError(f"unknown descriptor feature {raw!r} (known: {known})")
    if not chosen:
        raise ConfigError("the descriptor needs at least one feature")
    return tuple(n for n in FEATURE_NAMES if n in chosen)


def parse_blocks(spec: str | list[Any] | tuple[Any, ...]) -> tuple[tuple[str, ...], ...]:
    """Blocks from ``"normals+xyz,normals"`` (blocks separated by ``+``) or a list of feature
    lists; each block in canonical order, repeated blocks refused."""
    parts: list[Any] = spec.split(BLOCK_SEPARATOR) if isinstance(spec, str) else list(spec)
    if not parts:
        raise ConfigError("the descriptor needs at least one block of features")
    blocks = tuple(parse_features(p) for p in parts)
    if len(set(blocks)) != len(blocks):
        raise ConfigError(f"a block appears twice in {spec!r}")
    return blocks


def _union(blocks: tuple[tuple[str, ...], ...]) -> tuple[str, ...]:
    used = {name for block in blocks for name in block}
    return tuple(n for n in FEATURE_NAMES if n in used)


def format_blocks(blocks: tuple[tuple[str, ...], ...]) -> str:
    """Inverse of :func:`parse_blocks`, with groups written by name (``normals+xyz,normals``)."""
    def one(block: tuple[str, ...]) -> str:
        words: list[str] = []
        rest = list(block)
        for group, members in FEATURE_GROUPS.items():
            if all(m in rest for m in members):
                words.append(group)
                rest = [r for r in rest if r not in members]
        return ",".join(words + rest)

    return BLOCK_SEPARATOR.join(one(b) for b in blocks)


@dataclasses.dataclass(frozen=True)
class DescriptorConfig:
    """Everything that defines a descriptor; stored in model files and compared on load.

    - ``features``: subset of :data:`FEATURE_NAMES`, canonical order (the union of the blocks).
      Text with ``+`` (``"normals+xyz,normals"``) sets ``blocks`` too.
    - ``blocks``: the feature subsets whose descriptors are concatenated, or None for one
      block of ``features`` (the paper's descriptor).
    - ``normalisation``: ``"raw"`` (paper) or ``"core"`` (authors' engine); see module doc.
    - ``regulariser``: ``"clip"`` or ``"additive"`` (module doc).
    - ``normals``: how normals are estimated (:class:`NormalParams`).
    - ``position_resolution_m``, ``normal_resolution``, ``colour_resolution`` (0-255 steps):
      the resolution floor that keeps every covariance SPD (module doc).
    - ``min_points``: fewest valid points a segment must have (>= 2 for eq. 15's N - 1).
    - ``support_height``: append one more block, of one number: the log of the segment's top
      height above the support plane (:data:`TOP_PERCENTILE` of its points' heights, at least
      :data:`MIN_TOP_HEIGHT_M`). The covariance is centred, so it cannot tell a can whose lower
      part is hidden from a mug; where its top stands can. Needs the support plane of every
      segment (a frame's segmentation, or a training view's ``views.csv``).
    """

    features: tuple[str, ...] = FEATURE_NAMES
    normalisation: str = "raw"
    normals: NormalParams = NormalParams()
    position_resolution_m: float = 0.001
    normal_resolution: float = 0.001
    colour_resolution: float = 1.0
    min_points: int = 3
    regulariser: str = "clip"
    blocks: tuple[tuple[str, ...], ...] | None = None
    support_height: bool = False

    def __post_init__(self) -> None:
        spec: Any = self.features
        blocks = self.blocks
        if isinstance(spec, str) and BLOCK_SEPARATOR in spec:
            if blocks is not None:
                raise ConfigError("give the blocks either in features ('a+b') or as blocks, not both")
            blocks = parse_blocks(spec)
        if blocks is not None:
            blocks = parse_blocks(list(blocks))
            union = _union(blocks)
            if spec is not None and not (isinstance(spec, str) and BLOCK_SEPARATOR in spec):
                if parse_features(spec) != union and tuple(spec) != FEATURE_NAMES:
                    raise ConfigError(
                        f"features {','.join(parse_features(spec))} are not the union of the blocks "
                        f"{format_blocks(blocks)}")
            object.__setattr__(self, "features", union)
            # one block is the plain descriptor: store it as such, so that equal settings compare equal
            object.__setattr__(self, "blocks", blocks if len(blocks) > 1 else None)
        else:
            object.__setattr__(self, "features", parse_features(spec))
        if self.normalisation not in NORMALISATIONS:
            raise ConfigError(
                f"normalisation must be one of {', '.join(NORMALISATIONS)}, not {self.normalisation!r}"
            )
        if self.regulariser not in REGULARISERS:
            raise ConfigError(
                f"regulariser must be one of {', '.join(REGULARISERS)}, not {self.regulariser!r}"
            )
        for name in ("position_resolution_m", "normal_resolution", "colour_resolution"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number, not {value}")
        if int(self.min_points) < 2:
            raise ConfigError(f"min_points must be at least 2, not {self.min_points}")
        if not isinstance(self.support_height, bool):
            raise ConfigError(f"support_height must be true or false, not {self.support_height!r}")

    @property
    def block_features(self) -> tuple[tuple[str, ...], ...]:
        """The blocks, always as a tuple (one block of ``features`` for the plain descriptor)."""
        return self.blocks if self.blocks is not None else (self.features,)

    @property
    def block_lengths(self) -> tuple[int, ...]:
        """Numbers per block, d_b (d_b + 1) / 2, in vector order; with ``support_height`` a
        last block of one number."""
        covariances = tuple(len(b) * (len(b) + 1) // 2 for b in self.block_features)
        return (*covariances, 1) if self.support_height else covariances

    @property
    def feature_spec(self) -> str:
        """The features as ``--features`` text (``xyz,rgb,normals``, ``normals+xyz,normals``)."""
        return format_blocks(self.block_features)

    @property
    def dimension(self) -> int:
        """Matrix size d of the (union of the) features (9 for all features)."""
        return len(self.features)

    @property
    def vector_length(self) -> int:
        """Descriptor length: sum of d_b (d_b + 1) / 2 over blocks (45 for all features), plus
        one with ``support_height``."""
        return sum(self.block_lengths)

    @property
    def uses_colour(self) -> bool:
        return any(f in FEATURE_GROUPS["rgb"] for f in self.features)

    @property
    def uses_normals(self) -> bool:
        return any(f in FEATURE_GROUPS["normals"] for f in self.features)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (lists, numbers, strings)."""
        return {
            "features": list(self.features),
            "blocks": None if self.blocks is None else [list(b) for b in self.blocks],
            "normalisation": self.normalisation,
            "regulariser": self.regulariser,
            "normals": self.normals.to_dict(),
            "position_resolution_m": float(self.position_resolution_m),
            "normal_resolution": float(self.normal_resolution),
            "colour_resolution": float(self.colour_resolution),
            "min_points": int(self.min_points),
            "support_height": bool(self.support_height),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DescriptorConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`. A setting the
        dict does not name takes its :data:`LEGACY_SETTINGS` value (what files written before
        it existed were computed with), else the default."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown descriptor settings: {', '.join(sorted(unknown))}")
        values = {**LEGACY_SETTINGS, **data}
        if "normals" in values and isinstance(values["normals"], dict):
            values["normals"] = NormalParams.from_dict(values["normals"])
        if values.get("blocks") is not None:
            values["blocks"] = parse_blocks(list(values["blocks"]))
        if "features" in values:
            values["features"] = parse_features(values["features"])
        return cls(**values)


def feature_matrix(
    points: np.ndarray,
    colors: np.ndarray | None,
    normals: np.ndarray | None,
    config: DescriptorConfig,
) -> np.ndarray:
    """Per-point features of one segment in raw units, shape (n, d), columns ``config.features``.

    ``points`` (n, 3) metres; ``colors`` (n, 3) uint8 or None; ``normals`` (n, 3) or None.
    Rows may contain NaN (they are dropped by :func:`covariance_of_features`).
    """
    columns: list[np.ndarray] = []
    for name in config.features:
        if name in FEATURE_GROUPS["xyz"]:
            columns.append(np.asarray(points[:, "xyz".index(name)], dtype=np.float64))
        elif name in FEATURE_GROUPS["rgb"]:
            if colors is None:
                raise MissingFieldError("the descriptor uses colour (r, g, b) but the cloud has no colours")
            columns.append(np.asarray(colors[:, "rgb".index(name)], dtype=np.float64))
        else:
            if normals is None:
                raise MissingFieldError("the descriptor uses normals but none were given")
            columns.append(np.asarray(normals[:, ["nx", "ny", "nz"].index(name)], dtype=np.float64))
    return np.stack(columns, axis=1) if columns else np.zeros((len(points), 0))


# -- moments ------------------------------------------------------------------------------
# Validity sets: index 0 = points with finite features other than normals, 1 = also a normal.
WITHOUT_NORMALS, WITH_NORMALS = 0, 1


@dataclasses.dataclass
class SegmentMoments:
    """Raw-unit moments of k segments: all a descriptor needs, whatever its settings.

    - ``ids``: (k,) int64 segment ids.
    - ``counts``: (k, 2) int64 valid points, without (column 0) and with (column 1) the
      requirement of a finite normal.
    - ``covs``: (k, 2, 9, 9) float64 unbiased covariance of all 9 features in raw units
      (metres, 0-255, unit normals) over each validity set; NaN in the rows and columns of
      features that were not available (no colours, normals not computed) or with < 2 points.
    - ``max_abs``: (k, 2, 3) float64 the largest |x|, |y|, |z| of each validity set (CORE's
      scale); 0 for an empty set.
    - ``normals``: the normal settings the moments were computed with, or None (no normals).
    - ``has_colour``: (k,) bool, whether each segment's cloud had colours.
    - ``top_heights``: (k,) float64 each segment's top height above its support plane in
      metres (:data:`TOP_PERCENTILE` of its points' heights), NaN where no plane was given.
    """

    ids: np.ndarray
    counts: np.ndarray
    covs: np.ndarray
    max_abs: np.ndarray
    normals: NormalParams | None
    has_colour: np.ndarray
    top_heights: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        if len(self.top_heights) == 0:  # not given: no support plane for any segment
            self.top_heights = np.full(len(self.ids), np.nan)
        elif len(self.top_heights) != len(self.ids):
            raise ValueError(f"{len(self.top_heights)} top heights for {len(self.ids)} segments")

    def __len__(self) -> int:
        return len(self.ids)

    def select(self, rows: np.ndarray) -> SegmentMoments:
        """The moments of ``rows`` (indices or a boolean mask) only."""
        return SegmentMoments(self.ids[rows], self.counts[rows], self.covs[rows], self.max_abs[rows],
                              self.normals, self.has_colour[rows], self.top_heights[rows])

    @staticmethod
    def concatenate(parts: list[SegmentMoments]) -> SegmentMoments:
        if not parts:
            raise ValueError("nothing to concatenate")
        return SegmentMoments(
            np.concatenate([p.ids for p in parts]), np.concatenate([p.counts for p in parts]),
            np.concatenate([p.covs for p in parts]), np.concatenate([p.max_abs for p in parts]),
            parts[0].normals, np.concatenate([p.has_colour for p in parts]),
            np.concatenate([p.top_heights for p in parts]))


def _compact_labels(seg_labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sorted distinct ids (L,) int64, index 0..L-1 of each entry) for labels >= 0; a lookup
    table when the ids are small (segment numbers), a sort otherwise."""
    top = int(seg_labels.max())
    if top < 4 * len(seg_labels) + 1024:
        present = np.flatnonzero(np.bincount(seg_labels, minlength=top + 1))
        lookup = np.full(top + 1, -1, dtype=np.int64)
        lookup[present] = np.arange(len(present))
        return present.astype(np.int64), lookup[seg_labels]
    ids, inverse = np.unique(seg_labels, return_inverse=True)
    return ids.astype(np.int64), inverse.ravel().astype(np.int64)


def _check_labels(cloud: PointCloud, labels: np.ndarray) -> np.ndarray:
    labels = np.asarray(labels)
    if labels.shape != (len(cloud),):
        raise ValueError(f"labels must have shape ({len(cloud)},), got {labels.shape}")
    if labels.dtype.kind not in "iu":
        raise ValueError(f"labels must be integers, got {labels.dtype}")
    # a segmentation's int32 labels as they are (a frame-sized int64 copy per call cost more
    # than what reads them); other integer types as int64
    return labels if labels.dtype in (np.int32, np.int64) else labels.astype(np.int64)


def _scatter_moments(
    cloud: PointCloud, in_segment: np.ndarray, normals: np.ndarray | None, compact: np.ndarray, n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per label, over the points ``in_segment`` (m,) whose features (x y z, colours when the
    cloud has them, ``normals`` (m, 3) when given) are all finite: the count (L,), the 9 x 9
    covariance with NaN outside those features (L, 9, 9) and the largest |x|, |y|, |z| (L, 3).
    One compiled pass over the cloud in place (:func:`occlusion_cli._kernels.segment_moments`)."""
    from occlusion_cli import _kernels

    count, _, scatter, max_abs = _kernels.segment_moments(
        cloud.points, cloud.colors, normals, in_segment, compact, n_labels)
    columns = [0, 1, 2] + ([3, 4, 5] if cloud.colors is not None else []) + ([6, 7, 8] if normals is not None else [])
    covs = np.full((n_labels, 9, 9), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        block = scatter / np.where(count > 1, count - 1, np.nan)[:, None, None]
    block = 0.5 * (block + np.swapaxes(block, 1, 2))
    cols = np.asarray(columns, dtype=np.int64)
    covs[np.ix_(np.arange(n_labels), cols, cols)] = block
    return count, covs, max_abs


def segment_moments(
    cloud: PointCloud,
    labels: np.ndarray,
    normal_params: NormalParams | None,
    *,
    normals: np.ndarray | None = None,
    normal_support: np.ndarray | None = None,
    without_normals: bool = True,
    camera: Intrinsics | None = None,
    support_plane: np.ndarray | None = None,
) -> SegmentMoments:
    """Moments of every labelled segment of one frame (see :class:`SegmentMoments`).

    Parameters
    ----------
    cloud : PointCloud with N points
    labels : ndarray of int, shape (N,)
        Segment id per point; negative ids (e.g. -1) mean "no segment".
    normal_params : NormalParams or None
        How normals are estimated: once for the frame, over ``normal_support`` (default every
        finite point), and only where segments are (the grid methods never touch the rest);
        None: no normals (their moments stay NaN).
    normals : ndarray, shape (N, 3), optional
        Precomputed normals (made with ``normal_params``) instead of estimating them.
    normal_support : ndarray of bool, shape (N,), optional
    without_normals : bool, default True
        False skips the moments without normals (their counts are then -1 and covariances NaN):
        only descriptors without normals read them, and the message that names a segment too
        small for a descriptor with normals, so a frame described to be classified saves a pass.
    camera : Intrinsics, optional
        The cloud's pinhole intrinsics when already fitted (``Segmentation.camera``), for the
        grid normals; fitted when needed otherwise.
    support_plane : ndarray, shape (4,), optional
        The support ``a x + b y + c z + d = 0`` in the cloud's frame, unit normal pointing up
        (towards the sensor, as ``segment_cloud`` orients it): gives ``top_heights``.
    """
    labels = _check_labels(cloud, labels)
    if normals is not None and np.shape(normals) != (len(cloud), 3):
        raise ValueError(f"normals must have shape ({len(cloud)}, 3), got {np.shape(normals)}")
    in_segment = np.flatnonzero(labels >= 0)
    has_colour = cloud.colors is not None
    if len(in_segment) == 0:
        return SegmentMoments(np.zeros(0, np.int64), np.zeros((0, 2), np.int64), np.zeros((0, 2, 9, 9)),
                              np.zeros((0, 2, 3)), normal_params, np.zeros(0, bool))
    seg_ids, compact = _compact_labels(labels[in_segment])
    n_labels = len(seg_ids)
    counts = np.zeros((n_labels, 2), dtype=np.int64)
    covs = np.full((n_labels, 2, 9, 9), np.nan)
    max_abs = np.zeros((n_labels, 2, 3))
    if without_normals or normal_params is None:
        counts[:, 0], covs[:, 0], max_abs[:, 0] = _scatter_moments(cloud, in_segment, None, compact, n_labels)
    else:
        counts[:, 0] = -1
    if normal_params is not None:
        if normals is not None:
            at = np.asarray(normals)[in_segment]
        else:
            support = np.all(np.isfinite(cloud.points), axis=1) if normal_support is None else normal_support
            at = cloud_normals_at(cloud, normal_params, support, in_segment, labels, camera=camera)
        counts[:, 1], covs[:, 1], max_abs[:, 1] = _scatter_moments(cloud, in_segment, at, compact, n_labels)
    top = (np.full(n_labels, np.nan) if support_plane is None
           else top_heights(cloud.points[in_segment], compact, n_labels, support_plane))
    return SegmentMoments(seg_ids, counts, covs, max_abs, normal_params, np.full(n_labels, has_colour), top)


def top_heights(points: np.ndarray, compact: np.ndarray, n_labels: int, plane: np.ndarray) -> np.ndarray:
    """(n_labels,) the :data:`TOP_PERCENTILE` (linear interpolation, as ``np.percentile``) of
    the heights above ``plane`` (4,) of each label's finite ``points`` (m, 3); ``compact`` (m,)
    each point's label 0..n_labels-1. NaN for a label without a finite point."""
    plane = np.asarray(plane, dtype=np.float64)
    if plane.shape != (4,) or not np.all(np.isfinite(plane)):
        raise ValueError(f"support plane must be 4 finite numbers, got {plane!r}")
    pts = np.asarray(points, dtype=np.float64)
    # written out, not a matrix product (BLAS threads make that slow on a pinned CPU)
    height = pts[:, 0] * plane[0] + pts[:, 1] * plane[1] + pts[:, 2] * plane[2] + plane[3]
    finite = np.isfinite(height)
    height, label = height[finite], np.asarray(compact)[finite]
    order = np.lexsort((height, label))
    height, label = height[order], label[order]
    n = np.bincount(label, minlength=n_labels)
    start = np.r_[0, np.cumsum(n)[:-1]]
    out = np.full(n_labels, np.nan)
    has = n > 0
    rank = (TOP_PERCENTILE / 100.0) * (n[has] - 1)
    below = np.floor(rank).astype(np.int64)
    above = np.minimum(below + 1, n[has] - 1)
    lo, hi = height[start[has] + below], height[start[has] + above]
    out[has] = lo + (rank - below) * (hi - lo)
    return out


# -- from moments to descriptors ------------------------------------------------------------
def _floor_and_scale(config: DescriptorConfig, max_abs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per segment and feature of ``config.features``: the multiplier that takes raw units to
    the normalisation's (k, d) and the resolution q in those units (k, d)."""
    k = len(max_abs)
    d = config.dimension
    scale = np.ones((k, d))
    q = np.empty((k, d))
    position_scale = np.ones(k)
    if config.normalisation == "core":
        used = [i for i, name in enumerate("xyz") if name in config.features]
        if used:
            largest = np.max(max_abs[:, used], axis=1)
            position_scale = np.where(largest > 0, largest, 1.0)
    for i, name in enumerate(config.features):
        if name in FEATURE_GROUPS["xyz"]:
            scale[:, i] = 1.0 / position_scale
            q[:, i] = config.position_resolution_m / position_scale
        elif name in FEATURE_GROUPS["rgb"]:
            if config.normalisation == "core":
                scale[:, i] = 1.0 / 255.0
                q[:, i] = config.colour_resolution / 255.0
            else:
                q[:, i] = config.colour_resolution
        else:
            q[:, i] = config.normal_resolution
    return scale, q


def regularise(covs: np.ndarray, floor: np.ndarray, regulariser: str) -> np.ndarray:
    """Raise covariances (k, d, d) to the resolution floor ``diag(floor)`` (k, d) (module doc).

    ``"additive"``: ``C + D``. ``"clip"``: eigenvalues of ``D^-1/2 C D^-1/2`` below 1 raised to 1;
    a matrix with none below 1 is returned exactly as it was.
    """
    covs = np.asarray(covs, dtype=np.float64)
    if regulariser == "additive":
        return covs + floor[:, :, None] * np.eye(covs.shape[1])[None]
    if regulariser != "clip":
        raise ConfigError(f"regulariser must be one of {', '.join(REGULARISERS)}, not {regulariser!r}")
    root = np.sqrt(floor)
    whitened = covs / (root[:, :, None] * root[:, None, :])
    eigvals, eigvecs = np.linalg.eigh(0.5 * (whitened + np.swapaxes(whitened, 1, 2)))
    below = np.any(eigvals < 1.0, axis=1)
    out = covs.copy()
    if np.any(below):
        raised = np.maximum(eigvals[below], 1.0)
        rebuilt = np.einsum("nij,nj,nkj->nik", eigvecs[below], raised, eigvecs[below])
        r = root[below]
        rebuilt = rebuilt * (r[:, :, None] * r[:, None, :])
        out[below] = 0.5 * (rebuilt + np.swapaxes(rebuilt, 1, 2))
    return out


def block_covariances(
    moments: SegmentMoments, config: DescriptorConfig, block: tuple[str, ...] | None = None
) -> np.ndarray:
    """The regularised covariances (k, d_b, d_b) of one block (default: all of
    ``config.features``) of every segment in ``moments``, in the normalisation's units.

    Segments must have at least ``config.min_points`` valid points (see :func:`usable`).
    """
    names = config.features if block is None else block
    v = WITH_NORMALS if config.uses_normals else WITHOUT_NORMALS
    raw_idx = [FEATURE_NAMES.index(n) for n in names]
    covs = moments.covs[:, v][:, raw_idx][:, :, raw_idx]
    return _normalise_and_regularise(covs, moments.max_abs[:, v], names, config)


def _normalise_and_regularise(
    covs: np.ndarray, max_abs: np.ndarray, names: tuple[str, ...], config: DescriptorConfig
) -> np.ndarray:
    """Raw-unit covariances (k, d_b, d_b) of the features ``names`` (a subset of
    ``config.features``) in the normalisation's units, regularised. ``max_abs`` (k, 3)."""
    scale, q = _floor_and_scale(config, max_abs)
    pos = [config.features.index(n) for n in names]
    s = scale[:, pos]
    covs = covs * (s[:, :, None] * s[:, None, :])
    out = regularise(covs, q[:, pos] ** 2 / 12.0, config.regulariser)
    if not np.all(np.isfinite(out)):
        raise DescriptorError("a covariance is not finite (feature values too large, or a feature was not computed)")
    return out


def usable(moments: SegmentMoments, config: DescriptorConfig) -> np.ndarray:
    """(k,) bool: segments with at least ``config.min_points`` points valid for ``config``."""
    v = WITH_NORMALS if config.uses_normals else WITHOUT_NORMALS
    return moments.counts[:, v] >= int(config.min_points)


def check_moments(moments: SegmentMoments, config: DescriptorConfig) -> None:
    """Refuse moments that cannot give ``config``'s descriptor (no colours, other normals)."""
    if config.uses_colour and not np.all(moments.has_colour):
        raise MissingFieldError("the descriptor uses colour (r, g, b) but the cloud has no colours")
    if config.uses_normals and moments.normals != config.normals:
        raise ConfigError(f"moments were computed with normals {moments.normals}, the descriptor needs {config.normals}")


def descriptors_from_moments(
    moments: SegmentMoments, config: DescriptorConfig, *, skip_small: bool = False, what: str = "segment"
) -> tuple[np.ndarray, np.ndarray]:
    """Descriptor vectors of the segments in ``moments``: for each block its log-Euclidean
    vector, concatenated. Returns ``ids`` (n,) and ``vectors`` (n, config.vector_length).

    A segment with fewer than ``config.min_points`` valid points raises
    :class:`SegmentTooSmallError` (naming ``what`` and its id), or is left out with
    ``skip_small``.
    """
    check_moments(moments, config)
    ok = usable(moments, config)
    if not np.all(ok) and not skip_small:
        bad = int(np.flatnonzero(~ok)[0])
        v = WITH_NORMALS if config.uses_normals else WITHOUT_NORMALS
        raise SegmentTooSmallError(
            f"{what} {int(moments.ids[bad])}: {int(moments.counts[bad, v])} valid points "
            f"(of {int(moments.counts[bad, WITHOUT_NORMALS])}), at least {config.min_points} needed"
        )
    kept = moments.select(ok)
    if len(kept) == 0:
        return kept.ids, np.zeros((0, config.vector_length))
    blocks = [log_euclidean_vectors(block_covariances(kept, config, block)) for block in config.block_features]
    if config.support_height:
        missing = np.flatnonzero(~np.isfinite(kept.top_heights))
        if len(missing):
            raise DescriptorError(
                f"{what} {int(kept.ids[missing[0]])}: the descriptor uses the height above the support "
                "(support_height), but no support plane was given for it")
        blocks.append(np.log(np.maximum(kept.top_heights, MIN_TOP_HEIGHT_M))[:, None])
    vectors = np.concatenate(blocks, axis=1)
    if not np.all(np.isfinite(vectors)):  # cannot happen for an SPD input; checked, not assumed
        raise DescriptorError("a descriptor came out non-finite")
    return kept.ids, vectors


# -- the entry points -----------------------------------------------------------------------
def covariance_of_features(features: np.ndarray, config: DescriptorConfig, segment: str = "segment") -> np.ndarray:
    """The regularised covariance (eq. 15 plus the resolution floor) of one segment.

    Parameters
    ----------
    features : ndarray, shape (n, d)
        Raw-unit features from :func:`feature_matrix`; rows with NaN/inf are dropped.
    config : DescriptorConfig
    segment : str
        Name used in error messages.

    Returns
    -------
    ndarray, shape (d, d): symmetric positive definite.

    Raises
    ------
    SegmentTooSmallError
        Fewer than ``config.min_points`` finite rows.
    """
    feats = np.asarray(features, dtype=np.float64)
    if feats.ndim != 2 or feats.shape[1] != config.dimension:
        raise ValueError(f"features must have shape (n, {config.dimension}), got {feats.shape}")
    valid = np.all(np.isfinite(feats), axis=1)
    feats = feats[valid]
    n = len(feats)
    if n < config.min_points:
        raise SegmentTooSmallError(
            f"{segment}: {n} valid points (of {len(valid)}), at least {config.min_points} needed"
        )
    centred = feats - feats.mean(axis=0)
    cov = centred.T @ centred / (n - 1)
    max_abs = np.zeros((1, 3))
    for i, name in enumerate(config.features):
        if name in FEATURE_GROUPS["xyz"]:
            max_abs[0, "xyz".index(name)] = np.max(np.abs(feats[:, i]))
    return _normalise_and_regularise(0.5 * (cov + cov.T)[None], max_abs, config.features, config)[0]


def segment_covariances(
    cloud: PointCloud,
    labels: np.ndarray,
    config: DescriptorConfig | None = None,
    *,
    normals: np.ndarray | None = None,
    normal_support: np.ndarray | None = None,
    skip_small: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Covariance matrices of every labelled segment of one frame (over all of
    ``config.features``, whatever the blocks).

    Parameters
    ----------
    cloud : PointCloud with N points (colours needed when the features use them)
    labels : ndarray of int, shape (N,)
        Segment id per point; negative ids (e.g. -1) mean "no segment".
    config : DescriptorConfig, default ``DescriptorConfig()``
    normals : ndarray, shape (N, 3), optional
        Precomputed normals; when None and the features use normals they are estimated once
        for the whole frame over ``normal_support`` (default: every finite point).
    normal_support : ndarray of bool, shape (N,), optional
    skip_small : bool
        Leave out segments with too few valid points instead of raising.

    Returns
    -------
    ids : ndarray of int64, shape (n,), sorted segment ids that were described
    covariances : ndarray, shape (n, d, d), SPD
    """
    config = config or DescriptorConfig()
    moments = describe_moments(cloud, labels, config, normals=normals, normal_support=normal_support)
    ok = usable(moments, config)
    if not np.all(ok) and not skip_small:
        descriptors_from_moments(moments, config)  # raises the SegmentTooSmallError
    kept = moments.select(ok)
    d = config.dimension
    if len(kept) == 0:
        return kept.ids, np.zeros((0, d, d))
    return kept.ids, block_covariances(kept, config)


def describe_moments(
    cloud: PointCloud,
    labels: np.ndarray,
    config: DescriptorConfig,
    *,
    normals: np.ndarray | None = None,
    normal_support: np.ndarray | None = None,
    without_normals: bool = True,
    camera: Intrinsics | None = None,
    support_plane: np.ndarray | None = None,
) -> SegmentMoments:
    """:func:`segment_moments` with what ``config`` needs: normals only when it uses them,
    colours checked first (no normals are computed for a descriptor that cannot be made), the
    support plane's heights only for ``support_height``."""
    labels = _check_labels(cloud, labels)
    if config.uses_colour and cloud.colors is None:
        raise MissingFieldError("the descriptor uses colour (r, g, b) but the cloud has no colours")
    if config.support_height and support_plane is None and np.any(labels >= 0):
        raise DescriptorError("the descriptor uses the height above the support (support_height), but the "
                              "segmentation found no support plane (plane removal off, or no plane)")
    return segment_moments(cloud, labels, config.normals if config.uses_normals else None,
                           normals=normals, normal_support=normal_support, without_normals=without_normals,
                           camera=camera, support_plane=support_plane if config.support_height else None)


def describe(
    cloud: PointCloud,
    labels: np.ndarray,
    config: DescriptorConfig | None = None,
    *,
    normals: np.ndarray | None = None,
    normal_support: np.ndarray | None = None,
    skip_small: bool = False,
    camera: Intrinsics | None = None,
    support_plane: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Descriptor vectors of every segment: :func:`segment_moments` then
    :func:`descriptors_from_moments`.

    Returns ``ids`` (n,) and ``vectors`` (n, ``config.vector_length``) — 45 numbers for all 9
    features, always finite. See :func:`segment_covariances` for the arguments (``camera``,
    ``support_plane``: :func:`segment_moments`).
    """
    config = config or DescriptorConfig()
    # with skip_small and normals, nothing reads the moments without normals
    moments = describe_moments(cloud, labels, config, normals=normals, normal_support=normal_support,
                               without_normals=not (skip_small and config.uses_normals), camera=camera,
                               support_plane=support_plane)
    return descriptors_from_moments(moments, config, skip_small=skip_small)


def describe_segmentation(
    cloud: PointCloud, segmentation: Segmentation, config: DescriptorConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`describe` of the clusters of ``segmentation`` (from
    :func:`~occlusion_cli.segment.segment_cloud` on ``cloud``) as CORE describes them: normals
    estimated once over the filtered cloud that was clustered (in range, plane removed), and
    clusters with fewer than ``config.min_points`` valid points left out (their ids are missing
    from the returned ``ids``).

    Returns ``ids`` (n,) int64 cluster ids and ``vectors`` (n, ``config.vector_length``).
    """
    # the camera segmentation fitted to this frame, not fitted again (checked against its shape)
    camera = segmentation.camera if segmentation.shape == cloud.shape else None
    return describe(cloud, segmentation.labels, config, normal_support=segmentation.kept, skip_small=True,
                    camera=camera, support_plane=segmentation.plane_coefficients)

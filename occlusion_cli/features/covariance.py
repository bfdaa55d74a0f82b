"""Covariance descriptors of point-cloud segments (paper eqs. 14-16).

Each segment is described by the covariance of per-point features
``f = [x, y, z, R, G, B, n_x, n_y, n_z]`` (any subset, in that order), then by the
``d (d + 1) / 2`` numbers of its matrix logarithm (:mod:`occlusion_cli.features.spd`).

Normalisations (``DescriptorConfig.normalisation``):

- ``"raw"`` — the paper as written: x, y, z in metres, R, G, B in 0-255, unit normals.
- ``"core"`` — the authors' engine (CORE): positions divided by one scalar per segment, the
  largest |x|, |y| or |z| of the segment's raw camera coordinates; colour / 255; unit normals.

Every descriptor is SPD, finite and well defined:

- Points whose used features are not all finite (NaN position, NaN normal) are dropped, and
  a segment with fewer than ``min_points`` valid points raises :class:`SegmentTooSmallError`.
- The covariance is regularised by a *resolution floor*: each feature is a measurement known
  only to a resolution q (positions ``position_resolution_m``, colours one 8-bit step, normals
  ``normal_resolution``). Rounding to a grid of step q adds independent error of variance
  q^2 / 12, so the covariance of the measured features is ``C + diag(q^2 / 12)`` (expressed in
  the chosen normalisation's units). The diagonal is strictly positive, so the result is SPD
  for any segment — collinear, one colour, planar, three points or one point repeated — and
  the change is small for real objects (on CORE's milk clusters it moves the descriptors by at
  most 0.005 log-Euclidean units, against 3.4 or more between the objects). Unlike ``eps * trace / d * I``, the floor is
  per feature, so it does not let the large colour variance (0-255 units) swamp positions.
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
    from occlusion_cli.segment.pipeline import Segmentation

FEATURE_NAMES = ("x", "y", "z", "r", "g", "b", "nx", "ny", "nz")
FEATURE_GROUPS = {
    "xyz": ("x", "y", "z"),
    "rgb": ("r", "g", "b"),
    "normals": ("nx", "ny", "nz"),
}
NORMALISATIONS = ("raw", "core")


def parse_features(spec: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Feature names from ``"xyz,rgb,normals"``-style text or a list; groups expand; result in
    the canonical order of :data:`FEATURE_NAMES`. Unknown names raise :class:`ConfigError`."""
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


@dataclasses.dataclass(frozen=True)
class DescriptorConfig:
    """Everything that defines a descriptor; stored in model files and compared on load.

    - ``features``: subset of :data:`FEATURE_NAMES`, canonical order.
    - ``normalisation``: ``"raw"`` (paper) or ``"core"`` (authors' engine); see module doc.
    - ``normals``: how normals are estimated (:class:`NormalParams`).
    - ``position_resolution_m``, ``normal_resolution``, ``colour_resolution`` (0-255 steps):
      the resolution floor that keeps every covariance SPD (module doc).
    - ``min_points``: fewest valid points a segment must have (>= 2 for eq. 15's N - 1).
    """

    features: tuple[str, ...] = FEATURE_NAMES
    normalisation: str = "raw"
    normals: NormalParams = NormalParams()
    position_resolution_m: float = 0.001
    normal_resolution: float = 0.001
    colour_resolution: float = 1.0
    min_points: int = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "features", parse_features(self.features))
        if self.normalisation not in NORMALISATIONS:
            raise ConfigError(
                f"normalisation must be one of {', '.join(NORMALISATIONS)}, not {self.normalisation!r}"
            )
        for name in ("position_resolution_m", "normal_resolution", "colour_resolution"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number, not {value}")
        if int(self.min_points) < 2:
            raise ConfigError(f"min_points must be at least 2, not {self.min_points}")

    @property
    def dimension(self) -> int:
        """Matrix size d (9 for all features)."""
        return len(self.features)

    @property
    def vector_length(self) -> int:
        """Descriptor length d (d + 1) / 2 (45 for all features)."""
        return self.dimension * (self.dimension + 1) // 2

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
            "normalisation": self.normalisation,
            "normals": self.normals.to_dict(),
            "position_resolution_m": float(self.position_resolution_m),
            "normal_resolution": float(self.normal_resolution),
            "colour_resolution": float(self.colour_resolution),
            "min_points": int(self.min_points),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DescriptorConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown descriptor settings: {', '.join(sorted(unknown))}")
        values = dict(data)
        if "normals" in values and isinstance(values["normals"], dict):
            values["normals"] = NormalParams.from_dict(values["normals"])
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
    floor = np.empty(config.dimension)
    position_scale = 1.0
    if config.normalisation == "core":
        xyz = [i for i, name in enumerate(config.features) if name in FEATURE_GROUPS["xyz"]]
        if xyz:
            largest = float(np.max(np.abs(feats[:, xyz])))
            position_scale = largest if largest > 0 else 1.0
    scaled = feats.copy()
    for i, name in enumerate(config.features):
        if name in FEATURE_GROUPS["xyz"]:
            scaled[:, i] /= position_scale
            floor[i] = config.position_resolution_m / position_scale
        elif name in FEATURE_GROUPS["rgb"]:
            if config.normalisation == "core":
                scaled[:, i] /= 255.0
                floor[i] = config.colour_resolution / 255.0
            else:
                floor[i] = config.colour_resolution
        else:
            floor[i] = config.normal_resolution
    centred = scaled - scaled.mean(axis=0)
    cov = centred.T @ centred / (n - 1)
    cov = 0.5 * (cov + cov.T) + np.diag(floor**2 / 12.0)
    if not np.all(np.isfinite(cov)):
        raise DescriptorError(f"{segment}: covariance is not finite (feature values too large)")
    return cov


def segment_covariances(
    cloud: PointCloud,
    labels: np.ndarray,
    config: DescriptorConfig | None = None,
    *,
    normals: np.ndarray | None = None,
    normal_support: np.ndarray | None = None,
    skip_small: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Covariance matrices of every labelled segment of one frame.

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
    labels = np.asarray(labels)
    if labels.shape != (len(cloud),):
        raise ValueError(f"labels must have shape ({len(cloud)},), got {labels.shape}")
    if labels.dtype.kind not in "iu":
        raise ValueError(f"labels must be integers, got {labels.dtype}")
    labels = labels.astype(np.int64, copy=False)
    if config.uses_colour and cloud.colors is None:
        raise MissingFieldError("the descriptor uses colour (r, g, b) but the cloud has no colours")
    if normals is not None and np.shape(normals) != (len(cloud), 3):
        raise ValueError(f"normals must have shape ({len(cloud)}, 3), got {np.shape(normals)}")
    d = config.dimension
    in_segment = np.flatnonzero(labels >= 0)
    if len(in_segment) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, d, d))
    seg_ids, compact = _compact_labels(labels[in_segment])
    seg_normals = None
    if config.uses_normals:
        if normals is not None:
            seg_normals = np.asarray(normals)[in_segment]
        else:
            # estimated once for the frame, over the support, and only where segments are
            support = np.all(np.isfinite(cloud.points), axis=1) if normal_support is None else normal_support
            seg_normals = cloud_normals_at(cloud, config.normals, support, in_segment, labels)
    feats = feature_matrix(
        cloud.points[in_segment],
        None if cloud.colors is None else cloud.colors[in_segment],
        seg_normals,
        config,
    )
    covs, valid = _covariances_by_label(feats, compact, len(seg_ids), config)
    small = valid < config.min_points
    if small.any() and not skip_small:
        k = int(np.flatnonzero(small)[0])
        total = int(np.count_nonzero(compact == k))
        raise SegmentTooSmallError(
            f"segment {int(seg_ids[k])}: {int(valid[k])} valid points (of {total}), at least "
            f"{config.min_points} needed"
        )
    keep = ~small
    covs = covs[keep]
    if not np.all(np.isfinite(covs)):
        bad = int(seg_ids[keep][np.flatnonzero(~np.isfinite(covs).all(axis=(1, 2)))[0]])
        raise DescriptorError(f"segment {bad}: covariance is not finite (feature values too large)")
    return seg_ids[keep], covs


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


def _covariances_by_label(
    feats: np.ndarray, compact: np.ndarray, n_labels: int, config: DescriptorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`covariance_of_features` of every label at once: the per-label scatter of the
    finite rows in one compiled pass, then the normalisation and the resolution floor.
    Returns (covariances (L, d, d), valid rows per label (L,)); labels with fewer than two
    valid rows get a meaningless matrix (the caller drops them by the count)."""
    from occlusion_cli import _kernels

    count, _, scatter = _kernels.label_scatter(feats, compact, n_labels)
    xyz = np.array([name in FEATURE_GROUPS["xyz"] for name in config.features])
    rgb = np.array([name in FEATURE_GROUPS["rgb"] for name in config.features])
    factor = np.ones((n_labels, config.dimension))
    floor = np.where(xyz, config.position_resolution_m, np.where(rgb, config.colour_resolution,
                                                                 config.normal_resolution))
    floor = np.broadcast_to(floor, (n_labels, config.dimension)).copy()
    if config.normalisation == "core":
        if xyz.any():
            scale = _largest_abs_position(feats, compact, n_labels, xyz)
            factor[:, xyz] = scale[:, None]
            floor[:, xyz] /= scale[:, None]
        factor[:, rgb] = 255.0
        floor[:, rgb] /= 255.0
    cov = scatter / np.maximum(count - 1, 1)[:, None, None]
    cov /= factor[:, :, None] * factor[:, None, :]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    idx = np.arange(config.dimension)
    cov[:, idx, idx] += floor**2 / 12.0
    return cov, count


def _largest_abs_position(feats: np.ndarray, compact: np.ndarray, n_labels: int, xyz: np.ndarray) -> np.ndarray:
    """(L,) CORE's position scale: the largest |x|, |y| or |z| over each label's finite rows
    (1 where that is 0)."""
    valid = np.all(np.isfinite(feats), axis=1)
    largest = np.zeros(n_labels)
    np.maximum.at(largest, compact[valid], np.max(np.abs(feats[valid][:, xyz]), axis=1))
    return np.where(largest > 0, largest, 1.0)


def describe(
    cloud: PointCloud,
    labels: np.ndarray,
    config: DescriptorConfig | None = None,
    **kwargs: Any,
) -> tuple[np.ndarray, np.ndarray]:
    """Log-Euclidean descriptor vectors of every segment: :func:`segment_covariances` then
    :func:`~occlusion_cli.features.spd.log_euclidean_vectors`.

    Returns ``ids`` (n,) and ``vectors`` (n, d (d + 1) / 2) — 45 numbers for all 9 features,
    always finite. Keyword arguments are passed to :func:`segment_covariances`.
    """
    ids, covs = segment_covariances(cloud, labels, config, **kwargs)
    config = config or DescriptorConfig()
    if len(ids) == 0:
        return ids, np.zeros((0, config.vector_length))
    vectors = log_euclidean_vectors(covs)
    if not np.all(np.isfinite(vectors)):  # cannot happen for an SPD input; checked, not assumed
        raise DescriptorError("a descriptor came out non-finite")
    return ids, vectors


def describe_segmentation(
    cloud: PointCloud, segmentation: Segmentation, config: DescriptorConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`describe` of the clusters of ``segmentation`` (from
    :func:`~occlusion_cli.segment.segment_cloud` on ``cloud``) as CORE describes them: normals
    estimated once over the filtered cloud that was clustered (in range, plane removed), and
    clusters with fewer than ``config.min_points`` valid points left out (their ids are missing
    from the returned ``ids``).

    Returns ``ids`` (n,) int64 cluster ids and ``vectors`` (n, d (d + 1) / 2).
    """
    return describe(cloud, segmentation.labels, config, normal_support=segmentation.kept, skip_small=True)

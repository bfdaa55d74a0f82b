"""One frame through the recognition chain of the paper: segment -> describe -> classify.

:func:`classify_frame` is the one place where a frame is segmented
(:func:`occlusion_cli.segment.segment_cloud`), each segment is described by its covariance
descriptor (:func:`occlusion_cli.features.covariance.describe_segmentation`, with the model's
own descriptor settings and normals estimated over the segmented cloud: in range, plane removed,
as CORE), and the descriptors are classified with a trained model. Commands format its
:class:`FrameClassification` their own way (``occlude batch`` as Parquet rows; ``occlude
classify`` as JSON and PCD fields).

Heavy modules (scipy, open3d, scikit-learn) are imported inside the function, so importing
this module costs only numpy.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from occlusion_cli.cloud import PointCloud
    from occlusion_cli.features.grid_normals import Intrinsics
    from occlusion_cli.segment.params import SegmentParams
    from occlusion_cli.segment.pipeline import Segmentation


@dataclasses.dataclass(frozen=True)
class FrameClassification:
    """What :func:`classify_frame` found in one frame of N points.

    - ``segmentation``: the frame's :class:`~occlusion_cli.segment.pipeline.Segmentation`
      (``labels`` (N,) int32 cluster per point, ``clusters`` with centroids in metres).
    - ``classes``: the model's class names, as strings, in the model's order (k of them).
    - ``ids``: (n,) int, the cluster ids that could be described, ascending; the others had
      too few points with valid features (see :attr:`skipped_ids`).
    - ``vectors``: (n, m) float64 descriptor vectors, row i for cluster ``ids[i]``.
    - ``labels``: (n,) str, predicted class name of each described cluster.
    - ``probabilities``: (n, k) float64, columns in ``classes`` order, rows sum to 1. Platt
      probabilities when ``calibrated``; else (a model fitted without probabilities) one-hot
      rows of the predicted class.
    - ``seconds``: wall-clock seconds for the whole frame.
    """

    segmentation: Segmentation
    classes: tuple[str, ...]
    ids: np.ndarray
    vectors: np.ndarray
    labels: np.ndarray
    probabilities: np.ndarray
    calibrated: bool
    seconds: float

    @property
    def class_indices(self) -> np.ndarray:
        """(n,) int64: index into ``classes`` of each described cluster's label."""
        return np.array([self.classes.index(str(label)) for label in self.labels], dtype=np.int64)

    @property
    def confidences(self) -> np.ndarray:
        """(n,) float64: the probability of each described cluster's own label."""
        return self.probabilities[np.arange(len(self.ids)), self.class_indices]

    @property
    def skipped_ids(self) -> list[int]:
        """Cluster ids that were segmented but not described (too few valid points)."""
        described = {int(i) for i in self.ids}
        return [c.id for c in self.segmentation.clusters if c.id not in described]

    def point_classes(self) -> np.ndarray:
        """(N,) int32: class index (into ``classes``) of every point, -1 where unclassified."""
        lookup = np.full(len(self.segmentation.clusters) + 1, -1, dtype=np.int32)
        for cluster_id, index in zip(self.ids.tolist(), self.class_indices.tolist(), strict=True):
            lookup[cluster_id] = index
        # labels are -1..K-1; -1 maps to the last slot, which stays -1.
        return lookup[self.segmentation.labels]


def classify_frame(cloud: PointCloud, model: Any, segment_params: SegmentParams | None = None) -> FrameClassification:
    """Segment ``cloud``, describe every cluster and classify the descriptors.

    ``model`` is a :class:`~occlusion_cli.learn.modelfile.TrainedModel` (anything with an
    ``estimator`` and a ``descriptor`` :class:`~occlusion_cli.features.covariance.DescriptorConfig`);
    ``segment_params`` defaults to :class:`~occlusion_cli.segment.params.SegmentParams()`.
    Raises what segmentation and description raise for bad input (typed errors).
    """
    from occlusion_cli.features.covariance import describe_segmentation
    from occlusion_cli.segment import segment_cloud

    start = time.perf_counter()
    estimator = model.estimator
    classes = tuple(str(c) for c in estimator.classes_.tolist())
    seg = segment_cloud(cloud, segment_params)
    ids, vectors = describe_segmentation(cloud, seg, model.descriptor)
    calibrated = hasattr(estimator, "prob_a_")
    if len(ids):
        both = getattr(estimator, "predict_with_proba", None) if calibrated else None
        if both is not None:  # occlude's estimator: one evaluation of the kernel for both
            predicted, probabilities = both(vectors)
        else:
            predicted = estimator.predict(vectors)
            probabilities = estimator.predict_proba(vectors) if calibrated else None
        labels = np.array([str(v) for v in predicted], dtype=object)
        if probabilities is not None:
            probabilities = np.asarray(probabilities, dtype=np.float64)
        else:
            probabilities = (labels[:, None] == np.array(classes, dtype=object)[None, :]).astype(np.float64)
    else:
        labels = np.zeros(0, dtype=object)
        probabilities = np.zeros((0, len(classes)))
    return FrameClassification(
        segmentation=seg,
        classes=classes,
        ids=np.asarray(ids),
        vectors=vectors,
        labels=labels,
        probabilities=probabilities,
        calibrated=calibrated,
        seconds=time.perf_counter() - start,
    )


def classify_parts(cloud: PointCloud, labels: np.ndarray, model: Any, normal_support: np.ndarray,
                   camera: Intrinsics | None = None,
                   support_plane: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Describe and classify the point sets ``labels`` (N,) (ids >= 0, -1 = none) of ``cloud``
    as :func:`classify_frame` describes its segments (normals over ``normal_support``, the
    segmented cloud; sets with too few valid points left out). Used for the parts of a segment
    that covers several tracked objects (:mod:`occlusion_cli.track.recording`). ``camera``:
    the frame's pinhole intrinsics if fitted (``Segmentation.camera``); ``support_plane``: the
    segmentation's plane (``Segmentation.plane_coefficients``), for a model whose descriptor
    uses the height above it.

    Returns ``ids`` (n,) and ``probabilities`` (n, k) in the model's class order (one-hot rows
    for a model without probabilities).
    """
    from occlusion_cli.features.covariance import describe

    estimator = model.estimator
    classes = [str(c) for c in estimator.classes_.tolist()]
    ids, vectors = describe(cloud, labels, model.descriptor, normal_support=normal_support, skip_small=True,
                            camera=camera, support_plane=support_plane)
    if len(ids) == 0:
        return np.asarray(ids), np.zeros((0, len(classes)))
    if hasattr(estimator, "prob_a_"):
        return np.asarray(ids), np.asarray(estimator.predict_proba(vectors), dtype=np.float64)
    predicted = [str(v) for v in estimator.predict(vectors)]
    return np.asarray(ids), np.array([[float(p == c) for c in classes] for p in predicted])


"""occlusion_cli.pipeline.classify_frame, checked against the ground truth of synthetic scenes
(boxes and cylinders on a floor, every point labelled with the object it was sampled on)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from occlusion_cli.batch import synthetic
from occlusion_cli.features.covariance import DescriptorConfig, describe
from occlusion_cli.learn.estimator import LogEuclideanSVC
from occlusion_cli.pipeline import classify_frame
from occlusion_cli.segment.params import SegmentParams

PARAMS = SegmentParams(**synthetic.synthetic_segment_params())


@pytest.fixture(scope="module")
def training():
    """Descriptor vectors of the ground-truth segments of random scenes, and their kinds."""
    rng = np.random.default_rng(0)
    vectors, names = [], []
    for _ in range(6):
        objects = synthetic.random_scene(rng, n_objects=4)
        cloud = synthetic.render_frame(objects, rng)
        labels = cloud.field("label").astype(np.int64) - 1  # floor -> -1 (no segment)
        ids, vecs = describe(cloud, labels, DescriptorConfig(), normal_support=labels >= 0)
        vectors.append(vecs)
        names += [objects[i].kind for i in ids]
    return np.vstack(vectors), np.array(names)


def _model(training, probability: bool, **descriptor):
    X, y = training
    estimator = LogEuclideanSVC(probability=probability, probability_cv=3, random_state=0).fit(X, y)
    return SimpleNamespace(estimator=estimator, descriptor=DescriptorConfig(**descriptor))


def _scene(seed: int):
    rng = np.random.default_rng(seed)
    objects = synthetic.random_scene(rng, n_objects=3)
    return objects, synthetic.render_frame(objects, rng)


def test_every_object_is_one_segment_of_its_true_class(training):
    objects, cloud = _scene(21)
    found = classify_frame(cloud, _model(training, probability=True), PARAMS)
    truth = cloud.field("label").astype(np.int64)
    assert found.classes == ("box", "cylinder") and found.calibrated
    assert len(found.ids) == len(objects) and found.skipped_ids == []
    assert found.vectors.shape == (len(objects), 45)
    np.testing.assert_allclose(found.probabilities.sum(axis=1), 1.0)
    seg_labels = found.segmentation.labels
    for row, cluster_id in enumerate(found.ids):
        owners, counts = np.unique(truth[seg_labels == cluster_id], return_counts=True)
        owner = int(owners[np.argmax(counts)])
        assert owner > 0 and counts.max() / counts.sum() > 0.95  # one object, not the floor
        assert found.labels[row] == objects[owner - 1].kind
        assert found.confidences[row] == found.probabilities[row, found.classes.index(objects[owner - 1].kind)]
    # Per point: floor points are unclassified; clustered object points carry their true kind.
    point_classes = found.point_classes()
    assert point_classes.dtype == np.int32 and point_classes.shape == (len(cloud),)
    assert np.all(point_classes[truth == 0] == -1)
    for k, obj in enumerate(objects, start=1):
        clustered = (truth == k) & (seg_labels >= 0)
        assert clustered.sum() > 0.9 * (truth == k).sum()
        assert np.all(point_classes[clustered] == found.classes.index(obj.kind))


def test_a_model_without_probabilities_gives_the_same_labels_as_one_hot_rows(training):
    _, cloud = _scene(22)
    calibrated = classify_frame(cloud, _model(training, probability=True), PARAMS)
    plain = classify_frame(cloud, _model(training, probability=False), PARAMS)
    assert not plain.calibrated
    # Platt scaling does not change the SVM's decisions.
    assert plain.labels.tolist() == calibrated.labels.tolist()
    expected = np.array([[float(label == c) for c in plain.classes] for label in plain.labels])
    np.testing.assert_array_equal(plain.probabilities, expected)
    assert np.all(plain.confidences == 1.0)


def test_segments_with_too_few_valid_points_are_skipped_and_stay_unclassified(training):
    _, cloud = _scene(23)
    sizes = sorted(c.point_count for c in classify_frame(cloud, _model(training, True), PARAMS).segmentation.clusters)
    threshold = (sizes[0] + sizes[-1]) // 2  # between the smallest and the largest object
    found = classify_frame(cloud, _model(training, True, min_points=threshold), PARAMS)
    clusters = found.segmentation.clusters
    small = {c.id for c in clusters if c.point_count < threshold}
    assert small and set(found.skipped_ids) >= small
    assert set(found.ids.tolist()) | set(found.skipped_ids) == {c.id for c in clusters}
    assert len(found.ids) == len(found.labels) == len(found.probabilities) >= 1
    point_classes = found.point_classes()
    for cluster_id in found.skipped_ids:
        assert np.all(point_classes[found.segmentation.labels == cluster_id] == -1)


def test_a_frame_without_objects_has_no_segments(training):
    rng = np.random.default_rng(24)
    cloud = synthetic.render_frame([], rng)  # the floor only: removed as the plane
    found = classify_frame(cloud, _model(training, True), PARAMS)
    assert found.ids.size == 0 and found.probabilities.shape == (0, 2)
    assert found.labels.size == 0 and found.confidences.size == 0
    assert np.all(found.point_classes() == -1)


def test_a_support_height_model_reads_each_segments_top_above_the_plane_it_found():
    """classify_frame describes with the segmentation's own support plane: the last number of
    each segment's descriptor is the log of its top height, and that is the object's height."""
    from occlusion_cli.segment import segment_cloud

    config = DescriptorConfig(support_height=True)
    rng = np.random.default_rng(0)
    vectors, names = [], []
    for _ in range(4):
        objects = synthetic.random_scene(rng, n_objects=4)
        cloud = synthetic.render_frame(objects, rng)
        labels = cloud.field("label").astype(np.int64) - 1
        plane = segment_cloud(cloud, PARAMS).plane_coefficients
        ids, vecs = describe(cloud, labels, config, normal_support=labels >= 0, support_plane=plane)
        vectors.append(vecs)
        names += [objects[i].kind for i in ids]
    estimator = LogEuclideanSVC(block_sizes=config.block_lengths).fit(np.vstack(vectors), np.array(names))
    objects, cloud = _scene(21)
    found = classify_frame(cloud, SimpleNamespace(estimator=estimator, descriptor=config), PARAMS)
    assert found.vectors.shape == (len(objects), 46)
    truth = cloud.field("label").astype(np.int64)
    for row, cluster_id in enumerate(found.ids):
        owners, counts = np.unique(truth[found.segmentation.labels == cluster_id], return_counts=True)
        obj = objects[int(owners[np.argmax(counts)]) - 1]
        assert np.exp(found.vectors[row, -1]) == pytest.approx(obj.size_m[1], abs=0.02)

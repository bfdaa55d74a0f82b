"""The point-cloud model checks shapes and keeps metadata through selections."""

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import MissingFieldError


def test_shapes_are_checked():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        PointCloud(points=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="colors"):
        PointCloud(points=np.zeros((4, 3)), colors=np.zeros((3, 3), np.uint8))
    with pytest.raises(ValueError, match="organized"):
        PointCloud(points=np.zeros((6, 3)), shape=(4, 2))
    with pytest.raises(ValueError, match="attribute"):
        PointCloud(points=np.zeros((2, 3)), fields={"x": np.zeros(2)})


def test_select_keeps_fields_and_drops_organization():
    pts = np.arange(12, dtype=np.float32).reshape(4, 3)
    pts[1] = np.nan
    cloud = PointCloud(pts, fields={"label": np.array([1, 2, 3, 4], np.uint32)}, shape=(2, 2),
                       stamp_ns=5, frame_id="cam")
    assert cloud.finite_mask().tolist() == [True, False, True, True]
    sub = cloud.select(cloud.finite_mask())
    assert len(sub) == 3 and sub.shape is None
    assert sub.field("label").tolist() == [1, 3, 4]
    assert sub.stamp_ns == 5 and sub.frame_id == "cam"
    assert sub.points.dtype == np.float32
    assert cloud.select(np.ones(4, bool)).shape == (2, 2)


def test_missing_field_names_what_exists():
    cloud = PointCloud(np.zeros((2, 3)), fields={"intensity": np.zeros(2)})
    with pytest.raises(MissingFieldError, match="intensity"):
        cloud.field("label")

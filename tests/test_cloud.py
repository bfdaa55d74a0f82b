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


def test_colour_coordinates_and_normals_are_not_called_missing_fields():
    """rgb, x and normal_x are listed among a cloud's PCD fields but kept outside ``fields``:
    asking for one says what it is instead of 'no field' next to a list that contains it."""
    cloud = PointCloud(np.zeros((2, 3)), colors=np.zeros((2, 3), np.uint8), normals=np.ones((2, 3)),
                       fields={"intensity": np.zeros(2)})
    for name, what in (("rgb", "colour"), ("x", "coordinate"), ("normal_x", "normal")):
        with pytest.raises(MissingFieldError) as info:
            cloud.field(name)
        assert what in str(info.value) and "no field" not in str(info.value)
        assert "intensity" in str(info.value)
    with pytest.raises(MissingFieldError, match="no field 'rgb'"):  # a colourless cloud has none
        PointCloud(np.zeros((2, 3))).field("rgb")

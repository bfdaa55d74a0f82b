"""Normals: geometry known by construction, orientation toward the viewpoint, NaN where undefined."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import ConfigError
from occlusion_cli.features.normals import NormalParams, cloud_normals, estimate_normals


def plane_grid(z: float = 1.0, n: int = 30, step: float = 0.005) -> np.ndarray:
    g = np.mgrid[0:n, 0:n].reshape(2, -1).T * step
    return np.c_[g, np.full(len(g), z)]


@pytest.mark.parametrize("method", ["radius", "knn", "hybrid"])
def test_plane_normals_point_back_to_the_sensor(method):
    pts = plane_grid(z=1.0)
    normals = estimate_normals(pts, NormalParams(method=method, radius_m=0.02, k=10))
    # the plane z = 1 seen from the origin: the normal toward the sensor is -z
    assert np.allclose(normals, [0, 0, -1], atol=1e-6)


def test_viewpoint_from_the_sensor_pose_flips_orientation():
    pts = plane_grid(z=1.0)
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 3.0]  # sensor above the plane now
    normals = cloud_normals(PointCloud(pts, sensor_pose=pose), NormalParams(radius_m=0.02))
    assert np.allclose(normals, [0, 0, 1], atol=1e-6)


def test_sphere_normals_are_radial():
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(4000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centre = np.array([0.0, 0.0, 2.0])
    pts = centre + 0.1 * dirs
    normals = estimate_normals(pts, NormalParams(method="knn", k=20))
    cos = np.abs(np.einsum("ij,ij->i", normals, dirs))
    assert np.median(cos) > 0.99
    facing = np.einsum("ij,ij->i", -pts, normals) >= 0  # every normal faces the origin
    assert facing.all()


def test_isolated_points_outside_support_and_nan_points_get_nan():
    pts = plane_grid(z=1.0, n=10)
    pts = np.vstack([pts, [[5.0, 5.0, 5.0]], [[np.nan, 0.0, 1.0]]])
    support = np.ones(len(pts), bool)
    support[0] = False
    normals = estimate_normals(pts, NormalParams(radius_m=0.02), support=support)
    assert np.isnan(normals[0]).all()  # not in the support
    assert np.isnan(normals[-2]).all()  # no neighbour within 2 cm
    assert np.isnan(normals[-1]).all()  # NaN coordinate
    assert np.isfinite(normals[1:-2]).all()


def test_bad_settings_are_config_errors():
    with pytest.raises(ConfigError):
        NormalParams(method="magic")
    with pytest.raises(ConfigError):
        NormalParams(radius_m=-1)
    with pytest.raises(ConfigError):
        NormalParams.from_dict({"radius": 0.03})

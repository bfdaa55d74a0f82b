"""Organized-grid normals: exact on rendered planes, equal to a brute-force box covariance
written here, close to radius PCA normals on real Kinect frames, and radius on clouds that are
not organized pinhole images."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from occlusion_cli import _kernels
from occlusion_cli.cloud import PointCloud
from occlusion_cli.features.grid_normals import Intrinsics, estimate_intrinsics, organized_normals
from occlusion_cli.features.normals import NormalParams, cloud_normals

F, CX, CY = 525.0, 79.5, 59.5
H, W = 120, 160


def rays(h: int = H, w: int = W) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([(u - CX) / F, (v - CY) / F, np.ones((h, w))], axis=-1)


def render_planes(planes: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """The nearest of several planes n . p + d = 0 along every pixel ray: (H * W, 3)."""
    r = rays()
    depth = np.full((H, W), np.inf)
    for normal, d in planes:
        t = -d / (r @ normal)
        t[t <= 0] = np.inf
        depth = np.minimum(depth, t)
    pts = r * depth[..., None]
    pts[~np.isfinite(depth)] = np.nan
    return pts.reshape(-1, 3)


def test_intrinsics_are_recovered_and_non_pinhole_clouds_refused():
    pts = render_planes([(np.array([0.0, 0.0, 1.0]), -1.5)])
    k = estimate_intrinsics(pts, (H, W))
    assert k is not None
    assert np.allclose([k.fx, k.fy, k.cx, k.cy], [F, F, CX, CY], atol=1e-6)
    rng = np.random.default_rng(0)
    assert estimate_intrinsics(rng.normal(size=(H * W, 3)), (H, W)) is None


def test_the_pinhole_line_fit_is_least_squares():
    """The centred two-sum fit of each axis (pixel = f ratio + c) against numpy's
    least-squares solver, on exact and on jittered pixels, and what it refuses."""
    from occlusion_cli.features.grid_normals import _PINHOLE_TOLERANCE_PX, _fit_line

    rng = np.random.default_rng(5)
    ratio = rng.uniform(-0.6, 0.6, 4000)
    for jitter in (0.0, 0.01):
        pixel = 525.0 * ratio + 319.5 + rng.normal(0, jitter, len(ratio))
        design = np.stack([ratio, np.ones_like(ratio)], axis=1)
        reference = np.linalg.lstsq(design, pixel, rcond=None)[0]
        found = _fit_line(ratio, pixel)
        assert found is not None
        np.testing.assert_allclose(found, reference, rtol=1e-12)
    assert _fit_line(ratio, -525.0 * ratio + 319.5) is None  # f <= 0: no camera
    assert _fit_line(np.full(10, 0.2), np.arange(10.0)) is None  # one ratio: no line
    off = 525.0 * ratio + 319.5
    off[7] += 2 * _PINHOLE_TOLERANCE_PX  # one pixel off its column: not a pinhole image
    assert _fit_line(ratio, off) is None


def test_intrinsics_asked_again_for_the_same_frame_are_the_same_and_never_stale():
    from occlusion_cli.features import grid_normals

    pts = render_planes([(np.array([0.0, 0.0, 1.0]), -1.5)]).astype(np.float32)
    grid_normals._last_fit = None
    fresh_64 = estimate_intrinsics(pts.astype(np.float64), (H, W))  # segmentation's float64 copy
    grid_normals._last_fit = None
    fresh_32 = estimate_intrinsics(pts, (H, W))  # the frame as stored, fitted anew
    assert fresh_32 is not None and fresh_32 == fresh_64
    assert grid_normals._last_fit is not None  # kept with its sampled rows
    assert estimate_intrinsics(pts.astype(np.float64), (H, W)) == fresh_32  # the kept answer
    # a frame that differs in a sampled row (a point moved off its pixel) is fitted anew: refused
    moved = pts.copy()
    stride = max(1, (H * W) // grid_normals._FIT_PIXELS) | 1
    moved[7 * stride] += np.float32(0.3)
    assert estimate_intrinsics(moved, (H, W)) is None
    assert estimate_intrinsics(pts, (H, W)) == fresh_32


def test_tilted_plane_normals_are_exact_and_face_the_sensor():
    normal = np.array([0.3, -0.2, 1.0])
    normal /= np.linalg.norm(normal)
    pts = render_planes([(normal, -1.2)])
    out = cloud_normals(PointCloud(pts, shape=(H, W)), NormalParams(method="grid"))
    assert np.isfinite(out).all()
    # toward the origin: the plane's normal with d < 0 points away, so expect -normal
    assert np.allclose(out, -normal, atol=1e-6)


def test_smallest_eigenvector_matches_numpy_on_random_and_degenerate_matrices():
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = rng.normal(size=(3, 3)) * rng.uniform(1e-4, 10)
        cov = a @ a.T
        got = _kernels.smallest_eigenvector(cov)
        vals, vecs = np.linalg.eigh(cov)
        if vals[1] - vals[0] < 1e-6 * vals[2]:
            continue  # the smallest eigenvector is not unique
        assert abs(abs(got @ vecs[:, 0]) - 1) < 1e-6
    line = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])  # points on a line: any orthogonal vector
    got = _kernels.smallest_eigenvector(line)
    assert abs(np.linalg.norm(got) - 1) < 1e-12 and abs(got @ [1.0, 2.0, 3.0]) < 1e-9
    assert np.isnan(_kernels.smallest_eigenvector(np.zeros((3, 3)))).all()


def brute_force_normal(pts, labels, r, c, k: Intrinsics, radius, dist_to_edge):
    """The box covariance of one pixel, written out with no integral image."""
    img = pts.reshape(H, W, 3)
    lab = labels.reshape(H, W)
    z = img[r, c, 2]
    hu = max(1, min(64, int(np.floor(radius * k.fx / z))))
    hv = max(1, min(64, int(np.floor(radius * k.fy / z))))
    if dist_to_edge is not None:
        d = dist_to_edge[r, c]
        if d < 1:
            return np.full(3, np.nan)
        hu, hv = min(hu, d), min(hv, d)
    box = img[max(0, r - hv): r + hv + 1, max(0, c - hu): c + hu + 1].reshape(-1, 3)
    same = lab[max(0, r - hv): r + hv + 1, max(0, c - hu): c + hu + 1].ravel() == lab[r, c]
    sel = box[same]
    if len(sel) < 3:
        return np.full(3, np.nan)
    vecs = np.linalg.eigh(np.cov(sel.T))[1]
    n = vecs[:, 0]
    return -n if n @ (-img[r, c]) < 0 else n


@pytest.mark.parametrize("method", ["grid", "grid-segment"])
def test_grid_normals_equal_a_brute_force_box_covariance(method):
    rng = np.random.default_rng(2)
    # a noisy scene with depth jumps: a tilted plane seen through a nearer tilted patch
    back = render_planes([(np.array([-0.4, 0.0, 1.0]) / 1.077, -1.6)])
    front = render_planes([(np.array([0.2, 0.1, 1.0]) / 1.025, -0.9)])
    v, u = np.divmod(np.arange(H * W), W)
    patch = (abs(u - 60) < 35) & (abs(v - 50) < 30)
    pts = np.where(patch[:, None], front, back) + rng.normal(scale=0.002, size=back.shape)
    support = rng.random(H * W) > 0.1
    labels = (pts[:, 0] > 0).astype(np.int64)  # two "segments"
    want = support & (rng.random(H * W) < 0.05)
    k = estimate_intrinsics(np.where(np.isnan(pts), np.nan, pts), (H, W))
    k = Intrinsics(F, F, CX, CY) if k is None else k
    factor = 0.02 if method == "grid" else 0.0
    out = organized_normals(
        pts, (H, W), k, radius_m=0.03, support=support, want=want,
        labels=labels if method == "grid-segment" else None, depth_change_factor=factor,
    )
    lab = np.where(support, labels if method == "grid-segment" else 0, -1)
    dist = None
    if factor:
        z = pts[:, 2].reshape(H, W)
        l2 = lab.reshape(H, W)
        edge = np.zeros((H, W), bool)
        for dr, dc in ((0, 1), (1, 0)):
            a = (slice(0, H - dr), slice(0, W - dc))
            b = (slice(dr, H), slice(dc, W))
            jump = (l2[a] >= 0) & (l2[a] == l2[b])
            edge[a] |= jump & (np.abs(z[a] - z[b]) > factor * np.abs(z[a]))
            edge[b] |= jump & (np.abs(z[a] - z[b]) > factor * np.abs(z[b]))
        assert edge.sum() > 100  # the patch's outline
        dist = ndimage.distance_transform_cdt(~edge, metric="chessboard")
    assert np.isnan(out[~want]).all()
    checked = 0
    for p in np.flatnonzero(want):
        expect = brute_force_normal(pts, lab, *divmod(p, W), k, 0.03, dist)
        if np.isnan(expect).any():
            assert np.isnan(out[p]).all()
            continue
        assert abs(out[p] @ expect - 1) < 1e-6
        checked += 1
    assert checked > 500


@pytest.mark.slow
@pytest.mark.shared_data
@pytest.mark.parametrize("name", ["mosd/learn33.pcd"])
@pytest.mark.parametrize("method, median_deg, p75_deg", [("grid", 5.0, 12.0), ("grid-segment", 5.0, 12.0)])
def test_grid_normals_on_a_real_frame_are_close_to_radius_pca(shared_data, name, method, median_deg, p75_deg):
    """Angles to radius-0.03 m PCA normals over the same support, at the segments' pixels.
    Measured medians 2.6-2.7 degrees (75th percentiles 6-8); the bounds leave room, they are
    a check that the windows are metric and oriented, not a target."""
    from occlusion_cli.io.pcd import read_pcd
    from occlusion_cli.segment import SegmentParams, segment_cloud

    cloud = read_pcd(shared_data(name))
    seg = segment_cloud(cloud, SegmentParams(min_range_m=0.0))
    want = seg.labels >= 0
    ref = cloud_normals(cloud, NormalParams(method="radius"), seg.kept)
    got = cloud_normals(cloud, NormalParams(method=method), seg.kept, want=want, labels=seg.labels)
    assert np.isnan(got[~want]).all()
    assert np.mean(np.isfinite(got[want, 0])) > 0.98
    ok = want & np.isfinite(got[:, 0]) & np.isfinite(ref[:, 0])
    angle = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", got[ok], ref[ok])), 0, 1)))
    assert np.median(angle) < median_deg
    assert np.percentile(angle, 75) < p75_deg
    # oriented as the reference: toward the sensor at the origin
    assert (np.einsum("ij,ij->i", got[ok], -cloud.points[ok]) >= 0).all()

def test_unorganized_cloud_falls_back_to_radius_normals():
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-0.1, 0.1, (2000, 2)), np.full(2000, 1.0)]
    cloud = PointCloud(pts)
    a = cloud_normals(cloud, NormalParams(method="grid"))
    b = cloud_normals(cloud, NormalParams(method="radius"))
    assert np.array_equal(a, b, equal_nan=True)


def test_intrinsics_of_a_small_object_alone_in_its_image():
    """A training view holds one small object (a few hundred valid pixels, NaN elsewhere): the
    sparse pixel sample misses most of it, yet the camera is recovered, so grid normals do
    not fall back to radius normals for such views."""
    pts = render_planes([(np.array([0.0, 0.0, 1.0]), -1.5)]).reshape(H, W, 3)
    keep = np.zeros((H, W), dtype=bool)
    keep[50:62, 70:85] = True  # 180 pixels
    pts[~keep] = np.nan
    k = estimate_intrinsics(pts.reshape(-1, 3), (H, W))
    assert k is not None
    assert np.allclose([k.fx, k.fy, k.cx, k.cy], [F, F, CX, CY], atol=1e-6)

"""grid-radius normals: radius normals whose neighbours come from the image window. Scanning
every pixel must give exactly the k-d tree's radius neighbourhood (open3d's radius PCA is the
reference); the sampled default must stay within a degree of it at the median."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.cloud import PointCloud
from occlusion_cli.features.normals import NormalParams, cloud_normals

F, CX, CY = 525.0, 79.5, 59.5
H, W = 120, 160


def angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", a, b)), 0, 1)))


def rendered_scene(seed: int = 0) -> np.ndarray:
    """A sphere of radius 0.1 m in front of a tilted plane, with depth noise and holes: a
    curved surface, a depth jump at its silhouette and isolated points (h * w, 3)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - CX) / F, (v - CY) / F, np.ones((H, W))], axis=-1)
    plane_n, plane_d = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0]), -1.4
    depth = -plane_d / (rays @ plane_n)
    centre, radius = np.array([0.0, 0.0, 1.0]), 0.1
    # ray-sphere intersection, t^2 |r|^2 - 2 t r.c + |c|^2 - R^2 = 0
    a = np.einsum("hwk,hwk->hw", rays, rays)
    b = rays @ centre
    disc = b * b - a * (centre @ centre - radius**2)
    t = (b - np.sqrt(np.where(disc > 0, disc, np.nan))) / a
    depth = np.where(np.isfinite(t), np.minimum(t, depth), depth)
    depth *= 1 + rng.normal(0, 0.002, depth.shape)
    pts = rays * depth[..., None]
    holes = rng.random((H, W)) < 0.15
    pts[holes] = np.nan
    # isolated survivors in a region of holes: too few neighbours, NaN as radius normals give
    pts[5:25, 5:25] = np.nan
    pts[10, 10] = rays[10, 10] * 1.3
    return pts.reshape(-1, 3)


def test_every_pixel_scanned_gives_the_radius_neighbourhood_exactly():
    cloud = PointCloud(rendered_scene(), shape=(H, W))
    support = np.isfinite(cloud.points[:, 2])
    ref = cloud_normals(cloud, NormalParams(method="radius"), support)
    got = cloud_normals(cloud, NormalParams(method="grid-radius", sample_half_px=0, centre_step_px=1), support)
    # the same points have normals, and the same normals (to rounding)
    assert np.array_equal(np.isfinite(got[:, 0]), np.isfinite(ref[:, 0]))
    assert np.isnan(got[10 * W + 10]).all()
    ok = np.isfinite(ref[:, 0])
    assert ok.sum() > 0.8 * support.sum()
    assert angles_deg(got[ok], ref[ok]).max() < 1e-4
    # oriented as the reference: toward the sensor at the origin
    assert np.all(np.einsum("ij,ij->i", got[ok], ref[ok]) > 0)


def test_sampled_windows_stay_close_to_radius_normals_and_compute_only_what_is_wanted():
    cloud = PointCloud(rendered_scene(1), shape=(H, W))
    support = np.isfinite(cloud.points[:, 2])
    want = support & (np.arange(H * W) % 3 == 0)
    ref = cloud_normals(cloud, NormalParams(method="radius"), support)
    got = cloud_normals(cloud, NormalParams(method="grid-radius", centre_step_px=1), support, want=want)
    assert np.isnan(got[~want]).all()
    ok = want & np.isfinite(ref[:, 0]) & np.isfinite(got[:, 0])
    assert ok.sum() > 0.95 * (want & np.isfinite(ref[:, 0])).sum()
    # a subsample of the same neighbourhood: sampling noise only (2 mm depth noise here;
    # measured median 1.2 degrees, 95th percentile 3.6)
    angle = angles_deg(got[ok], ref[ok])
    assert np.median(angle) < 2.0
    assert np.percentile(angle, 95) < 8.0


@pytest.mark.parametrize("value", [-1, 2.5, True])
def test_bad_sample_half_is_refused(value):
    from occlusion_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="sample_half_px"):
        NormalParams(method="grid-radius", sample_half_px=value)


def test_old_settings_without_sample_half_load_with_the_default():
    params = NormalParams.from_dict({"method": "grid", "radius_m": 0.03, "k": 30, "min_neighbours": 3,
                                     "depth_change_factor": 0.02})
    assert params.sample_half_px == NormalParams().sample_half_px


@pytest.mark.slow
@pytest.mark.shared_data
def test_on_a_real_frame_grid_radius_is_radius_normals(shared_data):
    """A real Kinect frame (mOSD learn33), every finite point in 0.3-2 m: exact mode equal to
    open3d's radius PCA (measured max 3e-6 degrees), the sampled default within 0.62 degrees
    at the median (measured 0.54-0.62 on three frames) where grid-segment's 99th percentile
    is 73-85 degrees (box windows reach across silhouettes)."""
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(shared_data("mosd/learn33.pcd"))
    z = cloud.points[:, 2]
    support = np.isfinite(z) & (z > 0.3) & (z < 2.0)
    ref = cloud_normals(cloud, NormalParams(method="radius"), support)
    exact = cloud_normals(cloud, NormalParams(method="grid-radius", sample_half_px=0, centre_step_px=1), support)
    assert np.array_equal(np.isfinite(exact[:, 0]), np.isfinite(ref[:, 0]))
    ok = np.isfinite(ref[:, 0])
    assert angles_deg(exact[ok], ref[ok]).max() < 1e-3
    sampled = cloud_normals(cloud, NormalParams(method="grid-radius"), support)
    angle = angles_deg(sampled[ok], ref[ok])
    assert np.median(angle) < 1.0
    assert np.percentile(angle, 99) < 10.0


def test_segment_variant_is_radius_normals_of_each_segment_alone():
    """grid-radius-segment, every pixel scanned: the radius PCA of each segment's own points
    (open3d on that segment alone), so a touching neighbour never enters a normal."""
    from occlusion_cli.features.normals import estimate_normals

    pts = rendered_scene(2)
    cloud = PointCloud(pts, shape=(H, W))
    support = np.isfinite(pts[:, 2])
    # two segments touching along a column through the sphere, and the plane
    labels = np.full(H * W, -1)
    sphere = support & (pts[:, 2] < 1.15)
    col = np.arange(H * W) % W
    labels[sphere & (col < 80)], labels[sphere & (col >= 80)], labels[support & ~sphere] = 0, 1, 2
    got = cloud_normals(cloud, NormalParams(method="grid-radius-segment", sample_half_px=0, centre_step_px=1), support,
                        labels=labels)
    for lab in (0, 1, 2):
        mine = labels == lab
        ref = estimate_normals(pts, NormalParams(method="radius"), support=mine)
        assert np.array_equal(np.isfinite(got[mine, 0]), np.isfinite(ref[mine, 0]))
        ok = mine & np.isfinite(ref[:, 0])
        assert ok.sum() > 100
        assert angles_deg(got[ok], ref[ok]).max() < 1e-4
    # and it differs from the whole-support radius normals where the halves touch
    whole = cloud_normals(cloud, NormalParams(method="grid-radius", sample_half_px=0, centre_step_px=1), support)
    seam = sphere & (np.abs(col - 79.5) < 3) & np.isfinite(got[:, 0])
    assert np.median(angles_deg(got[seam], whole[seam])) > 1.0


def test_centre_step_shares_the_block_normal_within_a_segment_only():
    """centre_step_px 2: a pixel takes the normal of its 2 x 2 block's first pixel when that
    pixel is a support pixel of the same segment (its own otherwise), oriented to itself."""
    pts = rendered_scene(3)
    cloud = PointCloud(pts, shape=(H, W))
    support = np.isfinite(pts[:, 2])
    col, row = np.arange(H * W) % W, np.arange(H * W) // W
    labels = np.where(support, (col >= 81).astype(int), -1)  # a segment border inside blocks
    own = cloud_normals(cloud, NormalParams(method="grid-radius", centre_step_px=1), support, labels=labels)
    shared = cloud_normals(cloud, NormalParams(method="grid-radius", centre_step_px=2, share_within_m=None),
                           support, labels=labels)
    first = (row - row % 2) * W + (col - col % 2)
    usable = support & support[first] & (labels[first] == labels) & np.isfinite(own[first, 0])
    expect = np.where(usable[:, None], own[first], own)
    flip = np.einsum("ij,ij->i", expect, -pts) < 0
    expect[flip] *= -1
    ok = support & np.isfinite(expect[:, 0])
    assert np.array_equal(np.isfinite(shared[:, 0]), ok)
    assert np.allclose(shared[ok], expect[ok], atol=1e-12)
    # pixels at the segment border (col 81 starts a block's second column) kept their own
    border = support & (col == 81)
    assert np.allclose(shared[border & ok], own[border & ok], atol=1e-12)


def test_blocks_share_only_where_they_span_at_most_share_within_m():
    """share_within_m: a 2 x 2 block shares its first pixel's normal only where the block's far
    corner, one pixel along both axes, lies within that distance at the first pixel's depth
    (sqrt(2) z / f); elsewhere every pixel keeps its own normal."""
    pts = rendered_scene(4)
    cloud = PointCloud(pts, shape=(H, W))
    support = np.isfinite(pts[:, 2])
    col, row = np.arange(H * W) % W, np.arange(H * W) // W
    own = cloud_normals(cloud, NormalParams(method="grid-radius", centre_step_px=1), support)
    everywhere = cloud_normals(cloud, NormalParams(method="grid-radius", centre_step_px=2, share_within_m=None),
                               support)
    # the scene's blocks span 2.4-4.3 mm (depths 0.89-1.6 m): a limit that splits them about half
    limit = 0.0032
    limited = cloud_normals(cloud, NormalParams(method="grid-radius", centre_step_px=2, share_within_m=limit),
                            support)
    first = (row - row % 2) * W + (col - col % 2)
    span = np.sqrt(2.0) * pts[first, 2] / F
    near, far = support & (span <= limit), support & (span > limit)
    assert near.sum() > 1000 and far.sum() > 1000
    assert np.array_equal(limited[near], everywhere[near], equal_nan=True)
    assert np.array_equal(limited[far], own[far], equal_nan=True)
    # with sharing somewhere different from every pixel its own (else this proves nothing)
    moved = near & (first != np.arange(H * W)) & np.isfinite(own[:, 0]) & np.isfinite(limited[:, 0])
    assert np.median(angles_deg(limited[moved], own[moved])) > 0.01


def test_old_settings_load_as_they_were_trained():
    """Model files written before centre_step_px and share_within_m existed: every pixel its own
    normal; before share_within_m: blocks shared at every depth."""
    base = {"method": "grid-radius", "radius_m": 0.03, "k": 30, "min_neighbours": 3, "depth_change_factor": 0.02,
            "sample_half_px": 8}
    assert NormalParams.from_dict(base).centre_step_px == 1
    older = NormalParams.from_dict({**base, "centre_step_px": 2})
    assert older.centre_step_px == 2 and older.share_within_m is None
    assert NormalParams.from_dict(NormalParams().to_dict()) == NormalParams()
    # "at every depth" has one spelling, so a model file never holds an infinity
    assert NormalParams(share_within_m=float("inf")).share_within_m is None


@pytest.mark.parametrize("value", [-0.001, float("nan"), True])
def test_bad_share_within_is_refused(value):
    from occlusion_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="share_within_m"):
        NormalParams(method="grid-radius", share_within_m=value)


@pytest.fixture
def one_centre_at_a_time():
    """Turns the four-centre (AVX2) kernel off for a reference computation, and back on."""
    from occlusion_cli import _kernels

    def compute(*args, **kwargs):
        was = _kernels.set_ball_vectors(False)
        try:
            return _kernels.ball_normals_at(*args, **kwargs)
        finally:
            _kernels.set_ball_vectors(was)

    return compute


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("own_label", [False, True])
@pytest.mark.parametrize("sample_half", [0, 8])
@pytest.mark.parametrize("blocks", [(1, None), (2, None), (2, 0.0032)])
def test_four_centres_at_once_are_bit_identical_to_one_at_a_time(dtype, own_label, sample_half, blocks,
                                                                 one_centre_at_a_time):
    """The AVX2 kernel computes four neighbouring pixels' balls (or four blocks' first pixels')
    in the lanes of one vector; each lane must add the same terms in the same order as the
    one-centre loop, so the normals are equal bit for bit (not merely close): the descriptors,
    and so the classifications, cannot depend on which CPU ran them."""
    from occlusion_cli import _kernels

    pts = rendered_scene(3).astype(dtype)
    finite = np.isfinite(pts[:, 2])
    col = np.arange(H * W) % W
    # support labels (one label), or two touching segments for the own-label variant
    label = np.where(finite, (col >= 80).astype(np.int32) if own_label else 0, -1).astype(np.int32)
    index = np.flatnonzero(finite)
    step, share = blocks
    kwargs = dict(fx=F, fy=F, radius_m=0.03, min_count=3, max_half_px=64, sample_half_px=sample_half,
                  viewpoint=np.zeros(3), own_label=own_label, centre_step_px=step, share_within_m=share,
                  segment=label if step > 1 else None)
    together = _kernels.ball_normals_at(pts, (H, W), label, index, **kwargs)
    alone = one_centre_at_a_time(pts, (H, W), label, index, **kwargs)
    assert np.isfinite(together[:, 0]).sum() > 0.8 * len(index)
    assert np.array_equal(together, alone, equal_nan=True)
    # float32 frames hold the same values as their float64 copies: the same normals
    if dtype is np.float32:
        wide = _kernels.ball_normals_at(pts.astype(np.float64), (H, W), label, index, **kwargs)
        assert np.array_equal(together, wide, equal_nan=True)


@pytest.mark.shared_data
@pytest.mark.parametrize("blocks", [(1, None), (2, 0.003)])
def test_four_centres_at_once_on_a_real_frame(shared_data, blocks, one_centre_at_a_time):
    """The same on a real Kinect frame (mOSD learn33), its pixels in runs broken at random as
    well as whole, every pixel its own and the default blocks."""
    from occlusion_cli import _kernels
    from occlusion_cli.features.grid_normals import estimate_intrinsics
    from occlusion_cli.io.pcd import read_pcd

    cloud = read_pcd(shared_data("mosd/learn33.pcd"))
    z = cloud.points[:, 2]
    finite = np.isfinite(z) & (z > 0.3) & (z < 2.0)
    label = np.where(finite, 0, -1).astype(np.int32)
    rng = np.random.default_rng(0)
    index = np.flatnonzero(finite)
    index = np.unique(np.r_[index[rng.random(len(index)) < 0.3], index[:40_000]])
    cam = estimate_intrinsics(cloud.points, cloud.shape)
    step, share = blocks
    kwargs = dict(fx=cam.fx, fy=cam.fy, radius_m=0.03, min_count=3, max_half_px=64, sample_half_px=8,
                  viewpoint=np.zeros(3), centre_step_px=step, share_within_m=share)
    together = _kernels.ball_normals_at(cloud.points, cloud.shape, label, index, **kwargs)
    alone = one_centre_at_a_time(cloud.points, cloud.shape, label, index, **kwargs)
    assert np.isfinite(together[:, 0]).sum() > 0.9 * len(index)
    assert np.array_equal(together, alone, equal_nan=True)

"""Covariance descriptors: hand-computed values, degenerate segments, and agreement with CORE."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyriemann.geometry.distance import distance_logeuclid

from occlusion_cli.cloud import PointCloud
from occlusion_cli.errors import ConfigError, MissingFieldError, SegmentTooSmallError
from occlusion_cli.features.covariance import (
    DescriptorConfig,
    covariance_of_features,
    describe,
    feature_matrix,
    parse_features,
    segment_covariances,
)
from occlusion_cli.features.normals import NormalParams, cloud_normals
from occlusion_cli.features.spd import log_euclidean_vectors

ALL = DescriptorConfig()


def random_segment(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pts = rng.normal([0.1, -0.2, 1.0], 0.05, size=(n, 3))
    cols = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, cols, nrm


def floor_diag(config: DescriptorConfig, position_scale: float = 1.0) -> np.ndarray:
    q = []
    for name in config.features:
        if name in "xyz":
            q.append(config.position_resolution_m / position_scale)
        elif name in "rgb":
            q.append(config.colour_resolution / (255.0 if config.normalisation == "core" else 1.0))
        else:
            q.append(config.normal_resolution)
    return np.diag(np.asarray(q) ** 2 / 12.0)


@pytest.mark.parametrize("regulariser", ["additive", "clip"])
def test_raw_covariance_is_numpy_cov_with_the_resolution_floor(regulariser):
    """additive: numpy's covariance plus the floor; clip: a segment that varies more than the
    floor in every direction keeps numpy's covariance exactly."""
    cfg = DescriptorConfig(regulariser=regulariser)
    pts, cols, nrm = random_segment(200, 0)
    feats = feature_matrix(pts, cols, nrm, cfg)
    expected = np.cov(np.c_[pts, cols.astype(float), nrm], rowvar=False)
    if regulariser == "additive":
        expected = expected + floor_diag(cfg)
    assert np.allclose(covariance_of_features(feats, cfg), expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("regulariser", ["additive", "clip"])
def test_core_normalisation_divides_positions_by_largest_raw_coordinate_and_colour_by_255(regulariser):
    cfg = DescriptorConfig(normalisation="core", regulariser=regulariser)
    pts, cols, nrm = random_segment(200, 1)
    scale = np.abs(pts).max()
    expected = np.cov(np.c_[pts / scale, cols / 255.0, nrm], rowvar=False)
    if regulariser == "additive":
        expected = expected + floor_diag(cfg, scale)
    got = covariance_of_features(feature_matrix(pts, cols, nrm, cfg), cfg)
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("regulariser", ["additive", "clip"])
def test_one_repeated_point_gives_exactly_the_floor(regulariser):
    cfg = DescriptorConfig(regulariser=regulariser)
    pts = np.tile([[0.3, 0.1, 0.9]], (5, 1))
    cols = np.tile([[10, 20, 30]], (5, 1)).astype(np.uint8)
    nrm = np.tile([[0.0, 0.0, -1.0]], (5, 1))
    cov = covariance_of_features(feature_matrix(pts, cols, nrm, cfg), cfg)
    assert np.allclose(cov, floor_diag(cfg), rtol=1e-12, atol=0)
    # hand value: log of a 1 mm floor is log(1e-6 / 12)
    assert log_euclidean_vectors(cov[None])[0, 0] == pytest.approx(np.log(1e-6 / 12))


def test_nan_rows_are_dropped_and_too_small_segments_raise():
    pts, cols, nrm = random_segment(50, 2)
    nrm[:10] = np.nan
    pts[10:12] = np.nan
    feats = feature_matrix(pts, cols, nrm, ALL)
    clean = feature_matrix(pts[12:], cols[12:], nrm[12:], ALL)
    assert np.allclose(covariance_of_features(feats, ALL), covariance_of_features(clean, ALL))
    with pytest.raises(SegmentTooSmallError, match="segment 7: 2 valid points \\(of 6\\)"):
        covariance_of_features(feats[8:14], ALL, segment="segment 7")


@st.composite
def degenerate_segments(draw):
    """Collinear, single-colour, 3-point, duplicated, planar-with-constant-normal segments."""
    kind = draw(st.sampled_from(["collinear", "one colour", "three points", "duplicated", "plane"]))
    n = 3 if kind == "three points" else draw(st.integers(3, 40))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    pts, cols, nrm = random_segment(n, seed)
    if kind == "collinear":
        t = rng.uniform(-1, 1, size=(n, 1))
        pts = np.array([0.2, 0.0, 1.0]) + t * rng.normal(size=3)
    elif kind == "one colour":
        cols[:] = cols[0]
    elif kind == "duplicated":
        pts[:] = pts[0]
        cols[:] = cols[0]
        nrm[:] = nrm[0]
    elif kind == "plane":
        pts[:, 2] = 1.0
        nrm[:] = [0.0, 0.0, -1.0]
    scale = draw(st.sampled_from([1e-3, 1.0, 50.0]))  # tiny, normal and far-away coordinates
    return pts * scale, cols, nrm


@settings(max_examples=60, deadline=None)
@given(segment=degenerate_segments(), normalisation=st.sampled_from(["raw", "core"]),
       features=st.sampled_from(["xyz,rgb,normals", "xyz,normals", "xyz", "rgb", "normals"]),
       regulariser=st.sampled_from(["additive", "clip"]))
def test_degenerate_segments_give_finite_spd_descriptors(segment, normalisation, features, regulariser):
    pts, cols, nrm = segment
    cfg = DescriptorConfig(features=features, normalisation=normalisation, regulariser=regulariser)
    cov = covariance_of_features(feature_matrix(pts, cols, nrm, cfg), cfg)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # never below the floor: C_reg - D is positive semi-definite (to rounding)
    floor = floor_diag(cfg, np.abs(pts).max() if normalisation == "core" else 1.0)
    gap = np.linalg.eigvalsh(cov - floor)
    assert gap.min() >= -1e-9 * max(1.0, np.abs(cov).max())
    vec = log_euclidean_vectors(cov[None])
    assert vec.shape == (1, cfg.vector_length)
    assert np.all(np.isfinite(vec))


def test_segment_covariances_groups_labels_and_computes_normals_once():
    rng = np.random.default_rng(3)
    g = np.mgrid[0:20, 0:20].reshape(2, -1).T * 0.004
    a = np.c_[g, np.full(400, 1.0)]
    b = np.c_[g + 0.5, 1.2 + 0.3 * g[:, 0]]
    pts = np.vstack([a, b, [[np.nan] * 3]])
    cols = rng.integers(0, 256, size=(len(pts), 3)).astype(np.uint8)
    labels = np.r_[np.full(400, 4), np.full(400, 9), -1]
    cloud = PointCloud(pts, colors=cols)
    cfg = DescriptorConfig(normals=NormalParams(radius_m=0.015))
    ids, covs = segment_covariances(cloud, labels, cfg)
    assert ids.tolist() == [4, 9]
    # a flat segment has (almost) constant normals: their variance is at the floor
    assert covs[0][6:, 6:].max() < 1e-6
    ids2, vecs = describe(cloud, labels, cfg)
    assert np.allclose(vecs, log_euclidean_vectors(covs))
    # identity against pyRiemann on these real-geometry segments
    assert np.linalg.norm(vecs[0] - vecs[1]) == pytest.approx(distance_logeuclid(covs[0], covs[1]), rel=1e-9)
    # too small segments: raise, or skip when asked
    labels[:398] = -1
    with pytest.raises(SegmentTooSmallError, match="segment 4"):
        segment_covariances(cloud, labels, DescriptorConfig(features="xyz,rgb", min_points=3))
    ids3, _ = segment_covariances(cloud, labels, DescriptorConfig(features="xyz,rgb", min_points=3), skip_small=True)
    assert ids3.tolist() == [9]


def test_config_validation_and_round_trip():
    assert parse_features("normals, xyz") == ("x", "y", "z", "nx", "ny", "nz")
    with pytest.raises(ConfigError, match="unknown descriptor feature"):
        parse_features("xyz,depth")
    with pytest.raises(ConfigError):
        DescriptorConfig(normalisation="zscore")
    cfg = DescriptorConfig(features="xyz,normals", normalisation="core", normals=NormalParams(method="knn", k=12))
    assert DescriptorConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.vector_length == 21
    with pytest.raises(MissingFieldError, match="colour"):
        segment_covariances(PointCloud(np.zeros((5, 3))), np.zeros(5, int), DescriptorConfig())


@pytest.mark.shared_data
def test_core_milk_descriptors_agree_with_the_authors_engine(shared_data, shared_reference):
    """CORE's settings: normals radius 0.03 m over the range-filtered (0 < z < 1.5),
    plane-removed (0.015 m), NaN-free cloud, oriented to the origin; CORE's normalisation."""
    from occlusion_cli.io.pcd import read_pcd
    from occlusion_cli.segment.filters import fit_plane_ransac, range_mask

    cloud = read_pcd(shared_data("pcl/milk_cartoon_all_small_clorox.pcd"))
    in_range = range_mask(cloud.points, 0.0, 1.5) & (cloud.points[:, 2] > 0)
    kept = np.flatnonzero(in_range)
    plane = fit_plane_ransac(cloud.points[kept], 0.015)
    support = np.zeros(len(cloud), bool)
    support[kept[~plane.inliers]] = True
    labels = np.full(len(cloud), -1)
    theirs = []
    for k in range(3):
        pixels = np.loadtxt(shared_reference(f"core_milk/milk_default_c{k}.pixels.txt"), dtype=np.int64)
        labels[pixels] = k
        theirs.append(np.loadtxt(shared_reference(f"core_milk/milk_default_c{k}.cov17")))
    theirs = np.asarray(theirs)
    cfg = DescriptorConfig(normalisation="core", normals=NormalParams(method="radius", radius_m=0.03))
    normals = cloud_normals(cloud, cfg.normals, support)  # once, shared by both checks below
    ids, ours = describe(cloud, labels, cfg, normals=normals)
    assert ids.tolist() == [0, 1, 2]
    ours_vs_core = np.linalg.norm(ours - theirs, axis=1)
    between = [np.linalg.norm(theirs[i] - theirs[j]) for i, j in [(0, 1), (0, 2), (1, 2)]]
    print(f"\nlog-Euclidean distance ours vs CORE per cluster: {np.round(ours_vs_core, 4).tolist()}")
    print(f"between CORE's objects: {np.round(between, 4).tolist()}; 5 % of smallest: {0.05 * min(between):.4f}")
    assert np.all(ours_vs_core < 0.05 * min(between))
    # without the resolution floor the computation is CORE's exactly (up to float rounding)
    no_floor = DescriptorConfig(normalisation="core", normals=cfg.normals, position_resolution_m=1e-9,
                                normal_resolution=1e-9, colour_resolution=1e-9)
    _, bare = describe(cloud, labels, no_floor, normals=normals)
    bare_vs_core = np.linalg.norm(bare - theirs, axis=1)
    print(f"without the resolution floor: {bare_vs_core.tolist()}")
    assert np.all(bare_vs_core < 1e-4)
    # the raw log(C) matrices agree too, and the distance identity holds on real segments
    logc0 = np.loadtxt(shared_reference("core_milk/milk_default_c0.logC.txt"))
    from occlusion_cli.features.spd import unvectorize

    assert np.linalg.norm(unvectorize(ours[0]) - logc0) == pytest.approx(ours_vs_core[0], rel=1e-6)


def nearly_equal_red_and_green(n: int = 5000, seed: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A constructed segment like the real mug of issue 13: green is red plus or minus one
    8-bit step on 56 % of the points, so the two channels correlate at about 0.9997 and the
    smallest covariance eigenvalue (core units) is about 4.3e-6, three times the colour floor
    (1/255)^2 / 12 = 1.3e-6."""
    rng = np.random.default_rng(seed)
    pts = rng.normal([0.05, -0.1, 0.8], [0.03, 0.05, 0.02], size=(n, 3))
    red = np.clip(rng.normal(150, 30, n), 2, 253).round()
    step = rng.choice([-1.0, 0.0, 1.0], p=[0.28, 0.44, 0.28], size=n)
    blue = np.clip(rng.normal(90, 20, n), 0, 255).round()
    cols = np.c_[red, red + step, blue].astype(np.uint8)
    nrm = rng.normal([0.0, 0.0, -1.0], 0.2, size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, cols, nrm


def test_clip_regulariser_leaves_two_almost_identical_colour_channels_as_the_authors_engine():
    """The `core` descriptor of a segment whose red and green channels nearly coincide: with
    the clip regulariser it is the unregularised log(C) (what CORE computes), computed here
    independently with scipy; the additive floor moves it by a large fraction of a unit."""
    from scipy.linalg import logm

    pts, cols, nrm = nearly_equal_red_and_green()
    scale = np.abs(pts).max()
    bare = np.cov(np.c_[pts / scale, cols / 255.0, nrm], rowvar=False)  # SPD: nothing is exactly equal
    assert np.corrcoef(cols[:, 0], cols[:, 1])[0, 1] > 0.999
    smallest = np.linalg.eigvalsh(bare)[0]
    colour_floor = (1 / 255) ** 2 / 12
    assert 2 * colour_floor < smallest < 5 * colour_floor  # low variance, but above the floor
    reference = logm(bare).real
    rows, cols_i = np.triu_indices(9)
    reference_vec = reference[rows, cols_i] * np.where(rows == cols_i, 1.0, np.sqrt(2.0))

    def descriptor(regulariser: str) -> np.ndarray:
        cfg = DescriptorConfig(normalisation="core", regulariser=regulariser)
        cov = covariance_of_features(feature_matrix(pts, cols, nrm, cfg), cfg)
        return log_euclidean_vectors(cov[None])[0]

    clipped = np.linalg.norm(descriptor("clip") - reference_vec)
    added = np.linalg.norm(descriptor("additive") - reference_vec)
    print(f"\nsmallest eigenvalue {smallest:.3g}; distance to the unregularised descriptor: "
          f"clip {clipped:.2g}, additive {added:.3g}")
    assert clipped < 1e-6
    assert added > 0.1  # the first version's floor dominates this eigenvalue


def test_clip_only_raises_directions_below_the_floor():
    """A segment with exactly equal red and green channels: along (r - g) the variance is 0,
    so clip raises that direction to the colour floor and nothing else (the other
    eigenvalues of the floor-whitened matrix stay as they were)."""
    pts, cols, nrm = nearly_equal_red_and_green()
    cols[:, 1] = cols[:, 0]
    cfg = DescriptorConfig(regulariser="clip")
    cov = covariance_of_features(feature_matrix(pts, cols, nrm, cfg), cfg)
    raw = np.cov(np.c_[pts, cols.astype(float), nrm], rowvar=False)
    d = np.sqrt(np.diag(floor_diag(cfg)))
    before = np.linalg.eigvalsh(raw / np.outer(d, d))
    after = np.linalg.eigvalsh(cov / np.outer(d, d))
    assert before[0] == pytest.approx(0.0, abs=1e-6)
    assert after[0] == pytest.approx(1.0, rel=1e-9)
    assert np.allclose(after[1:], before[1:], rtol=1e-9)
    # the raised direction is (r - g) / sqrt(2)
    w, v = np.linalg.eigh(cov / np.outer(d, d))
    direction = np.zeros(9)
    direction[3], direction[4] = 1 / np.sqrt(2), -1 / np.sqrt(2)
    assert abs(v[:, 0] @ direction) == pytest.approx(1.0, abs=1e-6)


def test_blocks_concatenate_the_descriptors_of_their_features():
    rng = np.random.default_rng(11)
    g = np.mgrid[0:30, 0:30].reshape(2, -1).T * 0.004
    bumps = 0.02 * np.sin(g[:, :1] * 40)
    pts = np.r_[np.c_[g, 1.0 + bumps[:, 0]], np.c_[g + 0.4, 1.1 + 0.5 * g[:, 0] ** 2]]
    cloud = PointCloud(pts, colors=rng.integers(0, 256, (len(pts), 3)).astype(np.uint8))
    labels = np.r_[np.zeros(900, int), np.ones(900, int)]
    params = NormalParams(radius_m=0.015)
    normals = cloud_normals(cloud, params)
    two = DescriptorConfig(features="normals+xyz,normals", normals=params)
    assert two.blocks == (("nx", "ny", "nz"), ("x", "y", "z", "nx", "ny", "nz"))
    assert two.features == ("x", "y", "z", "nx", "ny", "nz")
    assert two.vector_length == 6 + 21 and two.feature_spec == "normals+xyz,normals"
    ids, vecs = describe(cloud, labels, two, normals=normals)
    _, first = describe(cloud, labels, DescriptorConfig(features="normals", normals=params), normals=normals)
    _, second = describe(cloud, labels, DescriptorConfig(features="xyz,normals", normals=params), normals=normals)
    assert ids.tolist() == [0, 1]
    assert np.allclose(vecs, np.c_[first, second], rtol=0, atol=1e-12)
    assert DescriptorConfig.from_dict(two.to_dict()) == two
    # one block is the plain descriptor
    assert DescriptorConfig(features="xyz,normals", blocks=(("x", "y", "z", "nx", "ny", "nz"),)) == \
        DescriptorConfig(features="xyz,normals")
    with pytest.raises(ConfigError, match="twice"):
        DescriptorConfig(features="normals+normals")


def test_settings_missing_from_an_old_dict_take_their_legacy_values():
    """A model file written before the regulariser and blocks existed was computed with the
    additive floor and one block; its dict must describe exactly that."""
    old = DescriptorConfig(regulariser="additive").to_dict()
    del old["regulariser"], old["blocks"]
    config = DescriptorConfig.from_dict(old)
    assert config.regulariser == "additive" and config.blocks is None
    assert DescriptorConfig().regulariser == "clip"  # what new descriptors use


def test_describing_to_classify_skips_only_the_pass_nothing_reads():
    """describe(skip_small=True) with normals computes only the moments with normals; its
    vectors must equal those from the full moments, and the skipped pass must say so (counts
    -1), not look like an empty one. Without normals the pass is the one used."""
    from occlusion_cli.features.covariance import descriptors_from_moments, segment_moments

    parts = [random_segment(n, seed) for n, seed in ((400, 1), (250, 2), (30, 3))]
    pts = np.concatenate([p for p, _, _ in parts])
    cols = np.concatenate([c for _, c, _ in parts])
    nrm = np.concatenate([n for _, _, n in parts])
    nrm[::7] = np.nan  # some points without a normal: the two passes count differently
    labels = np.repeat([0, 1, 2], [400, 250, 30])
    cloud = PointCloud(pts, colors=cols)
    config = DescriptorConfig(features="normals+xyz,normals", min_points=30)
    ids, vectors = describe(cloud, labels, config, normals=nrm, skip_small=True)
    full = segment_moments(cloud, labels, config.normals, normals=nrm)
    ref_ids, ref = descriptors_from_moments(full, config, skip_small=True)
    assert np.array_equal(ids, ref_ids) and np.array_equal(vectors, ref)
    assert list(ids) == [0, 1]  # segment 2 has 30 points but only 25 with normals
    lean = segment_moments(cloud, labels, config.normals, normals=nrm, without_normals=False)
    assert np.all(lean.counts[:, 0] == -1) and np.isnan(lean.covs[:, 0]).all()
    assert np.array_equal(lean.counts[:, 1], full.counts[:, 1])
    # a descriptor without normals still gets its pass
    geo = DescriptorConfig(features="xyz,rgb")
    assert np.array_equal(describe(cloud, labels, geo, skip_small=True)[1],
                          descriptors_from_moments(segment_moments(cloud, labels, None), geo)[1])

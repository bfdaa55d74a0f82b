"""The compiled crease kernels (occlusion_cli/_kernels/crease.c) against the numpy
implementation the method was developed and cross-validated with (segment/crease.py,
``compiled=False``): the same regions, the same border pairs, bit-identical border medians and
the same segments, on real Kinect frames (mOSD, PCL), on simulated clutter runs, and on
ray-cast scenes with every parameter and corner the kernels branch on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occlusion_cli import _kernels
from occlusion_cli.cloud import PointCloud
from occlusion_cli.features.grid_normals import estimate_intrinsics
from occlusion_cli.io.pcd import read_pcd
from occlusion_cli.segment import SegmentParams, segment_cloud
from occlusion_cli.segment.crease import crease_regions, merge_regions

from .test_crease import render

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="compiled kernels not built")


def _inputs(cloud: PointCloud, **params):
    """What the crease method receives from the pipeline: the frame's points (float64), the
    kept pixels (in range, support plane removed) and the focal length."""
    seg = segment_cloud(cloud, SegmentParams(method="euclidean-grid", **params))
    points = np.asarray(cloud.points, dtype=np.float64)
    intrinsics = estimate_intrinsics(points, cloud.shape)
    assert intrinsics is not None
    return points, seg.kept, cloud.shape, 0.5 * (intrinsics.fx + intrinsics.fy)


def _assert_identical(points, kept, shape, f_px, chord=0.01, seed=2.0, merges=(2.0,), min_size=100):
    ref = crease_regions(points, kept, shape, f_px, chord, seed, min_size, compiled=False)
    out = crease_regions(points, kept, shape, f_px, chord, seed, min_size, compiled=True)
    np.testing.assert_array_equal(out[0], ref[0])  # regions, numbered alike
    np.testing.assert_array_equal(out[1], ref[1])  # adjacent pairs
    assert out[2].dtype == ref[2].dtype == np.float32
    np.testing.assert_array_equal(out[2], ref[2])  # border medians, bit for bit (inf for steps)
    for merge in merges:
        np.testing.assert_array_equal(merge_regions(*out, merge, compiled=True),
                                      merge_regions(*ref, merge, compiled=False))
    return ref


MOSD_SCENES = [0, 5, 12, 17, 21, 26, 30, 33, 38, 44]  # every category: boxes, stacked, occluded, cylindric


@pytest.mark.slow
@pytest.mark.parametrize("scene", MOSD_SCENES)
def test_compiled_crease_equals_numpy_on_mosd_scenes(shared_data, scene):
    cloud = read_pcd(shared_data(f"mosd/learn{scene}.pcd"))
    points, kept, shape, f_px = _inputs(cloud, min_range_m=0.0)
    label, pairs, _ = _assert_identical(points, kept, shape, f_px, merges=(1.0, 2.0, 3.0))
    assert label.max() >= 1 and len(pairs) >= 1  # a real scene: several regions, some borders


@pytest.mark.slow
@pytest.mark.parametrize("name", ["milk_cartoon_all_small_clorox.pcd", "office1.pcd",
                                  "frame_20121214T142255.814212.pcd"])
def test_compiled_crease_equals_numpy_on_pcl_frames(shared_data, name):
    cloud = read_pcd(shared_data(f"pcl/{name}"))
    _assert_identical(*_inputs(cloud, min_range_m=0.0, max_range_m=3.5))


@pytest.mark.shared_data
@pytest.mark.parametrize("name", ["mosd/learn33.pcd", "pcl/milk_cartoon_all_small_clorox.pcd"])
def test_compiled_crease_reads_a_float32_frame_as_its_float64_copy(shared_data, name):
    """The pipeline hands the kernel the frame as stored (float32 from a PCD file): its depths
    convert to double exactly, so regions, pairs and medians are those of the float64 copy."""
    cloud = read_pcd(shared_data(name))
    assert cloud.points.dtype == np.float32
    points, kept, shape, f_px = _inputs(cloud, min_range_m=0.0, max_range_m=3.5)
    as64 = crease_regions(points, kept, shape, f_px, 0.01, 2.0, 100, compiled=True)
    as32 = crease_regions(cloud.points, kept, shape, f_px, 0.01, 2.0, 100, compiled=True)
    assert as64[0].max() >= 1
    for a, b in zip(as32, as64, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_compiled_crease_equals_numpy_on_simulated_clutter(tmp_path):
    from occlusion_cli.sim.recipe import load_recipe, make_dataset

    recipe = load_recipe(Path(__file__).resolve().parents[2] / "datasets" / "clutter_high.toml")
    frames = []
    for seed, overrides in ((3, None), (7, {"width": 640, "height": 480})):  # development seeds
        out = tmp_path / f"run{seed}"
        make_dataset(recipe, seed, out, steps=2, sensor_overrides=overrides)
        frames += sorted(out.glob("frame_*.pcd"))
    assert len(frames) == 4
    for path in frames:
        cloud = read_pcd(path)
        _assert_identical(*_inputs(cloud, min_range_m=0.0), merges=(1.0, 2.0))


@pytest.mark.parametrize(
    "chord, seed, min_size",
    [(0.01, 2.0, 50), (0.004, 1.0, 1), (0.03, 3.5, 200), (0.002, 0.5, 1)],
)
def test_compiled_crease_equals_numpy_on_ray_cast_scenes(chord, seed, min_size):
    """Touching boxes and cylinders, a box on a box, from several viewpoints and noise draws;
    other chords (windows of 1 to 15 pixels, the chord clipped to its limits) and thresholds."""
    scenes = [
        [("box", (-0.12, -0.05, 0.0), (0.0, 0.05, 0.12)), ("box", (0.0, -0.05, 0.0), (0.1, 0.05, 0.08)),
         ("cylinder", (0.2, 0.0), 0.04, 0.15)],
        [("box", (-0.1, -0.1, 0.0), (0.1, 0.1, 0.1)), ("box", (-0.05, -0.05, 0.1), (0.05, 0.05, 0.2))],
    ]
    for i, solids in enumerate(scenes):
        for eye in ((0.0, -0.75, 0.65), (0.4, -1.4, 0.9)):
            cloud, _ = render(solids, eye=eye, noise_seed=i)
            points, kept, shape, f_px = _inputs(cloud, min_range_m=0.0, min_cluster_size=50)
            _assert_identical(points, kept, shape, f_px, chord, seed, (0.5, 2.0, 4.0), min_size)


def test_compiled_crease_corner_cases():
    """Nothing kept; only components below the minimum size; holes, zero and negative depths
    and float64 depths between two float32 values (the continuity test reads float64)."""
    cloud, _ = render([("box", (-0.1, -0.1, 0.0), (0.1, 0.1, 0.1))])
    points, kept, shape, f_px = _inputs(cloud, min_range_m=0.0, min_cluster_size=50)
    h, w = shape
    none = np.zeros(h * w, dtype=bool)
    label, pairs, medians = _assert_identical(points, none, shape, f_px)
    assert np.all(label == -1) and len(pairs) == 0 and len(medians) == 0
    # only specks of 1-3 pixels: all below a minimum size of 10
    specks = np.zeros((h, w), dtype=bool)
    specks[10:12, 10] = specks[40, 40:43] = specks[100, 100] = True
    specks &= np.isfinite(points[:, 2]).reshape(h, w)
    label, _, _ = _assert_identical(points, specks.reshape(-1), shape, f_px, min_size=10)
    assert np.all(label == -1)
    # holes inside the kept region, zero / negative depths where kept, sub-float32 depths
    rng = np.random.default_rng(5)
    damaged = points.copy()
    damaged[rng.integers(0, h * w, 800)] = np.nan
    zero = rng.integers(0, h * w, 40)
    damaged[zero, 2] = 0.0
    damaged[zero[:10], 2] = -0.5
    damaged[:, 2] += rng.uniform(-1e-9, 1e-9, h * w)
    kept_damaged = kept & ~np.isnan(damaged[:, 2])
    kept_damaged[zero] = True
    _assert_identical(damaged, kept_damaged, shape, f_px, min_size=1)
    _assert_identical(damaged, kept_damaged, shape, f_px, min_size=50)
    # the kernel works inside the kept pixels' bounding box: kept pixels on the image's first
    # and last rows and columns, a one-pixel-wide box, and specks far from the object (they
    # widen the box, then are left out by the minimum size)
    finite = np.isfinite(points[:, 2]).reshape(h, w)
    edges = kept.reshape(h, w).copy()
    edges[0, :] = edges[-1, :] = edges[:, 0] = edges[:, -1] = True
    _assert_identical(points, (edges & finite).reshape(-1), shape, f_px, min_size=1)
    _assert_identical(points, (edges & finite).reshape(-1), shape, f_px, min_size=50)
    column = np.zeros((h, w), dtype=bool)
    column[:, w // 2] = True
    _assert_identical(points, (column & finite).reshape(-1), shape, f_px, min_size=1)
    far = kept.reshape(h, w).copy()
    far[0, 0] = far[h - 1, w - 1] = far[2, w - 3] = True
    label, _, _ = _assert_identical(points, (far & finite).reshape(-1), shape, f_px, min_size=50)
    assert label.reshape(h, w)[0, 0] == -1


def test_compiled_crease_components_of_awkward_masks():
    """The kernel finds connected components on runs of pixels joined across rows: masks whose
    components join only late in raster order (combs joined at the bottom, a spiral), a
    checkerboard (no two pixels 4-connected) and random speckle give scipy's components,
    numbered alike, with and without the minimum size."""
    cloud, _ = render([("box", (-0.1, -0.1, 0.0), (0.1, 0.1, 0.1))])
    points, kept, shape, f_px = _inputs(cloud, min_range_m=0.0, min_cluster_size=50)
    h, w = shape
    finite = np.isfinite(points[:, 2]).reshape(h, w)
    rows, cols = np.nonzero(kept.reshape(h, w))
    r0, r1, c0, c1 = rows.min(), rows.max(), cols.min(), cols.max()
    comb = np.zeros((h, w), dtype=bool)
    comb[r0:r1, c0:c1:3] = True  # teeth one pixel wide, two apart
    comb[r1, c0:c1] = True  # joined only on the last row
    comb[r0, c0 + 1 : c1 : 6] = True  # and bridges on the first row between every other pair
    spiral = np.zeros((h, w), dtype=bool)
    top, bottom, left, right = r0, r1, c0, c1
    while bottom - top > 4 and right - left > 4:
        spiral[top, left:right] = spiral[top:bottom, right] = spiral[bottom, left + 2 : right + 1] = True
        spiral[top + 2 : bottom + 1, left] = True
        top, bottom, left, right = top + 2, bottom - 2, left + 2, right - 2
    checker = (np.add.outer(np.arange(h), np.arange(w)) % 2 == 0) & kept.reshape(h, w)
    speckle = np.random.default_rng(3).random((h, w)) < 0.55
    for mask in (comb, spiral, checker, speckle & kept.reshape(h, w), speckle):
        for min_size in (1, 4, 50):
            _assert_identical(points, (mask & finite).reshape(-1), shape, f_px, min_size=min_size)


def _scalar_and_vector(points, kept, shape, f_px, chord=0.01, seed=2.0, min_size=100):
    """The compiled regions with step 2 in four-lane vectors (the default where the CPU has
    AVX2) and in the scalar loop: bit for bit the same."""
    vector = crease_regions(points, kept, shape, f_px, chord, seed, min_size, compiled=True)
    was = _kernels.set_crease_vectors(False)
    try:
        scalar = crease_regions(points, kept, shape, f_px, chord, seed, min_size, compiled=True)
    finally:
        _kernels.set_crease_vectors(was)
    for a, b in zip(vector, scalar, strict=True):
        np.testing.assert_array_equal(a, b)
    return vector


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mosd/learn5.pcd", "mosd/learn38.pcd", "pcl/milk_cartoon_all_small_clorox.pcd",
                                  "pcl/office1.pcd"])
def test_crease_vector_copy_equals_the_scalar_loop_on_real_frames(shared_data, name):
    cloud = read_pcd(shared_data(name))
    points, kept, shape, f_px = _inputs(cloud, min_range_m=0.0)
    label, pairs, _ = _scalar_and_vector(points, kept, shape, f_px)
    assert label.max() >= 1 and len(pairs) >= 1


def test_crease_vector_copy_equals_the_scalar_loop_at_every_chord_and_edge():
    """Chords of 1 to 24 pixels (a window of one pixel, chords clipped to the limits), kept
    pixels on the image's borders (chord ends outside it: the vector copy's per-lane path) and
    holes (missing chord ends and own values in some lanes only)."""
    cloud, _ = render([("box", (-0.1, -0.1, 0.0), (0.1, 0.1, 0.1)), ("cylinder", (0.15, 0.0), 0.04, 0.15)])
    points, kept, shape, f_px = _inputs(cloud, min_range_m=0.0, min_cluster_size=50)
    h, w = shape
    finite = np.isfinite(points[:, 2]).reshape(h, w)
    edges = kept.reshape(h, w).copy()
    edges[:3, :] = edges[-3:, :] = edges[:, :3] = edges[:, -3:] = True
    damaged = points.copy()
    damaged[np.random.default_rng(9).integers(0, h * w, 1500)] = np.nan
    for chord in (0.001, 0.004, 0.01, 0.03, 0.2):
        _scalar_and_vector(points, kept, shape, f_px, chord=chord, min_size=1)
        _scalar_and_vector(points, (edges & finite).reshape(-1), shape, f_px, chord=chord, min_size=1)
        _scalar_and_vector(damaged, kept & np.isfinite(damaged[:, 2]), shape, f_px, chord=chord, min_size=1)


def test_segment_cloud_labels_do_not_depend_on_the_implementation(monkeypatch):
    """The whole pipeline (crease method, support plane) gives the same labels with the numpy
    implementation when the compiled one is not built."""
    cloud, _ = render([("box", (-0.12, -0.05, 0.0), (0.0, 0.05, 0.12)),
                       ("cylinder", (0.08, 0.0), 0.05, 0.15)])
    params = SegmentParams(method="crease", min_range_m=0.0, min_cluster_size=50)
    compiled = segment_cloud(cloud, params)
    monkeypatch.setattr(_kernels, "available", lambda: False)
    reference = segment_cloud(cloud, params)
    assert compiled.method == reference.method == "crease"
    assert compiled.labels.max() >= 1
    np.testing.assert_array_equal(compiled.labels, reference.labels)

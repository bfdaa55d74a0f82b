"""The compiled per-label statistics of a frame (``label_stats``: count, coordinate sums, minima
and maxima, what a segmentation's cluster table is made of) against a plain sequential loop."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli import _kernels

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="compiled kernels not built")


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_label_stats_are_the_sequential_sums_and_extremes(dtype):
    rng = np.random.default_rng(11)
    n, n_labels = 6000, 7
    points = rng.normal(0.0, 2.0, (n, 3)).astype(dtype)
    points[rng.random(n) < 0.05] = np.nan  # a NaN never wins a comparison, and poisons its sum
    points[:40, 0] = -0.0
    points[40:80, 0] = 0.0  # signed zeros: the first one seen stays the extreme
    labels = rng.integers(-1, n_labels - 1, n).astype(np.int32)  # label n_labels - 1 stays empty
    labels[:80] = 2
    labels[rng.random(n) < 0.02] = n_labels + 3  # outside 0..L-1: no label
    count, sums, lo, hi = _kernels.label_stats(points, labels, n_labels)
    want_count = np.zeros(n_labels, dtype=np.int64)
    want_sum = np.zeros((n_labels, 3))
    want_lo = np.full((n_labels, 3), np.inf)
    want_hi = np.full((n_labels, 3), -np.inf)
    for p, label in zip(points.astype(np.float64), labels, strict=True):
        if not 0 <= label < n_labels:
            continue
        want_count[label] += 1
        for a in range(3):
            want_sum[label, a] += p[a]
            if p[a] < want_lo[label, a]:
                want_lo[label, a] = p[a]
            if p[a] > want_hi[label, a]:
                want_hi[label, a] = p[a]
    np.testing.assert_array_equal(count, want_count)
    assert count[-1] == 0 and np.all(np.isinf(lo[-1]))
    np.testing.assert_array_equal(sums, want_sum)
    np.testing.assert_array_equal(lo, want_lo)
    np.testing.assert_array_equal(hi, want_hi)
    # the sign of a zero extreme is the first zero's, as the scalar test keeps it
    np.testing.assert_array_equal(np.signbit(lo), np.signbit(want_lo))
    np.testing.assert_array_equal(np.signbit(hi), np.signbit(want_hi))

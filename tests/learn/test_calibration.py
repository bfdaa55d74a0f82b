"""Calibration measures and intervals against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from occlusion_cli.learn.calibration import (
    accuracy_intervals,
    brier_score,
    calibration_report,
    log_loss,
    reliability_bins,
    wilson_interval,
    write_reliability_png,
)


def test_brier_and_log_loss_by_hand():
    p = np.array([[0.8, 0.2], [0.3, 0.7], [0.5, 0.5]])
    truth = np.array([0, 0, 1])
    # (0.2^2 + 0.2^2) + (0.7^2 + 0.7^2) + (0.5^2 + 0.5^2), over 3
    assert brier_score(p, truth) == pytest.approx((0.08 + 0.98 + 0.5) / 3)
    assert log_loss(p, truth) == pytest.approx(-(np.log(0.8) + np.log(0.3) + np.log(0.5)) / 3)
    # perfect, confident and right: 0; confident and wrong: 2
    assert brier_score(np.eye(2), np.array([0, 1])) == 0.0
    assert brier_score(np.eye(2), np.array([1, 0])) == 2.0


def test_reliability_bins_and_ece_by_hand():
    # two classes: confidences span [0.5, 1]; 5 bins of width 0.1
    p1 = np.array([0.55, 0.58, 0.95, 0.97, 0.99, 0.92])
    p = np.c_[p1, 1 - p1]
    truth = np.array([0, 1, 0, 0, 0, 1])  # bin 0.5-0.6: 1 of 2 right; bin 0.9-1.0: 3 of 4 right
    bins = reliability_bins(p, truth, n_bins=5)
    assert [(b["lo"], b["n"]) for b in bins] == [(0.5, 2), (pytest.approx(0.9), 4)]
    assert bins[0]["accuracy"] == 0.5 and bins[0]["mean_confidence"] == pytest.approx(0.565)
    assert bins[1]["accuracy"] == 0.75 and bins[1]["mean_confidence"] == pytest.approx(0.9575)
    report = calibration_report(p, np.array(["a", "b"])[truth], ["a", "b"], n_bins=5)
    assert report["ece"] == pytest.approx((2 * 0.065 + 4 * 0.2075) / 6)
    assert report["brier_uniform"] == pytest.approx(0.5)


def test_wilson_interval_by_hand():
    # 76 of 76 right: lower bound n / (n + z^2)
    lo, hi = wilson_interval(76, 76)
    assert lo == pytest.approx(76 / (76 + 1.959963984540054**2)) and hi == 1.0
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))


def test_bootstrap_resamples_whole_units():
    """Two units, one all right, one all wrong: every resample's accuracy is the share of the
    right unit's segments, so the interval lies within the values those can take."""
    y = np.array(["a"] * 3 + ["b"] * 1)
    pred = np.array(["a"] * 3 + ["a"] * 1)
    units = np.array(["u"] * 3 + ["v"])
    out = accuracy_intervals(y, pred, units, n_boot=500)
    assert out["accuracy"] == 0.75 and out["n_units"] == 2
    lo, hi = out["accuracy_bootstrap_95"]
    assert lo == 0.0 and hi == 1.0  # {uu: 1, uv: 0.75, vv: 0}
    assert out["balanced_accuracy"] == 0.5


def test_reliability_png(tmp_path):
    p1 = np.linspace(0.5, 1.0, 40)
    report = calibration_report(np.c_[p1, 1 - p1], np.array(["a"] * 30 + ["b"] * 10), ["a", "b"])
    write_reliability_png(report, tmp_path / "r.png")
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

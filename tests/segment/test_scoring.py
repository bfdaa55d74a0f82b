"""Scoring against ground truth: a hand-computed example, label sets, and the real mOSD scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlusion_cli.errors import ConfigError
from occlusion_cli.segment import SegmentParams, segment_cloud
from occlusion_cli.segment.scoring import combine_reports, parse_label_set, score_segmentation

# 20 points: 0-3 invalid (truth 0), 4-7 table (1), A = 8-11 (20), B = 12-15 (30),
# C = 16-17 (40) and D = 18-19 (41, a second disjoint part of object 4).
TRUTH = np.array([0] * 4 + [1] * 4 + [20] * 4 + [30] * 4 + [40] * 2 + [41] * 2)
# cluster 0 = A + one table point; 1 = three of B; 2 = the last of B; 3 = C and D together.
LABELS = np.array([-1] * 4 + [0, -1, -1, -1] + [0] * 4 + [1, 1, 1, 2] + [3] * 4)


def test_hand_computed_scores():
    r = score_segmentation(LABELS, TRUTH, background=range(10))
    best = {s.truth: (s.best_iou, s.best_cluster) for s in r.segments}
    assert best == {20: (0.8, 0), 30: (0.75, 1), 40: (0.5, 3), 41: (0.5, 3)}
    assert r.n_segments == 4 and r.n_clusters == 4
    assert r.recall(0.5) == 1.0 and r.recall(0.8) == 0.25
    assert r.precision(0.5) == 0.75 and r.precision(0.8) == 0.25
    assert r.f1(0.5) == pytest.approx(2 * 0.75 / 1.75)
    assert r.merges == 1  # cluster 3 holds all of C and all of D
    assert r.splits == 1  # clusters 1 and 2 both lie inside B


def test_merge_parts_scores_per_object():
    r = score_segmentation(LABELS, TRUTH, background=range(10), merge_parts=True)
    best = {s.truth: s.best_iou for s in r.segments}
    assert best == {2: 0.8, 3: 0.75, 4: 1.0}
    assert r.merges == 0 and r.recall(0.8) == pytest.approx(2 / 3)


def test_combine_is_a_micro_average():
    a = score_segmentation(LABELS, TRUTH, background=range(10))
    b = score_segmentation(np.full(20, -1), TRUTH, background=range(10))  # finds nothing
    both = combine_reports([a, b])
    assert both.n_segments == 8 and both.recall(0.5) == 0.5
    assert both.precision(0.5) == 0.75 and both.merges == 1
    assert math.isnan(b.precision(0.5))  # no clusters: precision undefined


def test_points_without_coordinates_belong_to_no_truth_segment():
    # Ground truth that labels the 4 invalid points as a fifth object (50) would hold a
    # segment no segmentation can find; with valid= it is no segment at all.
    truth = TRUTH.copy()
    truth[:4] = 50
    valid = np.ones(20, dtype=bool)
    valid[:4] = False
    blind = score_segmentation(LABELS, truth, background=range(10))
    assert blind.n_segments == 5 and blind.recall(0.5) == 0.8
    r = score_segmentation(LABELS, truth, background=range(10), valid=valid)
    assert r.n_segments == 4 and r.recall(0.5) == 1.0
    assert {s.truth for s in r.segments} == {20, 30, 40, 41}
    # a cluster label on an invalid point does not count either
    labels = LABELS.copy()
    labels[:4] = 0
    assert score_segmentation(labels, truth, background=range(10), valid=valid).segments == (
        r.segments
    )
    with pytest.raises(ValueError, match="valid"):
        score_segmentation(LABELS, truth, valid=valid[:5])


def test_parse_label_set():
    assert parse_label_set("0-9") == frozenset(range(10))
    assert parse_label_set("0, 3-4,7") == frozenset({0, 3, 4, 7})
    with pytest.raises(ConfigError):
        parse_label_set("0-x")
    with pytest.raises(ConfigError):
        parse_label_set("9-3")


MOSD_SCENES = [0, 5, 10, 17, 20, 23, 25, 28, 31, 33, 38, 40, 44]
# Documented settings for mOSD (docs/segmentation.md): the scenes are 0.6-1.3 m away, so no
# 0.8 m near limit, and 1 cm tolerance (2 cm merges more touching objects); the paper's
# Euclidean clustering after CORE's dominant plane, and the default (crease, support plane).
MOSD_PARAMS = SegmentParams(min_range_m=0.0, tolerance_m=0.01, method="euclidean", plane_selection="dominant")
MOSD_DEFAULT = SegmentParams(min_range_m=0.0)


@pytest.mark.slow
def test_mosd_scores(shared_data):
    from occlusion_cli.io.pcd import read_pcd

    reports, default = {}, {}
    for k in MOSD_SCENES:
        cloud = read_pcd(shared_data(f"mosd/learn{k}.pcd"))
        truth = cloud.field("label")
        seg = segment_cloud(cloud, MOSD_PARAMS)
        reports[k] = score_segmentation(seg.labels, truth, background=range(10))
        seg = segment_cloud(cloud, MOSD_DEFAULT)
        assert seg.method == "crease" and seg.plane_rule == "support"
        default[k] = score_segmentation(seg.labels, truth, background=range(10), valid=cloud.finite_mask())
    print("\nscene  segments clusters R@0.5 P@0.5 R@0.8 merges splits")
    for k, r in reports.items():
        print(
            f"learn{k:<3} {r.n_segments:6d} {r.n_clusters:8d} {r.recall(0.5):5.2f} "
            f"{r.precision(0.5):5.2f} {r.recall(0.8):5.2f} {r.merges:6d} {r.splits:6d}"
        )
    overall = combine_reports(list(reports.values()))
    print(f"overall recall@0.5 {overall.recall(0.5):.3f} F1@0.5 {overall.f1(0.5):.3f}")
    mine = combine_reports(list(default.values()))
    print(f"default (crease): recall@0.5 {mine.recall(0.5):.3f} F1@0.5 {mine.f1(0.5):.3f}")
    for k in (0, 5, 10):  # box scenes: every object found
        assert reports[k].recall(0.5) == 1.0, k
    # Regression guard a little below the measured 0.756 (FINDINGS: ~0.80 on all 45 scenes,
    # whose mix has fewer of the hard stacked / occluded scenes than these 13).
    assert overall.recall(0.5) >= 0.72
    assert overall.precision(0.5) >= 0.9
    # The default separates the touching objects: better F1 than Euclidean clustering in each
    # category of these scenes, no merge of stacked boxes (docs/segmentation.md has all 45).
    categories = {"boxes": (0, 5, 10), "stacked": (17, 20, 23), "occluded": (25, 28, 31), "cylindric": (33, 38, 40, 44)}
    for name, scenes in categories.items():
        mine = combine_reports([default[k] for k in scenes])
        theirs = combine_reports([reports[k] for k in scenes])
        assert mine.f1(0.5) >= theirs.f1(0.5), name
        assert mine.f1(0.5) > theirs.f1(0.5) or mine.f1(0.5) == 1.0, name
    assert combine_reports([default[k] for k in categories["stacked"]]).merges == 0
    assert combine_reports(list(default.values())).f1(0.5) >= 0.93

"""Fusion rules against hand-computed values, the per-view weight and the angle swept."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlusion_cli.errors import ConfigError
from occlusion_cli.track.fusion import angle_swept_deg, fuse, view_weight
from occlusion_cli.track.observe import Observation
from occlusion_cli.track.tracker import TrackView

CLASSES = ["can", "mug"]


def test_log_rule_and_vote_can_disagree_and_both_follow_the_weights():
    probs = np.array([[0.6, 0.4], [0.3, 0.7]])
    weights = np.array([1.0, 0.5])
    # log: can 1*ln .6 + .5*ln .3 = -1.1128; mug ln .4 + .5 ln .7 = -1.0946 -> mug
    log = fuse(probs, weights, CLASSES, "log")
    assert log.label == "mug"
    g = np.exp(np.array([math.log(0.6) + 0.5 * math.log(0.3), math.log(0.4) + 0.5 * math.log(0.7)]) / 1.5)
    assert log.confidence == pytest.approx(g[1] / g.sum())
    assert log.posterior.sum() == pytest.approx(1.0)
    # vote: can has weight 1, mug 0.5 -> can, with 2/3 of the votes
    vote = fuse(probs, weights, CLASSES, "vote")
    assert vote.label == "can" and vote.confidence == pytest.approx(2 / 3)
    assert (log.views, log.weight) == (2, 1.5)


def test_equal_weights_reduce_to_the_plain_rules():
    probs = np.array([[0.9, 0.1], [0.45, 0.55], [0.4, 0.6]])
    assert fuse(probs, np.ones(3), CLASSES, "log").label == "can"  # 0.9*0.45*0.4 > 0.1*0.55*0.6
    assert fuse(probs, np.ones(3), CLASSES, "vote").label == "mug"  # two views of three say mug


def test_a_vote_tie_goes_to_the_higher_mean_probability():
    probs = np.array([[0.9, 0.1], [0.4, 0.6]])
    assert fuse(probs, np.ones(2), CLASSES, "vote").label == "can"


def test_zero_weight_views_carry_no_evidence_and_none_left_gives_no_class():
    probs = np.array([[0.0, 1.0], [0.8, 0.2]])
    assert fuse(probs, np.array([0.0, 1.0]), CLASSES).label == "can"
    empty = fuse(probs, np.zeros(2), CLASSES)
    assert empty.label is None and empty.views == 0 and math.isnan(empty.confidence)
    with pytest.raises(ConfigError):
        fuse(probs, np.ones(2), CLASSES, "mean")
    with pytest.raises(ValueError):
        fuse(probs, np.array([1.0, -1.0]), CLASSES)


def test_a_zero_probability_counts_as_the_floor_so_enough_views_outvote_it():
    # one view gives the true class p = 0, clipped to 1e-6: it costs ln(1e-6) = -13.8 against the
    # other class; each view at (0.7, 0.3) gains ln(0.7 / 0.3) = 0.847, so 17 of them outvote it
    wrong = [[0.0, 1.0]]
    assert fuse(np.vstack([np.tile([0.7, 0.3], (17, 1)), wrong]), np.ones(18), CLASSES).label == "can"
    assert fuse(np.vstack([np.tile([0.7, 0.3], (16, 1)), wrong]), np.ones(17), CLASSES).label == "mug"


def _view(role: str, share: float = 1.0, completeness: float = 0.8, probs=(0.5, 0.5)) -> TrackView:
    obs = Observation(0, 0, 0, 10, np.zeros(3), np.zeros((1, 3)), np.zeros(1, np.int64), np.zeros(3),
                      probabilities=None if probs is None else np.array(probs), completeness=completeness)
    return TrackView(obs, role, share)


def test_view_weight_trusts_complete_views_and_ignores_merges():
    assert view_weight(_view("alone")) == pytest.approx(0.8)
    assert view_weight(_view("split", share=0.5)) == pytest.approx(0.4)
    assert view_weight(_view("merge", share=0.9)) == 0.0
    assert view_weight(_view("alone", probs=None)) == 0.0
    assert view_weight(_view("alone", completeness=float("nan"))) == 1.0  # unknown: counts fully


def test_angle_swept_is_the_arc_the_views_cover():
    centre = np.array([1.0, 2.0])

    def at(*degrees):
        return np.array([centre + 1.5 * np.array([math.cos(math.radians(d)), math.sin(math.radians(d))])
                         for d in degrees])

    assert angle_swept_deg(at(0), centre) == 0.0
    assert angle_swept_deg(at(0, 90, 180), centre) == pytest.approx(180.0)
    assert angle_swept_deg(at(170, -170), centre) == pytest.approx(20.0)  # across the +-180 seam
    assert angle_swept_deg(at(*range(0, 360, 10)), centre) == pytest.approx(350.0)

"""The physical-object names of the mOSD learn scenes keep every look-alike in one group."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occlusion_cli.learn.lookalike import (
    Signatures,
    colour_histogram,
    look_alike,
    lookalike_pairs,
    manifest_from_objects,
    manifest_signatures,
    segment_signature,
)

OBJECTS = Path(__file__).resolve().parents[2] / "datasets" / "mosd_learn_objects.toml"


def test_signature_of_a_box_on_a_plane_by_hand():
    """A 0.10 x 0.20 m box top at 0.15 m above the plane z = 0 (normal +z): height 0.15,
    footprint 0.20 (to the percentiles), one colour in one histogram bin."""
    rng = np.random.default_rng(0)
    top = np.c_[rng.uniform(0, 0.1, 4000), rng.uniform(0, 0.2, 4000), np.full(4000, 0.15)]
    cols = np.tile([[200, 30, 30]], (4000, 1)).astype(np.uint8)
    h, f, c = segment_signature(top, cols, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    assert h == pytest.approx(0.15) and f == pytest.approx(0.196, abs=0.002)
    assert c.max() == 1.0 and colour_histogram(cols).sum() == 1.0


def test_lookalikes_need_height_footprint_and_colour_to_agree():
    red, blue = colour_histogram(np.array([[200, 20, 20]])), colour_histogram(np.array([[20, 20, 200]]))
    sig = Signatures(
        names=np.array(["a:1", "b:1", "c:1", "d:1"]), scenes=np.array(["a", "b", "c", "d"]),
        classes=np.array(["box"] * 4), physical=np.array(["p", "q", "q", "r"]),
        height_m=np.array([0.20, 0.21, 0.20, 0.20]), footprint_m=np.array([0.1, 0.1, 0.1, 0.2]),
        colour=np.stack([red, red, blue, red]))
    alike = look_alike(sig)
    assert alike[0, 1] and not alike[0, 2] and not alike[0, 3]  # colour, footprint differ
    assert lookalike_pairs(sig) == [("a:1", "b:1")]  # same look, different names


@pytest.mark.shared_data
@pytest.mark.slow
def test_no_mosd_object_is_named_twice(tmp_path, shared_data):
    """Every box and cylinder object of the 29 learn scenes is named (76 objects, 11 names),
    and no two objects of different names agree in height above the table, footprint and
    colour: no physical object can be on both sides of a leave-one-object-out split. The check
    does link views of one object across scenes (it is not vacuous)."""
    scene_dir = shared_data("mosd/learn0.pcd").parent
    manifest = tmp_path / "mosd.toml"
    manifest.write_text(manifest_from_objects(OBJECTS, scene_dir))
    sig = manifest_signatures(manifest)
    assert len(sig.names) == 76 and np.all(sig.physical != "")
    assert len(set(sig.physical.tolist())) == 11
    assert lookalike_pairs(sig) == []
    alike = look_alike(sig)
    same = sig.physical[:, None] == sig.physical[None, :]
    linked = np.triu(alike & same, 1).sum()
    print(f"\nviews of one named object linked across scenes: {linked} pairs")
    assert linked > 150
    # one object in one pose repeats its height: the gittis box stands in nine scenes
    gittis = sig.height_m[sig.physical == "gittis"]
    assert len(gittis) == 9 and np.ptp(gittis) < 0.005

"""The frame commands' inputs: the same frames, in the same order, and the same error at the
same place, whether they are read ahead on a second thread or in turn."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from occlusion_cli.batch import synthetic
from occlusion_cli.cli.frame_inputs import iter_input_frames
from occlusion_cli.errors import PCDError


def _two_inputs(tmp_path):
    rng = np.random.default_rng(11)
    first = synthetic.write_pcd_recording(tmp_path / "a", synthetic.random_scene(rng), 3, seed=1)
    second = synthetic.write_pcd_recording(tmp_path / "b", synthetic.random_scene(rng), 2, seed=2)
    return [first, second]


def _summary(frames):
    return [(str(source), frame.name, frame.cloud.points.tobytes(), frame.cloud.stamp_ns) for source, frame in frames]


def test_frames_read_ahead_are_those_read_in_turn(tmp_path):
    inputs = _two_inputs(tmp_path)
    in_turn = _summary(iter_input_frames(inputs, read_ahead=0))
    assert len(in_turn) == 5 and len({f[2] for f in in_turn}) == 5  # five different frames
    assert _summary(iter_input_frames(inputs, read_ahead=2)) == in_turn
    assert _summary(iter_input_frames(inputs)) == in_turn  # the default, read ahead or not


def test_a_corrupt_frame_stops_both_ways_after_the_same_frames(tmp_path):
    inputs = _two_inputs(tmp_path)
    bad = sorted(inputs[1].glob("*.pcd"))[0]
    bad.write_bytes(b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4\n")
    outcomes = []
    for depth in (0, 2):
        seen = []
        with pytest.raises(PCDError) as caught:
            for _source, frame in iter_input_frames(inputs, read_ahead=depth):
                seen.append(frame.name)
        outcomes.append((seen, str(caught.value)))
    assert outcomes[0] == outcomes[1]
    assert len(outcomes[0][0]) == 3 and bad.name in outcomes[0][1]


def test_a_command_that_stops_early_stops_the_reader(tmp_path):
    inputs = _two_inputs(tmp_path)
    frames = iter_input_frames(inputs, read_ahead=2)
    next(frames)
    frames.close()  # what a loop that breaks or raises does to it
    assert not [t for t in threading.enumerate() if t.name == "occlude-read-ahead"]


def _without_times(value):
    """The command's JSON without what differs between any two runs (times, output paths)."""
    if isinstance(value, dict):
        return {k: _without_times(v) for k, v in value.items()
                if "second" not in k and not k.startswith("timings") and k not in ("output", "out")}
    if isinstance(value, list):
        return [_without_times(v) for v in value]
    return value


def test_segment_gives_the_same_results_with_and_without_read_ahead(tmp_path):
    import json

    from click.testing import CliRunner

    from occlusion_cli.cli.main import cli
    from occlusion_cli.io.pcd import read_pcd

    folder = _two_inputs(tmp_path)[0]  # one folder: the other's frame names would collide in --out
    docs, labels = [], []
    for depth in ("0", "3"):
        out = tmp_path / f"out{depth}"
        result = CliRunner().invoke(cli, ["segment", str(folder), "--out", str(out), "--min-range", "0",
                                          "--read-ahead", depth])
        assert result.exit_code == 0, result.output
        docs.append(_without_times(json.loads(result.stdout)))
        labels.append([read_pcd(p).fields["cluster"].tobytes() for p in sorted(out.glob("*.pcd"))])
    assert docs[0] == docs[1] and len(docs[0]["files"]) == 3
    assert labels[0] == labels[1] and len(labels[0]) == 3 and all(len(b) for b in labels[0])
    bad = CliRunner().invoke(cli, ["segment", str(folder), "--out", str(tmp_path / "o"), "--read-ahead", "-1"])
    assert bad.exit_code == 2 and "--read-ahead" in bad.output

"""`occlude classify MODEL FRAME... --out DIR`: segment frames and name every segment.

Per frame: Euclidean segmentation (the options of `occlude segment`), normals once over the
filtered cloud (in range, plane removed), one covariance descriptor per cluster, then the
SVM's label and class probabilities. Prints JSON (per frame, per segment: id, point count,
centroid, class, probability of that class, probabilities of all classes) and writes
``<name>.classified.pcd`` with every input field plus int32 ``cluster`` (-1 = none) and int32
``class`` (index into the model's classes, listed in the JSON; -1 = not classified). With
``--mcap FILE`` the same results go to one MCAP that Foxglove opens as it is (docs/mcap.md).

Every FRAME's PCD header is checked before the first output is written, so a broken later
frame leaves nothing behind (the MCAP is never left by a failed run); data that is damaged
past a valid header stops the command at that frame, after the earlier frames' outputs.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from occlusion_cli.cli.options import (
    check_pcd_inputs,
    check_writable,
    outputs_per_input,
    segment_options,
)
from occlusion_cli.segment.params import SegmentParams

if TYPE_CHECKING:
    from occlusion_cli.pipeline import FrameClassification

log = logging.getLogger(__name__)


@click.command("classify")
@click.argument("model_path", metavar="MODEL", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("files", metavar="FRAME...", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Directory for <name>.classified.pcd files.")
@click.option("--mcap", "mcap_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the results of every frame to this MCAP for Foxglove: clouds coloured "
              "by segment and by class, a box and label per segment (docs/mcap.md).")
@segment_options
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
def classify(model_path: Path, files: tuple[Path, ...], out_dir: Path, mcap_path: Path | None,
             segment_params: SegmentParams, overwrite: bool) -> None:
    """Segment each FRAME and label every segment with MODEL's classes and probabilities."""
    import contextlib

    import numpy as np

    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.errors import DescriptorError, InputError, MissingFieldError
    from occlusion_cli.io.pcd import read_pcd, read_pcd_header, write_pcd
    from occlusion_cli.learn.modelfile import load_model
    from occlusion_cli.pipeline import classify_frame

    outputs = outputs_per_input(files, out_dir, ".classified.pcd", overwrite)
    if mcap_path is not None:
        check_writable(mcap_path, overwrite)
    check_pcd_inputs(files)
    trained = load_model(model_path)
    classes = [str(c) for c in trained.estimator.classes_.tolist()]
    frames = []
    with contextlib.ExitStack() as stack:
        results_mcap = None
        if mcap_path is not None:
            from occlusion_cli.io.mcap.writer import ResultMCAPWriter

            # an exception leaves no file: the writer drops its temporary file on the way out
            results_mcap = stack.enter_context(ResultMCAPWriter(mcap_path, class_names=classes, overwrite=True))
        for source, target in zip(files, outputs, strict=True):
            cloud = read_pcd(source)
            try:
                found = classify_frame(cloud, trained, segment_params)
            except (MissingFieldError, DescriptorError) as exc:  # e.g. a colour model, a colourless frame
                raise InputError(source, str(exc)) from None
            frame = frame_record(found)
            for warning in found.segmentation.warnings:
                log.warning("%s: %s", source, warning)
            labels = found.segmentation.labels.astype(np.int32)
            class_of_point = found.point_classes()
            if frame["unclassified_clusters"]:
                log.warning("%s: clusters %s have too few valid points to describe", source,
                            frame["unclassified_clusters"])
            write_pcd(target, cloud.with_fields(cluster=labels, **{"class": class_of_point}),
                      field_order=read_pcd_header(source).fields)  # input order, new fields last
            if results_mcap is not None:
                results_mcap.write_frame(
                    cloud, labels,
                    segment_classes={s["id"]: s["class"] for s in frame["segments"]},
                    segment_scores={s["id"]: s["probability"] for s in frame["segments"] if "probability" in s},
                )
            frames.append({"file": str(source), "out": str(target), **frame})
    echo_json({"model": str(model_path), "classes": classes, "frames": frames,
               **({"mcap": str(mcap_path)} if mcap_path else {})})


def frame_record(found: FrameClassification) -> dict[str, Any]:
    """The JSON record of one classified frame: clusters, and per described segment its id,
    point count, centroid, class and (for a calibrated model) the class probabilities."""
    seg = found.segmentation
    segments = []
    for row, seg_id in enumerate(found.ids.tolist()):
        info = seg.clusters[seg_id]
        entry: dict[str, Any] = {"id": info.id, "n_points": info.point_count, "centroid_m": info.centroid,
                                 "class": str(found.labels[row])}
        if found.calibrated:
            entry["probability"] = float(found.confidences[row])
            entry["probabilities"] = dict(zip(found.classes, found.probabilities[row].tolist(), strict=True))
        segments.append(entry)
    return {"n_clusters": len(seg.clusters), "unclassified_clusters": found.skipped_ids,
            "segments": segments, "seconds": round(found.seconds, 3), "method": seg.method,
            "warnings": list(seg.warnings)}

"""`occlude classify MODEL FRAME... --out DIR`: segment frames and name every segment.

Per frame: Euclidean segmentation (the options of `occlude segment`), normals once over the
filtered cloud (in range, plane removed), one covariance descriptor per cluster, then the
SVM's label and class probabilities. Prints JSON (per frame, per segment: id, point count,
centroid, class, probability of that class, probabilities of all classes) and writes
``<name>.classified.pcd`` with every input field plus int32 ``cluster`` (-1 = none) and int32
``class`` (index into the model's classes, listed in the JSON; -1 = not classified).
"""

from __future__ import annotations

import logging
from pathlib import Path

import click

from occlusion_cli.cli.describe import check_writable
from occlusion_cli.cli.options import segment_options
from occlusion_cli.segment.params import SegmentParams

log = logging.getLogger(__name__)


@click.command("classify")
@click.argument("model_path", metavar="MODEL", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("files", metavar="FRAME...", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Directory for <name>.classified.pcd files.")
@segment_options
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
def classify(model_path: Path, files: tuple[Path, ...], out_dir: Path, segment_params: SegmentParams,
             overwrite: bool) -> None:
    """Segment each FRAME and label every segment with MODEL's classes and probabilities."""
    import time

    import numpy as np

    from occlusion_cli.cli.output import echo_json
    from occlusion_cli.features.covariance import describe
    from occlusion_cli.io.pcd import read_pcd, write_pcd
    from occlusion_cli.learn.modelfile import load_model
    from occlusion_cli.segment import segment_cloud

    outputs = [out_dir / f"{f.stem}.classified.pcd" for f in files]
    for path in outputs:
        check_writable(path, overwrite)
    trained = load_model(model_path)
    est = trained.estimator
    classes = [str(c) for c in est.classes_.tolist()]
    frames = []
    for source, target in zip(files, outputs, strict=True):
        start = time.perf_counter()
        cloud = read_pcd(source)
        seg = segment_cloud(cloud, segment_params)
        ids, vectors = describe(cloud, seg.labels, trained.descriptor, normal_support=seg.kept, skip_small=True)
        segments = []
        class_of_point = np.full(len(cloud), -1, dtype=np.int32)
        if len(ids):
            predicted = est.predict(vectors)
            proba = est.predict_proba(vectors) if hasattr(est, "prob_a_") else None
            for row, seg_id in enumerate(ids.tolist()):
                index = seg.cluster_indices(seg_id)
                cls = str(predicted[row])
                class_of_point[index] = classes.index(cls)
                pts = cloud.points[index].astype(np.float64)
                pts = pts[np.all(np.isfinite(pts), axis=1)]
                entry = {"id": int(seg_id), "n_points": int(len(index)), "centroid_m": pts.mean(axis=0),
                         "class": cls}
                if proba is not None:
                    entry["probability"] = float(proba[row, classes.index(cls)])
                    entry["probabilities"] = dict(zip(classes, proba[row].tolist(), strict=True))
                segments.append(entry)
        skipped = sorted(set(range(len(seg.clusters))) - set(ids.tolist()))
        if skipped:
            log.warning("%s: clusters %s have too few valid points to describe", source, skipped)
        labelled = cloud.with_fields(cluster=seg.labels.astype(np.int32), **{"class": class_of_point})
        write_pcd(target, labelled)
        frames.append({"file": str(source), "out": str(target), "n_clusters": len(seg.clusters),
                       "unclassified_clusters": skipped, "segments": segments,
                       "seconds": round(time.perf_counter() - start, 3)})
    echo_json({"model": str(model_path), "classes": classes, "frames": frames})

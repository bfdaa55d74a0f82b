"""`occlude evaluate MODEL DATASET --out DIR`: accuracy, per-class precision/recall/F1 and the
confusion matrix (JSON, CSV and PNG).

Protocols: ``held-out`` (default: the trained model on DATASET, which it must not have seen),
``object`` (leave one physical object out: cross-validation of the model's configuration that
predicts accuracy on objects it has never seen; the dataset must name them), ``group``
(leave-one-instance-out / leave-one-scene-out) and ``kfold``. Every report has 95 % intervals
and, when the model gives probabilities, their calibration on the held-out segments (Brier
score, log loss, ECE) with a reliability diagram (``reliability.png``). Cross-validation reuses the model's descriptor
settings and its C and gamma, or re-runs the grid search inside every training part with
``--search``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import click

from occlusion_cli.cli.options import cache_options, check_writable

log = logging.getLogger(__name__)


@click.command("evaluate")
@click.argument("model_path", metavar="MODEL", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("dataset", type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Directory for metrics.json, confusion.csv and confusion.png.")
@click.option("--protocol", type=click.Choice(["held-out", "object", "group", "kfold"]), default="held-out",
              show_default=True, help="held-out test set, leave-one-physical-object-out, leave-one-group-out, "
              "or stratified k-fold.")
@click.option("--k", type=click.IntRange(min=2), default=5, show_default=True, help="Folds for kfold.")
@click.option("--search", is_flag=True, help="Cross-validation: grid-search C and gamma in every "
              "training part instead of using the model's.")
@click.option("--selection", type=click.Choice(["one-se", "best"]), default="one-se", show_default=True,
              help="With --search: how each training part's search picks its setting (as train).")
@cache_options
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
def evaluate(model_path: Path, dataset: Path, out_dir: Path, protocol: str, k: int, search: bool,
             selection: str, cache: Any, overwrite: bool) -> None:
    """Score MODEL (or its configuration) on the labelled DATASET."""
    from occlusion_cli.cli.output import echo_json, to_json
    from occlusion_cli.errors import DatasetError
    from occlusion_cli.io.atomic import atomic_write_text, make_output_dir
    from occlusion_cli.learn.calibration import write_reliability_png
    from occlusion_cli.learn.dataset import load_dataset
    from occlusion_cli.learn.evaluate import (
        cross_validate,
        evaluate_model,
        write_confusion_csv,
        write_confusion_png,
    )
    from occlusion_cli.learn.modelfile import load_model

    outputs = {name: out_dir / name for name in ("metrics.json", "confusion.csv", "confusion.png",
                                                 "reliability.png")}
    for path in outputs.values():
        check_writable(path, overwrite)
    trained = load_model(model_path)
    table = load_dataset(dataset, trained.descriptor, cache)
    est = trained.estimator
    try:
        if protocol == "held-out":
            report = evaluate_model(est, table)
            if report["unknown_classes"]:
                log.warning("%s: classes %s are not among the model's classes %s: their views count as "
                            "errors (the wrong DATASET or MODEL?)", dataset,
                            ", ".join(report["unknown_classes"]), ", ".join(map(str, trained.classes)))
        else:
            report = cross_validate(
                table, protocol, k=k,
                C=None if search else est.C, gamma=None if search else est.gamma_,
                block_sizes=est.block_sizes, block_weight=None if search else est.block_weight,
                class_weight=est.class_weight, probability=hasattr(est, "prob_a_"), selection=selection,
            )
    except ValueError as exc:
        raise DatasetError(dataset, f"cannot evaluate: {exc}") from None
    report.update({"model": str(model_path), "dataset": str(dataset)})
    make_output_dir(out_dir)
    atomic_write_text(outputs["metrics.json"], to_json(report) + "\n")
    write_confusion_csv(report, outputs["confusion.csv"])
    write_confusion_png(report, outputs["confusion.png"])
    if "calibration" in report:
        write_reliability_png(report["calibration"], outputs["reliability.png"])
    else:
        del outputs["reliability.png"]
    summary = {key: report[key] for key in ("protocol", "n_samples", "accuracy", "balanced_accuracy",
                                            "majority_baseline", "intervals", "classes", "per_class",
                                            "confusion_matrix")}
    if "calibration" in report:
        summary["calibration"] = {k: v for k, v in report["calibration"].items() if k != "bins"}
    if cache is not None:
        summary["cache"] = {"dir": str(cache.root), "hits": cache.hits, "misses": cache.misses}
    summary["outputs"] = {name: str(path) for name, path in outputs.items()}
    echo_json(summary)

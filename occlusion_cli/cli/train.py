"""`occlude train DATASET --model MODEL.npz`: fit the covariance SVM with a grid search.

C and gamma (and, for a descriptor of several blocks, the block weight) are chosen by
cross-validation over the search space (printed in the report): by default leave one physical
object out when the dataset names them (``physical`` in a manifest; instance folders), else
leave one group (scene / instance) out; ``--cv group`` forces the latter, ``--cv N``
stratified k-fold. The Platt sigmoids of the probabilities are fitted on held-out groups
the same way. Described files are cached (``--cache-dir``, ``--no-cache``). The model file is pickle-free (docs/classification.md); the JSON report (stdout,
and ``--report FILE``) lists the search space, every score and the chosen values.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import click

from occlusion_cli.cli.options import cache_options, check_outputs, descriptor_options

log = logging.getLogger(__name__)


def _floats(text: str | None, name: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers", param_hint=name) from None
    if not values or min(values) <= 0:
        raise click.BadParameter("values must be positive numbers", param_hint=name)
    return values


def _folds(cv: str) -> int | None:
    """``--cv``: None for 'object' / 'group' (leave-one-out by group), else the number of
    folds (>= 2)."""
    if cv in ("object", "group"):
        return None
    if not cv.strip().isdigit():
        raise click.BadParameter(f"{cv!r}: must be 'object', 'group' or a number of folds", param_hint="--cv")
    if int(cv) < 2:
        raise click.BadParameter(f"{cv}: cross-validation needs at least 2 folds (or 'object', 'group')",
                                 param_hint="--cv")
    return int(cv)


def _weights(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers",
                                 param_hint="--block-weights") from None
    if not values or min(values) < 0:
        raise click.BadParameter("block weights must be numbers >= 0", param_hint="--block-weights")
    return values


# Named first when --scoring is unknown (scikit-learn knows some 50 names; these fit classification).
COMMON_SCORERS = ("accuracy", "balanced_accuracy", "f1_macro", "f1_weighted", "precision_macro",
                  "recall_macro")


def _check_scoring(scoring: str) -> None:
    """``--scoring`` must be one of scikit-learn's scorer names; an unknown one names the
    closest and a few common ones (not scikit-learn's whole list)."""
    import difflib

    from sklearn.metrics import get_scorer_names

    names = get_scorer_names()
    if scoring in names:
        return
    close = difflib.get_close_matches(scoring, names, n=3)
    hint = f"did you mean {', '.join(close)}? " if close else ""
    raise click.BadParameter(
        f"{scoring!r} is not a scikit-learn scorer; {hint}common ones: {', '.join(COMMON_SCORERS)}",
        param_hint="--scoring")


@click.command("train")
@click.argument("dataset", type=click.Path(exists=True, path_type=Path))
@click.option("--model", "model_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Model file to write (.npz).")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the cross-validation report as JSON here.")
@descriptor_options
@click.option("--cv", default="object", show_default=True,
              help="Grid-search protocol: 'object' (leave one physical object out; falls back to "
              "'group' when the dataset does not name them), 'group' (leave-one-instance/scene-out) "
              "or a number k (stratified k-fold).")
@click.option("--C", "c_grid", default=None, help="Comma-separated C values (default 0.1,1,10,100,1000).")
@click.option("--gamma", "gamma_grid", default=None,
              help="Comma-separated gamma values (default: the data's scale gamma x 1/16..16).")
@click.option("--gamma-scale", "gamma_factors", default=None,
              help="Comma-separated multiples of the data's scale gamma, 1 / (n_features * var), instead "
              "of --gamma (default 0.0625,0.25,1,4,16).")
@click.option("--block-weights", "block_weights", default=None,
              help="Comma-separated weights of the later descriptor blocks against the first "
              "(several blocks, or --support-height; default 0,0.01,0.03,0.1,0.3,1, with "
              "--support-height 0,0.1,0.3,1,3,10).")
@click.option("--selection", type=click.Choice(["one-se", "best"]), default="one-se", show_default=True,
              help="one-se: the simplest setting (smallest block weight, C, gamma) within one standard "
              "error of the best cross-validated score; best: the highest score.")
@click.option("--scoring", default="accuracy", show_default=True,
              help="scikit-learn scorer for the search (accuracy, balanced_accuracy, f1_macro, ...).")
@click.option("--class-weight", type=click.Choice(["none", "balanced"]), default="none", show_default=True,
              help="Weight classes inversely to their frequency (imbalanced data).")
@cache_options
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
def train(dataset: Path, model_path: Path, report_path: Path | None, descriptor: Any, cv: str,
          c_grid: str | None, gamma_grid: str | None, gamma_factors: str | None, block_weights: str | None,
          selection: str,
          scoring: str, class_weight: str, cache: Any, overwrite: bool) -> None:
    """Train a covariance-descriptor SVM on DATASET and save it to a model file."""
    import time

    import numpy as np

    from occlusion_cli.cli.output import echo_json, to_json
    from occlusion_cli.errors import DatasetError
    from occlusion_cli.io.atomic import atomic_write_text
    from occlusion_cli.learn.dataset import load_dataset
    from occlusion_cli.learn.estimator import grid_search
    from occlusion_cli.learn.modelfile import save_model, training_set_sha256

    # every mistake in the options is reported before the (long) describing and training
    check_outputs({"--model": model_path, "--report": report_path}, overwrite)
    folds = _folds(cv)
    _check_scoring(scoring)
    C_values, gamma_values = _floats(c_grid, "--C"), _floats(gamma_grid, "--gamma")
    gamma_multiples = _floats(gamma_factors, "--gamma-scale")
    if gamma_values is not None and gamma_multiples is not None:
        raise click.UsageError("give --gamma or --gamma-scale, not both")
    weight_values = _weights(block_weights)
    if weight_values is None and descriptor.support_height:
        from occlusion_cli.learn.estimator import SUPPORT_HEIGHT_BLOCK_WEIGHTS

        weight_values = list(SUPPORT_HEIGHT_BLOCK_WEIGHTS)
    if weight_values is not None and len(descriptor.block_lengths) < 2:
        raise click.UsageError("--block-weights needs a descriptor of several blocks (--features a+b, "
                               "or --support-height)")
    start = time.perf_counter()
    table = load_dataset(dataset, descriptor, cache)
    t_describe = time.perf_counter() - start
    if len(np.unique(table.classes)) < 2:
        raise DatasetError(dataset, f"training needs at least two classes, found {table.class_counts()}")
    named = bool(np.all(table.physical != ""))
    grouping = "physical objects" if cv == "object" and named else "groups" if folds is None else "none"
    if cv == "object" and not named:
        log.info("%s does not name the physical object of every segment: cross-validating by %s",
                 dataset, "scene" if Path(dataset).suffix.lower() == ".toml" else "instance")
    groups = table.physical if grouping == "physical objects" else table.groups if grouping == "groups" else None
    try:
        model, report = grid_search(
            table.vectors, table.classes, groups,
            C_grid=C_values, gamma_grid=gamma_values, gamma_factors=gamma_multiples,
            cv="logo" if folds is None else folds, scoring=scoring,
            class_weight=None if class_weight == "none" else class_weight,
            block_sizes=descriptor.block_lengths, block_weight_grid=weight_values,
            probability_groups=table.physical if named else table.groups, selection=selection,
        )
    except ValueError as exc:
        raise DatasetError(dataset, f"cannot cross-validate: {exc}") from None
    t_train = time.perf_counter() - start - t_describe
    report.update({
        "dataset": str(dataset),
        "model": str(model_path),
        "class_counts": table.class_counts(),
        "n_groups": int(len(np.unique(table.groups))),
        "grouped_by": grouping,
        "n_physical_objects": int(len(np.unique(table.physical))) if named else None,
        "descriptor": descriptor.to_dict(),
        "cache": None if cache is None else {"dir": str(cache.root), "hits": cache.hits, "misses": cache.misses},
        "seconds": {"describe": round(t_describe, 3), "train": round(t_train, 3)},
    })
    digest = training_set_sha256(table.vectors, table.classes)
    report["training_set_sha256"] = digest
    save_model(model_path, model, descriptor, digest, class_counts=table.class_counts(), extra={"cv_report": report})
    if report_path is not None:
        atomic_write_text(report_path, to_json(report) + "\n")
    edges = [name for name, edge in report["at_grid_edge"].items() if edge]
    if edges:
        log.warning("chosen %s on the edge of the search grid; consider widening it (--C / --gamma)",
                    " and ".join(edges))
    log.info("chose %s (%s %.3f)", ", ".join(f"{k}={v:g}" for k, v in report["best_params"].items()),
             scoring, report["best_score"])
    echo_json(report)

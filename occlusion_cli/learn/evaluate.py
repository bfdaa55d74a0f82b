"""Evaluation protocols and metrics for the covariance SVM.

Protocols (:func:`cross_validate`):

- ``"kfold"``: stratified k-fold over segments. Optimistic when the same physical object
  appears in several segments (views, scenes): near-duplicates land on both sides.
- ``"group"``: leave-one-group-out, where a group is an instance (segment folders:
  leave-one-instance-out) or a scene (scene manifests: leave-one-scene-out). Honest for new
  scenes of known objects; optimistic for new objects when scenes repeat objects, as mOSD's
  learn scenes do.
- ``"object"``: leave-one-physical-object-out: every segment showing one physical object
  (``DescriptorTable.physical``, named in the manifest; the instance folder for segment
  folders) is tested together, by a model that has seen no view of it. This predicts
  accuracy on objects the model has never seen.

In each fold the model is trained on the other folds only; C and gamma (and the block weight)
are either fixed or chosen by a grid search *inside* the training folds (nested, with the same
kind of groups), so no test data leaks into the choice. Each report carries 95 % intervals
(Wilson over segments, bootstrap over the protocol's units) and, when the folds' models give
probabilities, their calibration on the held-out segments (Brier score, log loss, reliability
bins: :mod:`.calibration`). :func:`evaluate_model` scores an already trained model on a
held-out table.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from occlusion_cli.io.atomic import atomic_write, atomic_write_text
from occlusion_cli.learn.calibration import accuracy_intervals, calibration_report
from occlusion_cli.learn.dataset import DescriptorTable
from occlusion_cli.learn.estimator import LogEuclideanSVC, grid_search
from occlusion_cli.learn.svm import LogEuclideanSVM

PROTOCOLS = ("kfold", "group", "object")
PROTOCOL_NAMES = {"group": "leave-one-group-out", "object": "leave-one-object-out"}


def evaluation_units(table: DescriptorTable, protocol: str) -> np.ndarray:
    """What one fold holds out and the bootstrap resamples, (n,) str: physical objects
    ("object"), groups ("group") or segments ("kfold"). A table without a physical name for
    every segment cannot be split by object (ValueError naming how to fix it)."""
    if protocol == "object":
        physical = np.asarray(table.physical).astype(str)
        unnamed = physical == ""
        if np.any(unnamed):
            raise ValueError(
                f"{int(unnamed.sum())} of {len(physical)} segments have no physical object name "
                f"(e.g. {table.instances[np.flatnonzero(unnamed)[0]]}): name every object with "
                "physical = {...} in the manifest, or use the group protocol")
        return physical
    if protocol == "group":
        return np.asarray(table.groups).astype(str)
    return np.asarray(table.instances).astype(str)


def classification_metrics(y_true: np.ndarray, y_pred: np.ndarray, classes: list[str] | None = None) -> dict[str, Any]:
    """Accuracy, balanced accuracy, per-class precision / recall / F1 / support and the
    confusion matrix (rows: true class, columns: predicted class, in ``classes`` order)."""
    from sklearn.metrics import confusion_matrix, precision_recall_fscore_support

    y_true = np.asarray(y_true).astype(str)
    y_pred = np.asarray(y_pred).astype(str)
    labels = sorted(set(y_true) | set(y_pred)) if classes is None else [str(c) for c in classes]
    cm = confusion_matrix(y_true, y_pred, labels=labels)
    precision, recall, f1, support = precision_recall_fscore_support(
        y_true, y_pred, labels=labels, zero_division=0
    )
    recalls = [r for r, s in zip(recall, support, strict=True) if s > 0]
    return {
        "n_samples": int(len(y_true)),
        "accuracy": float(np.mean(y_true == y_pred)) if len(y_true) else float("nan"),
        "balanced_accuracy": float(np.mean(recalls)) if recalls else float("nan"),
        "majority_baseline": float(cm.sum(axis=1).max() / max(1, cm.sum())),
        "classes": labels,
        "per_class": {
            c: {"precision": float(p), "recall": float(r), "f1": float(f), "support": int(s)}
            for c, p, r, f, s in zip(labels, precision, recall, f1, support, strict=True)
        },
        "confusion_matrix": cm.tolist(),
    }


def cross_validate(
    table: DescriptorTable,
    protocol: str = "group",
    *,
    k: int = 5,
    C: float | None = None,
    gamma: float | None = None,
    block_sizes: tuple[int, ...] | None = None,
    block_weight: float | None = None,
    block_weight_grid: tuple[float, ...] | list[float] | None = None,
    class_weight: dict | str | None = None,
    probability: bool = True,
    random_state: int = 0,
    extra_training: DescriptorTable | None = None,
    inner_folds: int | None = None,
    selection: str = "best",
) -> dict[str, Any]:
    """Cross-validated metrics of the SVM on ``table`` under ``protocol`` ("kfold" | "group" |
    "object").

    ``extra_training``: more training data (augmented copies of ``table``'s segments, simulated
    views) added to every fold's training part, except the rows whose unit (physical object,
    group, or for k-fold the source segment, ``instance`` before a ``~``) is tested in that
    fold; it is never tested itself. ``inner_folds``: the nested search's folds (grouped like
    the protocol); None leaves one unit out at a time. ``selection``: how the nested search
    picks among its settings (:func:`~occlusion_cli.learn.estimator.grid_search`).

    With ``C`` and ``gamma`` (and, for several ``block_sizes``, ``block_weight``) given they are
    used in every fold; otherwise each fold runs its own grid search on its training part,
    grouped like the protocol. ``probability``: also fit Platt sigmoids in every fold (grouped
    the same way) and report the calibration of the held-out probabilities. Returns the
    metrics of :func:`classification_metrics` plus ``protocol``, ``n_folds``, ``intervals``,
    ``calibration`` (when probabilities exist), per-fold results and the prediction of every
    sample.
    """
    from sklearn.model_selection import LeaveOneGroupOut, StratifiedKFold

    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, not {protocol!r}")
    X, y = table.vectors, table.classes.astype(str)
    if len(np.unique(y)) < 2:
        raise ValueError("evaluation needs at least two classes")
    units = evaluation_units(table, protocol)
    classes = sorted(set(y.tolist()))
    if protocol in ("group", "object"):
        if len(np.unique(units)) < 2:
            raise ValueError(f"{PROTOCOL_NAMES[protocol]} needs at least two "
                             f"{'physical objects' if protocol == 'object' else 'groups (instances or scenes)'}")
        splits = list(LeaveOneGroupOut().split(X, y, units))
        name = PROTOCOL_NAMES[protocol]
    else:
        n_splits = int(min(k, np.unique(y, return_counts=True)[1].min()))
        if n_splits < 2:
            raise ValueError("k-fold needs at least 2 samples of every class")
        splits = list(StratifiedKFold(n_splits, shuffle=True, random_state=random_state).split(X, y))
        name = f"stratified-{n_splits}-fold"
    if extra_training is not None and len(extra_training):
        X_extra = extra_training.vectors
        y_extra = extra_training.classes.astype(str)
        units_extra = (np.array([i.split("~")[0] for i in extra_training.instances.astype(str)])
                       if protocol == "kfold" else evaluation_units(extra_training, protocol))
    else:
        X_extra, y_extra, units_extra = np.zeros((0, X.shape[1])), np.zeros(0, dtype=str), np.zeros(0, dtype=str)
    blocks = None if block_sizes is None or len(block_sizes) < 2 else tuple(block_sizes)
    fixed = C is not None and gamma is not None and (blocks is None or block_weight is not None)
    predicted = np.empty(len(y), dtype=object)
    proba = np.full((len(y), len(classes)), np.nan)
    folds = []
    for train, test in splits:
        added = ~np.isin(units_extra, units[test])
        X_train, y_train = np.vstack([X[train], X_extra[added]]), np.r_[y[train], y_extra[added]]
        units_train = np.r_[units[train], units_extra[added]]
        if len(np.unique(y_train)) < 2:
            # a fold whose training part lacks a class cannot be trained; count it as wrong
            predicted[test] = "<untrainable>"
            folds.append({"test_size": int(len(test)), "accuracy": 0.0, "note": "training part has one class"})
            continue
        inner = units_train if protocol in ("group", "object") and len(np.unique(units_train)) >= 2 else None
        model, chosen = _fold_model(X_train, y_train, inner, fixed=fixed, C=C, gamma=gamma, blocks=blocks,
                                    block_weight=block_weight, block_weight_grid=block_weight_grid,
                                    class_weight=class_weight, probability=probability,
                                    random_state=random_state, inner_folds=inner_folds,
                                    selection=selection)
        predicted[test] = model.predict(X[test])
        if hasattr(model, "prob_a_"):
            p = model.predict_proba(X[test])
            for j, c in enumerate(model.classes_.astype(str).tolist()):
                proba[np.ix_(test, [classes.index(c)])] = p[:, [j]]
            proba[np.ix_(test, [i for i, c in enumerate(classes) if c not in model.classes_.astype(str)])] = 0.0
        folds.append({
            "test_units": sorted(set(units[test].tolist())) if protocol != "kfold" else None,
            "test_size": int(len(test)),
            "extra_training_rows": int(added.sum()),
            "accuracy": float(np.mean(predicted[test] == y[test])),
            "params": chosen,
        })
    report = classification_metrics(y, predicted.astype(str), classes)
    report.update({
        "protocol": name,
        "n_folds": len(splits),
        "units": "physical objects" if protocol == "object" else "groups" if protocol == "group" else "segments",
        "intervals": accuracy_intervals(y, predicted.astype(str), units, seed=random_state),
        "folds": folds,
    })
    have = np.all(np.isfinite(proba), axis=1)
    if np.any(have):
        report["calibration"] = calibration_report(proba[have], y[have], classes)
        report["calibration"]["n_without_probabilities"] = int((~have).sum())
    report["predictions"] = _predictions(table, predicted, proba if np.any(have) else None, classes)
    return report


def _fold_model(
    X: np.ndarray, y: np.ndarray, groups: np.ndarray | None, *, fixed: bool, C: float | None,
    gamma: float | None, blocks: tuple[int, ...] | None, block_weight: float | None,
    block_weight_grid: Any, class_weight: Any, probability: bool, random_state: int,
    inner_folds: int | None = None,
    selection: str = "best",
) -> tuple[LogEuclideanSVC, dict[str, Any]]:
    """One fold's model: fixed parameters or a grid search grouped by ``groups``; with
    probabilities when the training part allows them (at least 2 samples of every class)."""
    _, counts = np.unique(y, return_counts=True)
    with_proba = probability and counts.min() >= 2
    if fixed:
        model = LogEuclideanSVC(C=float(C), gamma=float(gamma), class_weight=class_weight,  # type: ignore[arg-type]
                                probability=with_proba, block_sizes=blocks,
                                block_weight=1.0 if block_weight is None else float(block_weight),
                                random_state=random_state)
        model.fit(X, y, groups=groups)
        chosen: dict[str, Any] = {"C": C, "gamma": gamma}
        if blocks is not None:
            chosen["block_weight"] = block_weight
        return model, chosen
    if groups is None and counts.min() < 2:
        model = LogEuclideanSVC(class_weight=class_weight, probability=False, block_sizes=blocks).fit(X, y)
        return model, {"C": model.C, "gamma": model.gamma_}
    model, rep = grid_search(
        X, y, groups, cv=("logo" if inner_folds is None else inner_folds) if groups is not None else 5,
        class_weight=class_weight,
        probability=with_proba, random_state=random_state, block_sizes=blocks,
        block_weight_grid=block_weight_grid, selection=selection,
    )
    return model, rep["best_params"]


def evaluate_model(model: LogEuclideanSVM, table: DescriptorTable) -> dict[str, Any]:
    """Metrics of a trained ``model`` on a held-out ``table`` (vectors must match the model).

    ``unknown_classes`` in the report lists the table's classes the model was never trained on
    (sorted): their segments can only be misclassified, and a non-empty list usually means the
    wrong dataset (or model) was given.
    """
    predicted = model.predict(table.vectors).astype(str)
    known = set(model.classes_.astype(str).tolist())
    present = set(table.classes.astype(str).tolist())
    truth = table.classes.astype(str)
    report = classification_metrics(truth, predicted, sorted(known | present))
    report["protocol"] = "held-out"
    report["unknown_classes"] = sorted(present - known)
    named = np.asarray(table.physical).astype(str)
    units = named if np.all(named != "") else np.asarray(table.groups).astype(str)
    report["intervals"] = accuracy_intervals(truth, predicted, units)
    report["intervals"]["unit"] = "physical objects" if np.all(named != "") else "groups"
    proba = None
    classes = model.classes_.astype(str).tolist()
    if hasattr(model, "prob_a_"):
        proba = model.predict_proba(table.vectors)
        report["calibration"] = calibration_report(proba, truth, classes)
    report["predictions"] = _predictions(table, predicted, proba, classes)
    return report


def _predictions(
    table: DescriptorTable, predicted: np.ndarray, proba: np.ndarray | None = None, classes: list[str] | None = None
) -> list[dict[str, Any]]:
    """One record per segment of ``table``: instance, group, physical object, true and
    ``predicted`` (n,) class, and (with ``proba`` (n, k) in ``classes`` order) the probabilities."""
    records: list[dict[str, Any]] = []
    for row, (i, g, o, t, p) in enumerate(zip(table.instances, table.groups, table.physical, table.classes,
                                              predicted, strict=True)):
        record: dict[str, Any] = {"instance": str(i), "group": str(g), "physical": str(o), "true": str(t),
                                  "predicted": str(p)}
        if proba is not None and classes is not None and np.all(np.isfinite(proba[row])):
            record["probabilities"] = {c: float(v) for c, v in zip(classes, proba[row], strict=True)}
        records.append(record)
    return records


def write_confusion_csv(report: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """The confusion matrix as CSV: header ``true\\predicted,<classes>``, one row per true class."""
    classes = report["classes"]
    lines = ["true\\predicted," + ",".join(classes)]
    for c, row in zip(classes, report["confusion_matrix"], strict=True):
        lines.append(c + "," + ",".join(str(v) for v in row))
    atomic_write_text(path, "\n".join(lines) + "\n")


def write_confusion_png(report: dict[str, Any], path: str | os.PathLike[str], title: str = "") -> None:
    """The confusion matrix as a PNG heat map with counts in the cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    classes = report["classes"]
    cm = np.asarray(report["confusion_matrix"])
    size = 1.2 + 0.6 * len(classes)
    fig, ax = plt.subplots(figsize=(size + 1.5, size))
    image = ax.imshow(cm, cmap="Blues")
    ax.set_xticks(range(len(classes)), classes, rotation=45, ha="right")
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("predicted class")
    ax.set_ylabel("true class")
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax.text(j, i, str(cm[i, j]), ha="center", va="center",
                    color="white" if cm[i, j] > cm.max() / 2 else "black")
    ax.set_title(title or f"{report.get('protocol', '')}: accuracy {report['accuracy']:.3f}")
    fig.colorbar(image, ax=ax)
    fig.tight_layout()
    with atomic_write(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=100)
    plt.close(fig)

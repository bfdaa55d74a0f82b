"""Evaluation protocols and metrics for the covariance SVM.

Protocols (:func:`cross_validate`):

- ``"kfold"``: stratified k-fold over segments. Optimistic when the same physical object
  appears in several segments (views, scenes): near-duplicates land on both sides.
- ``"group"``: leave-one-group-out, where a group is an instance (segment folders:
  leave-one-instance-out) or a scene (scene manifests: leave-one-scene-out). This is the
  honest estimate for new objects / new scenes.

In each fold the model is trained on the other folds only; C and gamma are either fixed or
chosen by a grid search *inside* the training folds (nested), so no test data leaks into the
choice. :func:`evaluate_model` scores an already trained model on a held-out table.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from occlusion_cli.io.atomic import atomic_write, atomic_write_text
from occlusion_cli.learn.dataset import DescriptorTable
from occlusion_cli.learn.estimator import LogEuclideanSVC, grid_search

PROTOCOLS = ("kfold", "group")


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
    class_weight: dict | str | None = None,
    random_state: int = 0,
) -> dict[str, Any]:
    """Cross-validated metrics of the SVM on ``table`` under ``protocol`` ("kfold" | "group").

    With ``C`` and ``gamma`` both given they are used in every fold; otherwise each fold runs
    its own grid search on its training part. Returns the metrics of
    :func:`classification_metrics` plus ``protocol``, ``n_folds``, per-fold accuracy and the
    prediction of every sample.
    """
    from sklearn.model_selection import LeaveOneGroupOut, StratifiedKFold

    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, not {protocol!r}")
    X, y, groups = table.vectors, table.classes.astype(str), table.groups.astype(str)
    if len(np.unique(y)) < 2:
        raise ValueError("evaluation needs at least two classes")
    if protocol == "group":
        if len(np.unique(groups)) < 2:
            raise ValueError("leave-one-group-out needs at least two groups (instances or scenes)")
        splits = list(LeaveOneGroupOut().split(X, y, groups))
        name = "leave-one-group-out"
    else:
        n_splits = int(min(k, np.unique(y, return_counts=True)[1].min()))
        if n_splits < 2:
            raise ValueError("k-fold needs at least 2 samples of every class")
        splits = list(StratifiedKFold(n_splits, shuffle=True, random_state=random_state).split(X, y))
        name = f"stratified-{n_splits}-fold"
    predicted = np.empty(len(y), dtype=object)
    folds = []
    for train, test in splits:
        if len(np.unique(y[train])) < 2:
            # a fold whose training part lacks a class cannot be trained; count it as wrong
            predicted[test] = "<untrainable>"
            folds.append({"test_size": int(len(test)), "accuracy": 0.0, "note": "training part has one class"})
            continue
        if C is not None and gamma is not None:
            model = LogEuclideanSVC(C=C, gamma=gamma, class_weight=class_weight, probability=False)
            model.fit(X[train], y[train])
            chosen = {"C": C, "gamma": gamma}
        else:
            inner_groups = groups[train] if protocol == "group" and len(np.unique(groups[train])) >= 2 else None
            _, counts = np.unique(y[train], return_counts=True)
            if inner_groups is None and counts.min() < 2:
                model = LogEuclideanSVC(class_weight=class_weight, probability=False).fit(X[train], y[train])
                chosen = {"C": model.C, "gamma": model.gamma_}
            else:
                model, rep = grid_search(
                    X[train], y[train], inner_groups, cv="logo" if inner_groups is not None else 5,
                    class_weight=class_weight, probability=False, random_state=random_state,
                )
                chosen = rep["best_params"]
        predicted[test] = model.predict(X[test])
        folds.append({
            "test_groups": sorted(set(groups[test].tolist())) if protocol == "group" else None,
            "test_size": int(len(test)),
            "accuracy": float(np.mean(predicted[test] == y[test])),
            "params": chosen,
        })
    report = classification_metrics(y, predicted.astype(str), sorted(set(y.tolist())))
    report.update({
        "protocol": name,
        "n_folds": len(splits),
        "folds": folds,
        "predictions": _predictions(table, predicted),
    })
    return report


def evaluate_model(model: LogEuclideanSVC, table: DescriptorTable) -> dict[str, Any]:
    """Metrics of a trained ``model`` on a held-out ``table`` (vectors must match the model).

    ``unknown_classes`` in the report lists the table's classes the model was never trained on
    (sorted): their segments can only be misclassified, and a non-empty list usually means the
    wrong dataset (or model) was given.
    """
    predicted = model.predict(table.vectors).astype(str)
    known = set(model.classes_.astype(str).tolist())
    present = set(table.classes.astype(str).tolist())
    report = classification_metrics(table.classes.astype(str), predicted, sorted(known | present))
    report["protocol"] = "held-out"
    report["unknown_classes"] = sorted(present - known)
    report["predictions"] = _predictions(table, predicted)
    return report


def _predictions(table: DescriptorTable, predicted: np.ndarray) -> list[dict[str, str]]:
    """One record per segment of ``table``: instance, group, true and ``predicted`` (n,) class."""
    return [
        {"instance": str(i), "group": str(g), "true": str(t), "predicted": str(p)}
        for i, g, t, p in zip(table.instances, table.groups, table.classes, predicted, strict=True)
    ]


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

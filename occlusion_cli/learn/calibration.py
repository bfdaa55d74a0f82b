"""How far to trust the classifier's probabilities and its accuracy: calibration measures and
confidence intervals for small evaluation sets.

Calibration (:func:`calibration_report`), on probabilities the model gave segments it was not
trained on:

- **Brier score**: mean over segments of ``sum_c (p_c - [c is the true class])^2`` (0 best,
  2 worst; with two classes this is twice the one-probability form ``(p - y)^2``). A model
  that always says 0.5 / 0.5 scores 0.5 on two classes.
- **log loss**: mean of ``-log p_true`` (probabilities clipped at 1e-15).
- **reliability**: segments binned by their top-label confidence (the largest probability);
  in each bin the mean confidence against the fraction predicted right. A calibrated model
  lies on the diagonal. **ECE** (expected calibration error): the bins' mean absolute gap,
  weighted by their size.

Intervals (:func:`accuracy_intervals`), because one object is one or two points of accuracy
on these sets:

- **Wilson** 95 % interval of the accuracy over segments: treats segments as independent,
  which views of one object are not, so it is too narrow when objects repeat.
- **bootstrap** 95 % percentile interval over the evaluation's units (physical objects for the
  unseen-object protocol, scenes for leave-one-scene-out): units drawn with replacement, all
  of a unit's segments together. It cannot be wider than the spread of the units, so with
  every unit right it collapses to [1, 1]: read it beside the Wilson interval.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from occlusion_cli.io.atomic import atomic_write

Z_95 = 1.959963984540054


def brier_score(probabilities: np.ndarray, true_index: np.ndarray) -> float:
    """Multi-class Brier score; ``probabilities`` (n, k) rows summing to 1, ``true_index`` (n,)."""
    p = np.asarray(probabilities, dtype=np.float64)
    onehot = np.zeros_like(p)
    onehot[np.arange(len(p)), np.asarray(true_index)] = 1.0
    return float(np.mean(np.sum((p - onehot) ** 2, axis=1)))


def log_loss(probabilities: np.ndarray, true_index: np.ndarray) -> float:
    """Mean ``-log p_true`` with probabilities clipped at 1e-15."""
    p = np.asarray(probabilities, dtype=np.float64)
    return float(np.mean(-np.log(np.clip(p[np.arange(len(p)), np.asarray(true_index)], 1e-15, 1.0))))


def reliability_bins(
    probabilities: np.ndarray, true_index: np.ndarray, n_bins: int = 10
) -> list[dict[str, float | int]]:
    """Top-label reliability: ``n_bins`` equal-width confidence bins over [1/k, 1]; each bin's
    ``lo``, ``hi``, ``n``, ``mean_confidence`` and ``accuracy`` (NaN-free: empty bins are left
    out)."""
    p = np.asarray(probabilities, dtype=np.float64)
    k = p.shape[1]
    confidence = p.max(axis=1)
    correct = p.argmax(axis=1) == np.asarray(true_index)
    edges = np.linspace(1.0 / k, 1.0, n_bins + 1)
    which = np.clip(np.searchsorted(edges, confidence, side="right") - 1, 0, n_bins - 1)
    bins = []
    for b in range(n_bins):
        members = which == b
        if not np.any(members):
            continue
        bins.append({
            "lo": float(edges[b]), "hi": float(edges[b + 1]), "n": int(members.sum()),
            "mean_confidence": float(confidence[members].mean()),
            "accuracy": float(correct[members].mean()),
        })
    return bins


def calibration_report(
    probabilities: np.ndarray, true_labels: np.ndarray, classes: list[Any], n_bins: int = 10
) -> dict[str, Any]:
    """Brier score, log loss, ECE and reliability bins of ``probabilities`` (n, k) (columns in
    ``classes`` order) against ``true_labels`` (n,). Segments whose true class is not among
    ``classes`` are left out (``n_unknown``)."""
    p = np.asarray(probabilities, dtype=np.float64)
    names = [str(c) for c in classes]
    truth = np.asarray(true_labels).astype(str)
    known = np.isin(truth, names)
    p, truth = p[known], truth[known]
    if len(p) == 0:
        return {"n": 0, "n_unknown": int((~known).sum())}
    index = np.array([names.index(t) for t in truth])
    bins = reliability_bins(p, index, n_bins)
    ece = sum(b["n"] * abs(b["accuracy"] - b["mean_confidence"]) for b in bins) / len(p)
    uniform = np.full_like(p, 1.0 / p.shape[1])
    return {
        "n": int(len(p)),
        "n_unknown": int((~known).sum()),
        "brier": brier_score(p, index),
        "brier_uniform": brier_score(uniform, index),  # what "always 1/k" scores, for scale
        "log_loss": log_loss(p, index),
        "ece": float(ece),
        "mean_confidence": float(p.max(axis=1).mean()),
        "accuracy_of_argmax": float(np.mean(p.argmax(axis=1) == index)),
        "bins": bins,
    }


def wilson_interval(correct: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``correct / n``."""
    if n <= 0:
        return (float("nan"), float("nan"))
    p = correct / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if correct == 0 else max(0.0, centre - half)
    hi = 1.0 if correct == n else min(1.0, centre + half)
    return (float(lo), float(hi))


def _balanced(y: np.ndarray, correct: np.ndarray) -> float:
    return float(np.mean([correct[y == c].mean() for c in np.unique(y)]))


def accuracy_intervals(
    y_true: np.ndarray, y_pred: np.ndarray, units: np.ndarray, *, n_boot: int = 2000, seed: int = 0
) -> dict[str, Any]:
    """Accuracy and balanced accuracy with 95 % intervals: Wilson over segments and a
    bootstrap over ``units`` (n,) (module doc). Resamples that miss a class are skipped for
    the balanced accuracy."""
    y = np.asarray(y_true).astype(str)
    correct = np.asarray(y_pred).astype(str) == y
    units = np.asarray(units).astype(str)
    names, unit_of = np.unique(units, return_inverse=True)
    members = [np.flatnonzero(unit_of == u) for u in range(len(names))]
    rng = np.random.default_rng(seed)
    accs: list[float] = []
    bals: list[float] = []
    n_classes = len(np.unique(y))
    for _ in range(n_boot):
        pick = np.concatenate([members[u] for u in rng.integers(len(names), size=len(names))])
        accs.append(float(correct[pick].mean()))
        if len(np.unique(y[pick])) == n_classes:
            bals.append(_balanced(y[pick], correct[pick]))

    def pct(values: list[float]) -> list[float]:
        return [float(np.percentile(values, 2.5)), float(np.percentile(values, 97.5))] if values else []

    return {
        "n_segments": int(len(y)),
        "n_units": int(len(names)),
        "accuracy": float(correct.mean()),
        "accuracy_wilson_95": list(wilson_interval(int(correct.sum()), len(y))),
        "accuracy_bootstrap_95": pct(accs),
        "balanced_accuracy": _balanced(y, correct),
        "balanced_accuracy_bootstrap_95": pct(bals),
        "n_bootstrap": int(n_boot),
    }


def write_reliability_png(report: dict[str, Any], path: str | os.PathLike[str], title: str = "") -> None:
    """A reliability diagram (mean confidence against accuracy per bin, with the diagonal)
    over a histogram of the confidences, from :func:`calibration_report`'s dict."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = report.get("bins", [])
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    lo = min((b["lo"] for b in bins), default=0.0)
    top.plot([lo, 1], [lo, 1], color="grey", linestyle="--", label="calibrated")
    if bins:
        top.plot([b["mean_confidence"] for b in bins], [b["accuracy"] for b in bins], "o-", label="model")
        for b in bins:
            top.annotate(str(b["n"]), (b["mean_confidence"], b["accuracy"]), textcoords="offset points",
                         xytext=(4, -10), fontsize=7)
        bottom.bar([(b["lo"] + b["hi"]) / 2 for b in bins], [b["n"] for b in bins],
                   width=[0.9 * (b["hi"] - b["lo"]) for b in bins])
    top.set_ylabel("fraction right")
    top.set_ylim(0, 1.02)
    top.legend(loc="upper left")
    top.set_title(title or f"Brier {report.get('brier', float('nan')):.3f}, ECE {report.get('ece', float('nan')):.3f}")
    bottom.set_xlabel("confidence (largest probability)")
    bottom.set_ylabel("segments")
    fig.tight_layout()
    with atomic_write(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=100)
    plt.close(fig)

"""The paper's classifier: an RBF SVM on log-Euclidean covariance vectors.

:class:`LogEuclideanSVC` takes the vectors of :func:`occlusion_cli.features.spd.log_euclidean_vectors`
(shape (n, d (d + 1) / 2)). Because Euclidean distances between those vectors equal
``||log C1 - log C2||_F``, the RBF kernel on them is exactly the paper's
``exp(-gamma d^2(C1, C2))`` (eq. 16).

Training uses scikit-learn's libsvm ``SVC``; the fitted model is then kept as plain arrays
(support vectors, dual coefficients, intercepts, Platt sigmoids) and prediction is computed
from those arrays in numpy (:class:`~occlusion_cli.learn.svm.LogEuclideanSVM`, the base class,
which needs no scikit-learn). That is what makes the model file (:mod:`.modelfile`) exact and
pickle-free: a loaded model runs the very same code on the very same numbers.

Probabilities follow libsvm's method (scikit-learn 1.9 deprecated ``SVC(probability=True)``,
so it is done here): one Platt sigmoid per class pair fitted on cross-validated decision
values (Lin, Lin & Weng 2007), then pairwise coupling (Wu, Lin & Weng 2004, method 2).
They are needed to fuse views later. As in libsvm, :meth:`predict` uses the pairwise votes,
so in rare borderline cases ``argmax(predict_proba)`` can differ from ``predict``.

:func:`grid_search` chooses C and gamma by cross-validation and reports the search space,
every score and the chosen values.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import validate_data

# The fitted model's arrays and prediction live in .svm (numpy alone). pairwise_coupling(_reference),
# rbf_kernel_sq and sigmoid_predict are not used here: they were defined here before .svm
# existed, and stay importable from this module.
from occlusion_cli.learn.svm import (  # noqa: F401
    LogEuclideanSVM,
    block_column_weights,
    class_pairs,
    ovo_decision,
    pairwise_coupling,
    pairwise_coupling_reference,
    rbf_kernel_sq,
    sigmoid_predict,
)

DEFAULT_C_GRID = (0.1, 1.0, 10.0, 100.0, 1000.0)
# Multiples of the data's own scale (scikit-learn's gamma="scale" = 1 / (n_features * X.var())).
DEFAULT_GAMMA_FACTORS = (1 / 16, 1 / 4, 1.0, 4.0, 16.0)


def scale_gamma(X: np.ndarray) -> float:
    """scikit-learn's ``gamma="scale"``: 1 / (n_features * X.var()), or 1 for constant X."""
    var = float(np.asarray(X, dtype=np.float64).var())
    return 1.0 / (X.shape[1] * var) if var > 0 else 1.0


def sigmoid_fit(decision: np.ndarray, positive: np.ndarray) -> tuple[float, float]:
    """Platt's sigmoid P(positive | f) = 1 / (1 + exp(A f + B)), fitted by Newton's method with
    backtracking (Lin, Lin & Weng 2007, the algorithm in libsvm). Shapes (n,), (n,) bool."""
    f = np.asarray(decision, dtype=np.float64)
    pos = np.asarray(positive, dtype=bool)
    prior1 = float(pos.sum())
    prior0 = float(len(pos) - prior1)
    t = np.where(pos, (prior1 + 1.0) / (prior1 + 2.0), 1.0 / (prior0 + 2.0))
    a, b = 0.0, float(np.log((prior0 + 1.0) / (prior1 + 1.0)))

    def objective(a_: float, b_: float) -> float:
        z = f * a_ + b_
        return float(np.sum(np.where(z >= 0, t * z + np.log1p(np.exp(-np.abs(z))),
                                     (t - 1.0) * z + np.log1p(np.exp(-np.abs(z))))))

    fval = objective(a, b)
    for _ in range(100):
        z = f * a + b
        p = np.where(z >= 0, np.exp(-np.abs(z)) / (1.0 + np.exp(-np.abs(z))), 1.0 / (1.0 + np.exp(-np.abs(z))))
        q = 1.0 - p
        d2 = p * q
        h11 = 1e-12 + float(np.sum(f * f * d2))
        h22 = 1e-12 + float(np.sum(d2))
        h21 = float(np.sum(f * d2))
        d1 = t - p
        g1 = float(np.sum(f * d1))
        g2 = float(np.sum(d1))
        if abs(g1) < 1e-5 and abs(g2) < 1e-5:
            break
        det = h11 * h22 - h21 * h21
        da = -(h22 * g1 - h21 * g2) / det
        db = -(-h21 * g1 + h11 * g2) / det
        gd = g1 * da + g2 * db
        step = 1.0
        while step >= 1e-10:
            new_a, new_b = a + step * da, b + step * db
            new_f = objective(new_a, new_b)
            if new_f < fval + 1e-4 * step * gd:
                a, b, fval = new_a, new_b, new_f
                break
            step /= 2.0
        if step < 1e-10:
            break
    return a, b


class LogEuclideanSVC(ClassifierMixin, BaseEstimator, LogEuclideanSVM):
    """The scikit-learn estimator of :class:`~occlusion_cli.learn.svm.LogEuclideanSVM`: its
    parameters (documented there) and prediction, plus ``fit`` (libsvm through scikit-learn's
    ``SVC``, then the arrays kept) and scikit-learn's estimator protocol (``get_params``,
    ``clone``, grid searches)."""

    def _resolve_gamma(self, X: np.ndarray) -> float:
        if isinstance(self.gamma, str):
            if self.gamma != "scale":
                raise ValueError(f"gamma must be a positive float or 'scale', not {self.gamma!r}")
            return scale_gamma(X)
        if not isinstance(self.gamma, numbers.Real) or not self.gamma > 0:
            raise ValueError(f"gamma must be a positive float or 'scale', not {self.gamma!r}")
        return float(self.gamma)

    def _svc(self, gamma: float, n_classes: int) -> Any:
        from sklearn.svm import SVC

        weight: dict | str | None
        if isinstance(self.class_weight, dict):
            unknown = set(self.class_weight) - set(self.classes_.tolist())
            if unknown:
                raise ValueError(f"class_weight names unknown classes: {sorted(map(str, unknown))}")
            weight = {i: float(self.class_weight.get(c, 1.0)) for i, c in enumerate(self.classes_.tolist())}
        else:
            weight = self.class_weight
        return SVC(kernel="rbf", C=self.C, gamma=gamma, class_weight=weight, tol=self.tol)

    @staticmethod
    def _arrays_from_svc(svc: Any, n_classes: int) -> dict[str, np.ndarray]:
        dual = np.array(svc.dual_coef_, dtype=np.float64)
        intercept = np.array(svc.intercept_, dtype=np.float64)
        if n_classes == 2:  # scikit-learn flips the binary sign; keep libsvm's for every k
            dual, intercept = -dual, -intercept
        return {
            "support_vectors": np.array(svc.support_vectors_, dtype=np.float64),
            "n_support": np.array(svc.n_support_, dtype=np.int64),
            "dual_coef": dual,
            "intercept": intercept,
        }

    def fit(self, X: Any, y: Any, groups: Any = None) -> LogEuclideanSVC:
        """Fit on vectors ``X`` (n, n_features) and labels ``y`` (n,). Returns self.

        ``groups`` (n,), optional: the physical object (or scene) of each sample. With groups,
        the probability cross-validation keeps each group on one side of every split, so the
        Platt sigmoids are fitted on decision values of objects the fold's model has not seen
        (otherwise near-duplicate views make them overconfident on new objects)."""
        X, y = validate_data(self, X, y, dtype=np.float64)
        X = self._weighted(X)
        check_classification_targets(y)
        self.classes_, y_enc = np.unique(y, return_inverse=True)
        n_classes = len(self.classes_)
        if n_classes < 2:
            raise ValueError(f"The number of classes has to be greater than one; got {n_classes} class")
        if not isinstance(self.C, numbers.Real) or not self.C > 0:
            raise ValueError(f"C must be a positive float, not {self.C!r}")
        self.gamma_ = self._resolve_gamma(X)
        svc = self._svc(self.gamma_, n_classes).fit(X, y_enc)
        arrays = self._arrays_from_svc(svc, n_classes)
        self.support_vectors_ = arrays["support_vectors"]
        self.n_support_ = arrays["n_support"]
        self.dual_coef_ = arrays["dual_coef"]
        self.intercept_ = arrays["intercept"]
        if self.probability:
            self.prob_a_, self.prob_b_ = self._fit_sigmoids(X, y_enc, n_classes, groups)
        return self

    def _probability_folds(self, X: np.ndarray, y_enc: np.ndarray, n_classes: int, groups: Any) -> list[Any]:
        """Splits for the sigmoids' cross-validation: grouped and stratified when ``groups``
        allow at least 2 folds with every class in every training part, else stratified."""
        from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

        counts = np.bincount(y_enc, minlength=n_classes)
        if groups is not None:
            groups = np.asarray(groups)
            if groups.shape != (len(X),):
                raise ValueError(f"groups must have shape ({len(X)},), got {groups.shape}")
            per_class = [len(np.unique(groups[y_enc == c])) for c in range(n_classes)]
            n_splits = int(min(self.probability_cv, min(per_class)))
            if n_splits >= 2:
                folds = StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=self.random_state)
                splits = list(folds.split(X, y_enc, groups))
                if all(len(np.unique(y_enc[train])) == n_classes for train, _ in splits):
                    self.probability_grouped_ = True
                    return splits
        n_splits = int(min(self.probability_cv, counts.min()))
        if n_splits < 2:
            raise ValueError(
                "probability calibration needs at least 2 samples of every class "
                f"(smallest class has {counts.min()}); use probability=False"
            )
        self.probability_grouped_ = False
        return list(StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=self.random_state).split(X, y_enc))

    def _fit_sigmoids(
        self, X: np.ndarray, y_enc: np.ndarray, n_classes: int, groups: Any = None
    ) -> tuple[np.ndarray, np.ndarray]:
        decision = np.zeros((len(X), len(class_pairs(n_classes))))
        for train, test in self._probability_folds(X, y_enc, n_classes, groups):
            svc = self._svc(self.gamma_, n_classes).fit(X[train], y_enc[train])
            arrays = self._arrays_from_svc(svc, n_classes)
            decision[test] = ovo_decision(
                X[test], arrays["support_vectors"], arrays["n_support"], arrays["dual_coef"],
                arrays["intercept"], self.gamma_,
            )
        prob_a = np.zeros(decision.shape[1])
        prob_b = np.zeros(decision.shape[1])
        for p, (i, j) in enumerate(class_pairs(n_classes)):
            rows = (y_enc == i) | (y_enc == j)
            prob_a[p], prob_b[p] = sigmoid_fit(decision[rows, p], y_enc[rows] == i)
        return prob_a, prob_b

    # -- prediction (the rest is LogEuclideanSVM's) ------------------------------------------
    def _checked(self, X: Any) -> np.ndarray:
        """scikit-learn's own ``validate_data`` (feature names included) for input that is not
        already a clean float64 array."""
        return validate_data(self, X, dtype=np.float64, reset=False)

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.input_tags.sparse = False
        return tags


DEFAULT_BLOCK_WEIGHTS = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0)
# The weights searched for the one-number block of --support-height: its log height varies
# less than a covariance block's 6-21 numbers, and cross-validation on the study's training
# views rose up to w = 3-10 (docs/classification.md), so the grid reaches higher.
SUPPORT_HEIGHT_BLOCK_WEIGHTS = (0.0, 0.1, 0.3, 1.0, 3.0, 10.0)


def grid_search(
    X: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray | None = None,
    *,
    C_grid: tuple[float, ...] | list[float] | None = None,
    gamma_grid: tuple[float, ...] | list[float] | None = None,
    gamma_factors: tuple[float, ...] | list[float] | None = None,
    cv: int | str = 5,
    scoring: str = "accuracy",
    class_weight: dict | str | None = None,
    probability: bool = True,
    random_state: int | None = 0,
    block_sizes: tuple[int, ...] | None = None,
    block_weight_grid: tuple[float, ...] | list[float] | None = None,
    probability_groups: np.ndarray | None = None,
    selection: str = "best",
) -> tuple[LogEuclideanSVC, dict[str, Any]]:
    """Choose C and gamma (and the block weight) by cross-validated grid search, then refit
    on all data.

    Parameters
    ----------
    X : ndarray, shape (n, n_features); y : ndarray, shape (n,)
    groups : ndarray, shape (n,), optional
        Physical object, instance or scene of each sample. With groups, folds never split a
        group (``GroupKFold``, or ``LeaveOneGroupOut`` when ``cv="logo"``); without,
        stratified k-fold. Groups matter: the same physical object seen twice is not
        independent data.
    C_grid, gamma_grid : sequences of positive floats
        Default C in 0.1..1000 and gamma = the data's scale gamma times 1/16..16 (the scale of
        the weighted vectors, for each block weight).
    gamma_factors : sequence of positive floats, optional
        Instead of ``gamma_grid``: gammas as multiples of that scale gamma (default
        :data:`DEFAULT_GAMMA_FACTORS`).
    cv : int or "logo"
    scoring : a scikit-learn scorer name ("accuracy", "balanced_accuracy", "f1_macro", ...)
    block_sizes : columns per descriptor block (several blocks: the block weight is searched
        too, over ``block_weight_grid``, default :data:`DEFAULT_BLOCK_WEIGHTS`)
    probability_groups : ndarray, shape (n,), optional
        Groups for the final model's probability cross-validation (default ``groups``).
    selection : "best" or "one-se"
        "best": the setting with the highest mean score (ties: the first in grid order).
        "one-se": the simplest setting whose mean score is within one standard error (over
        the splits) of the best -- smallest block weight, then smallest C, then smallest gamma
        (the "one-standard-error rule", Hastie, Tibshirani & Friedman, ESL 7.10): with a few
        objects per class the best score is mostly noise, and the simpler setting generalises.

    Returns
    -------
    (fitted LogEuclideanSVC with the chosen values, report dict with the search space,
    the protocol, every mean/std score, and the chosen values)
    """
    from sklearn.model_selection import (
        GridSearchCV,
        LeaveOneGroupOut,
        StratifiedGroupKFold,
        StratifiedKFold,
    )

    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y)
    blocks = None if block_sizes is None or len(block_sizes) < 2 else tuple(int(b) for b in block_sizes)
    weights = [1.0] if blocks is None else [float(w) for w in (
        block_weight_grid if block_weight_grid is not None else DEFAULT_BLOCK_WEIGHTS)]
    if not weights or min(weights) < 0:
        raise ValueError("block weights must be a non-empty list of numbers >= 0")
    c_values = [float(c) for c in (C_grid if C_grid is not None else DEFAULT_C_GRID)]
    grids: list[dict[str, Any]] = []
    gamma_by_weight: dict[float, list[float]] = {}
    scales: dict[float, float] = {}
    if gamma_grid is not None and gamma_factors is not None:
        raise ValueError("give gamma values or multiples of the scale gamma, not both")
    factors = [float(f) for f in (gamma_factors if gamma_factors is not None else DEFAULT_GAMMA_FACTORS)]
    for w in weights:
        Xw = X if blocks is None else X * block_column_weights(blocks, w, X.shape[1])
        scales[w] = scale_gamma(Xw)
        gamma_by_weight[w] = (
            [float(g) for g in gamma_grid] if gamma_grid is not None
            else [scales[w] * f for f in factors])
        grid: dict[str, Any] = {"C": c_values, "gamma": gamma_by_weight[w]}
        if blocks is not None:
            grid["block_weight"] = [w]
        grids.append(grid)
    all_gammas = [g for gs in gamma_by_weight.values() for g in gs]
    if not c_values or not all_gammas or min(c_values) <= 0 or min(all_gammas) <= 0:
        raise ValueError("C and gamma grids must be non-empty lists of positive numbers")
    _, counts = np.unique(y, return_counts=True)
    if groups is not None:
        groups = np.asarray(groups)
        n_groups = len(np.unique(groups))
        if n_groups < 2:
            raise ValueError("cross-validation by group needs at least two groups")
        if cv == "logo":
            splitter: Any = LeaveOneGroupOut()
            protocol = {"kind": "leave-one-group-out", "n_splits": n_groups}
        else:
            n_splits = min(int(cv), n_groups)
            splitter = StratifiedGroupKFold(n_splits=n_splits)
            protocol = {"kind": "group-k-fold", "n_splits": n_splits}
    else:
        if cv == "logo":
            raise ValueError('cv="logo" needs groups')
        n_splits = int(min(int(cv), counts.min()))
        if n_splits < 2:
            raise ValueError("cross-validation needs at least 2 samples of every class")
        splitter = StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=random_state)
        protocol = {"kind": "stratified-k-fold", "n_splits": n_splits}
    # a split whose training part lacks a class cannot be fitted (few groups of a class)
    splits = [(a, b) for a, b in splitter.split(X, y, groups) if len(np.unique(y[a])) >= 2]
    if not splits:
        raise ValueError("no cross-validation split leaves every class in its training part "
                         "(too few groups or samples of a class)")
    protocol["n_splits"] = len(splits)
    search = GridSearchCV(
        LogEuclideanSVC(class_weight=class_weight, probability=False, block_sizes=blocks),
        grids,
        scoring=scoring,
        cv=splits,
        refit=False,
        error_score="raise",
    )
    search.fit(X, y)
    res = search.cv_results_
    results = []
    for i, params in enumerate(res["params"]):
        row = {
            "C": float(params["C"]),
            "gamma": float(params["gamma"]),
            "mean_score": float(res["mean_test_score"][i]),
            "std_score": float(res["std_test_score"][i]),
        }
        if blocks is not None:
            row["block_weight"] = float(params["block_weight"])
        results.append(row)
    if selection not in ("best", "one-se"):
        raise ValueError(f"selection must be 'best' or 'one-se', not {selection!r}")
    best = dict(search.best_params_)
    if selection == "one-se":
        means = np.asarray(res["mean_test_score"], dtype=np.float64)
        top = int(np.argmax(means))
        se = float(res["std_test_score"][top]) / np.sqrt(len(splits))
        near = [i for i in range(len(means)) if means[i] >= means[top] - se]
        simplest = min(near, key=lambda i: (float(res["params"][i].get("block_weight", 1.0)),
                                            float(res["params"][i]["C"]), float(res["params"][i]["gamma"])))
        best = dict(res["params"][simplest])
    chosen_w = float(best.get("block_weight", 1.0))
    model = LogEuclideanSVC(
        C=float(best["C"]),
        gamma=float(best["gamma"]),
        class_weight=class_weight,
        probability=probability,
        random_state=random_state,
        block_sizes=blocks,
        block_weight=chosen_w,
    ).fit(X, y, groups=probability_groups if probability_groups is not None else groups)
    best_params: dict[str, float] = {"C": float(best["C"]), "gamma": float(best["gamma"])}
    space: dict[str, Any] = {"C": c_values}
    if blocks is None:
        space.update({"gamma": gamma_by_weight[1.0], "gamma_scale": scales[1.0]})
    else:
        best_params["block_weight"] = chosen_w
        space.update({"block_sizes": list(blocks), "block_weight": weights,
                      "gamma": {str(w): g for w, g in gamma_by_weight.items()},
                      "gamma_scale": {str(w): v for w, v in scales.items()}})
    gammas = gamma_by_weight[chosen_w]
    report = {
        "search_space": space,
        "protocol": protocol,
        "scoring": scoring,
        "results": results,
        "best_params": best_params,
        "best_score": float(search.best_score_),
        "selection": selection,
        "chosen_score": float(res["mean_test_score"][[dict(q) for q in res["params"]].index(best)]),
        # A choice on the edge of the grid suggests the best value may lie outside it.
        "at_grid_edge": {
            "C": len(c_values) > 1 and float(best["C"]) in (min(c_values), max(c_values)),
            "gamma": len(gammas) > 1 and float(best["gamma"]) in (min(gammas), max(gammas)),
        },
        "n_samples": int(len(y)),
    }
    return model, report

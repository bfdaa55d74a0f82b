"""The fitted classifier, in numpy alone: what a model file loads into.

:class:`LogEuclideanSVM` holds an RBF SVM on log-Euclidean covariance vectors as plain arrays
(support vectors, dual coefficients, intercepts, Platt sigmoids) with the parameters it was
fitted with, and predicts from them: libsvm's one-vs-one decision values, its pairwise votes,
and its probabilities (Platt sigmoids, then pairwise coupling). Training is
:class:`occlusion_cli.learn.estimator.LogEuclideanSVC`, the scikit-learn estimator that is this
class with ``fit``. A model file (:mod:`.modelfile`) loads into this class, so a process that
loads a model and classifies (``occlude classify``, a batch worker) imports neither
scikit-learn (1.1 s of start-up here, with the scipy.stats it pulls in) nor, for the kernel's
distances, scipy.spatial (0.5 s). scikit-learn is imported only to check input that is not
already a clean float64 array, and to raise its ``NotFittedError``.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np


def class_pairs(n_classes: int) -> list[tuple[int, int]]:
    """libsvm's one-vs-one pair order: (0, 1), (0, 2), ..., (1, 2), ..."""
    return [(i, j) for i in range(n_classes) for j in range(i + 1, n_classes)]


def block_column_weights(block_sizes: tuple[int, ...] | list[int], block_weight: float, n_features: int) -> np.ndarray:
    """sqrt of the weight of every column: 1 for the first block's, ``sqrt(block_weight)`` for
    the others'; shape (n_features,). Raises ValueError when the sizes do not add up."""
    sizes = [int(b) for b in block_sizes]
    if not sizes or min(sizes) < 1 or sum(sizes) != n_features:
        raise ValueError(f"block_sizes {list(block_sizes)} do not add up to the {n_features} features")
    if not (isinstance(block_weight, numbers.Real) and np.isfinite(block_weight) and block_weight >= 0):
        raise ValueError(f"block_weight must be a number >= 0, not {block_weight!r}")
    weights = np.full(n_features, np.sqrt(float(block_weight)))
    weights[: sizes[0]] = 1.0
    return weights


def squared_distances(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances (len(X), len(Y)), each summed over the coordinates in order
    (scipy's ``cdist(X, Y, "sqeuclidean")`` bit for bit): compiled when the kernels are built,
    else one numpy pass per coordinate, the same sums in the same order."""
    from occlusion_cli import _kernels

    if _kernels.available():
        return _kernels.squared_distances(X, Y)
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    out = np.zeros((len(X), len(Y)))
    for k in range(X.shape[1]):
        diff = X[:, k, None] - Y[None, :, k]
        out += diff * diff
    return out


def rbf_kernel_sq(X: np.ndarray, Y: np.ndarray, gamma: float) -> np.ndarray:
    """``exp(-gamma ||x - y||^2)``, shape (len(X), len(Y)); differences taken exactly."""
    return np.exp(-gamma * squared_distances(X, Y))


def sigmoid_predict(decision: np.ndarray, a: float | np.ndarray, b: float | np.ndarray) -> np.ndarray:
    """1 / (1 + exp(a f + b)), computed without overflow; shape of ``decision``."""
    z = np.asarray(decision, dtype=np.float64) * a + b
    e = np.exp(-np.abs(z))
    return np.where(z >= 0, e / (1.0 + e), 1.0 / (1.0 + e))


def pairwise_coupling(r: np.ndarray, n_classes: int) -> np.ndarray:
    """Class probabilities from pairwise ones (Wu, Lin & Weng 2004, method 2, as in libsvm).

    ``r``: shape (n, n_pairs), r[:, p] = P(class i | i or j) for pair p = (i, j) in
    :func:`class_pairs` order. Returns shape (n, n_classes), rows summing to 1.

    libsvm's iteration with its sums in its order, compiled (occlusion_cli/_kernels/native.c;
    the numpy version before it summed through BLAS, whose order depends on the build, so its
    last bits did too), or :func:`pairwise_coupling_reference` (the same numbers, in Python)
    when the kernels are not built.
    """
    from occlusion_cli import _kernels

    r = np.asarray(r, dtype=np.float64)
    if n_classes >= 2 and _kernels.available():
        return _kernels.pairwise_coupling(r, n_classes)
    return pairwise_coupling_reference(r, n_classes)


def pairwise_coupling_reference(r: np.ndarray, n_classes: int) -> np.ndarray:
    """:func:`pairwise_coupling` written out as libsvm's ``multiclass_probability`` (svm.cpp),
    one float operation at a time in its order (Python floats are IEEE doubles, so the compiled
    kernel gives the same bits)."""
    k = n_classes  # two classes go through the same iteration, as in libsvm
    pairs = class_pairs(k)
    out = np.empty((len(r), k))
    for s, row in enumerate(np.asarray(r, dtype=np.float64).tolist()):
        R = [[0.0] * k for _ in range(k)]
        for (i, j), value in zip(pairs, row, strict=True):
            R[i][j] = value
            R[j][i] = 1.0 - value
        Q = [[0.0] * k for _ in range(k)]
        for t in range(k):
            for j in range(t):
                Q[t][t] += R[j][t] * R[j][t]
                Q[t][j] = Q[j][t]
            for j in range(t + 1, k):
                Q[t][t] += R[j][t] * R[j][t]
                Q[t][j] = -R[j][t] * R[t][j]
        p = [1.0 / k] * k
        Qp = [0.0] * k
        for _ in range(max(100, k)):
            pQp = 0.0
            for t in range(k):
                Qp[t] = 0.0
                for j in range(k):
                    Qp[t] += Q[t][j] * p[j]
                pQp += p[t] * Qp[t]
            if max(abs(Qp[t] - pQp) for t in range(k)) < 0.005 / k:
                break
            for t in range(k):
                diff = (-Qp[t] + pQp) / Q[t][t]
                p[t] += diff
                pQp = (pQp + diff * (diff * Q[t][t] + 2 * Qp[t])) / (1 + diff) / (1 + diff)
                for j in range(k):
                    Qp[j] = (Qp[j] + diff * Q[t][j]) / (1 + diff)
                    p[j] /= 1 + diff
        out[s] = p
    return out


class LogEuclideanSVM:
    """RBF support-vector classifier on log-Euclidean covariance vectors, fitted: prediction only
    (:class:`~occlusion_cli.learn.estimator.LogEuclideanSVC` fits it).

    Parameters
    ----------
    C : float, default 1.0
        Soft-margin penalty.
    gamma : float or "scale", default "scale"
        RBF width in ``exp(-gamma ||v1 - v2||^2)`` = ``exp(-gamma ||log C1 - log C2||_F^2)``;
        "scale" means 1 / (n_features * X.var()) of the training vectors.
    class_weight : dict, "balanced" or None
        Per-class multipliers of C (keys are class labels), for imbalanced data.
    probability : bool, default True
        Fit Platt sigmoids so that :meth:`predict_proba` works (costs ``probability_cv``
        extra fits).
    probability_cv : int, default 5
        Folds of the internal stratified cross-validation for the sigmoids (fewer if a class
        has fewer samples).
    tol : float, default 1e-3
        libsvm stopping tolerance.
    random_state : int or None, default 0
        Seeds the folds of the probability cross-validation.
    block_sizes : tuple of int or None, default None
        Columns per descriptor block (``DescriptorConfig.block_lengths``), when the vectors are
        several descriptors concatenated; None is one block.
    block_weight : float, default 1.0
        Weight of every block after the first in the squared distance, so the kernel is
        ``exp(-gamma (d_1^2 + w (d_2^2 + ...)))``: a product of the paper's kernels, one per
        block. 0 ignores the later blocks. The vectors are scaled by ``sqrt(w)`` before libsvm
        sees them (the support vectors are kept scaled).

    Attributes (after fit)
    ----------------------
    classes_ : ndarray, shape (n_classes,)
    gamma_ : float
    support_vectors_ : ndarray, shape (n_sv, n_features)
    n_support_ : ndarray of int, shape (n_classes,), support vectors per class (grouped in order)
    dual_coef_ : ndarray, shape (n_classes - 1, n_sv), libsvm's layout
    intercept_ : ndarray, shape (n_pairs,), libsvm's sign: pair (i, j) decides i when
        ``sum coef K + intercept > 0``
    prob_a_, prob_b_ : ndarray, shape (n_pairs,), Platt sigmoids (absent without probability)
    probability_grouped_ : bool, whether the sigmoids' cross-validation kept groups together
    n_features_in_ : int
    """

    # Fitted attributes, declared for type checkers only (set by LogEuclideanSVC.fit or by the
    # model file's loader, never by __init__).
    classes_: np.ndarray
    gamma_: float
    support_vectors_: np.ndarray
    n_support_: np.ndarray
    dual_coef_: np.ndarray
    intercept_: np.ndarray
    prob_a_: np.ndarray
    prob_b_: np.ndarray
    probability_grouped_: bool
    n_features_in_: int

    def __init__(
        self,
        C: float = 1.0,
        gamma: float | str = "scale",
        class_weight: dict | str | None = None,
        probability: bool = True,
        probability_cv: int = 5,
        tol: float = 1e-3,
        random_state: int | None = 0,
        block_sizes: tuple[int, ...] | None = None,
        block_weight: float = 1.0,
    ) -> None:
        self.C = C
        self.gamma = gamma
        self.class_weight = class_weight
        self.probability = probability
        self.probability_cv = probability_cv
        self.tol = tol
        self.random_state = random_state
        self.block_sizes = block_sizes
        self.block_weight = block_weight

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor's parameters by name, as scikit-learn's ``get_params`` gives them
        (``deep`` is accepted and changes nothing: no parameter is an estimator); the names are
        the constructor's, read from its signature as scikit-learn reads them."""
        import inspect

        names = [n for n in inspect.signature(LogEuclideanSVM.__init__).parameters if n != "self"]
        return {name: getattr(self, name) for name in names}

    def __sklearn_clone__(self) -> Any:
        """What ``sklearn.base.clone`` of this classifier gives: an unfitted
        :class:`~occlusion_cli.learn.estimator.LogEuclideanSVC` with the same parameters, so a
        model loaded from its file can be refitted, or cross-validated, like the estimator it
        was trained as. (``LogEuclideanSVC`` itself clones as every scikit-learn estimator.)"""
        from occlusion_cli.learn.estimator import LogEuclideanSVC

        return LogEuclideanSVC(**self.get_params())

    def _column_weights(self, n_features: int) -> np.ndarray | None:
        """sqrt of each column's weight, shape (n_features,), or None for unweighted vectors."""
        if self.block_sizes is None:
            return None
        return block_column_weights(self.block_sizes, self.block_weight, n_features)

    def _weighted(self, X: np.ndarray) -> np.ndarray:
        weights = self._column_weights(X.shape[1])
        return X if weights is None else X * weights

    # -- prediction ------------------------------------------------------------------------
    def decision_ovo(self, X: Any) -> np.ndarray:
        """Pairwise decision values, shape (n, n_pairs); > 0 favours the first class of the pair."""
        self._check_fitted()
        X = self._weighted(self._validated(X))
        return ovo_decision(X, self.support_vectors_, self.n_support_, self.dual_coef_, self.intercept_, self.gamma_)

    def _check_fitted(self) -> None:
        """scikit-learn's ``check_is_fitted(self, "support_vectors_")``, its error and message."""
        if not hasattr(self, "support_vectors_"):
            from sklearn.exceptions import NotFittedError

            raise NotFittedError(
                f"This {type(self).__name__} instance is not fitted yet. Call 'fit' with "
                "appropriate arguments before using this estimator."
            )

    def _validated(self, X: Any) -> np.ndarray:
        """``X`` as float64 (n, n_features_in_), checked as scikit-learn's ``validate_data(self,
        X, dtype=np.float64, reset=False)`` checks it. A float64 array that passes those checks
        (2-D, a sample or more, the fitted number of features, all finite, no feature names on
        either side) is returned as it is, as validate_data returns it, without the cost of
        scikit-learn's machinery (about half of a frame's prediction); any other input goes
        through :meth:`_checked`, which converts it or raises."""
        if (type(X) is np.ndarray and X.dtype == np.float64 and X.ndim == 2 and X.shape[0] >= 1
                and X.shape[1] == self.n_features_in_ and not hasattr(self, "feature_names_in_")
                and np.isfinite(X).all()):
            return X
        return self._checked(X)

    def _checked(self, X: Any) -> np.ndarray:
        """scikit-learn's ``check_array`` (imported only here, for input that is not already a
        clean float64 array) and the fitted width, with validate_data's messages."""
        from sklearn.utils.validation import check_array

        X = check_array(X, dtype=np.float64)
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} features, but {type(self).__name__} is expecting "
                             f"{self.n_features_in_} features as input.")
        return X

    def decision_function(self, X: Any) -> np.ndarray:
        """scikit-learn's convention: shape (n,) for two classes (> 0 means ``classes_[1]``),
        else (n, n_classes) one-vs-rest scores (votes plus a bounded confidence)."""
        dec = self.decision_ovo(X)
        k = len(self.classes_)
        if k == 2:
            return -dec[:, 0]
        votes = np.zeros((len(dec), k))
        conf = np.zeros((len(dec), k))
        for p, (i, j) in enumerate(class_pairs(k)):
            votes[:, i] += dec[:, p] > 0
            votes[:, j] += dec[:, p] <= 0
            conf[:, i] += dec[:, p]
            conf[:, j] -= dec[:, p]
        return votes + conf / (3 * (np.abs(conf) + 1))

    def predict(self, X: Any) -> np.ndarray:
        """Class labels by libsvm's pairwise vote (ties -> the lower class index); shape (n,)."""
        return self._voted(self.decision_ovo(X))

    def predict_proba(self, X: Any) -> np.ndarray:
        """Class probabilities, shape (n, n_classes), columns in ``classes_`` order."""
        self._check_probability()
        return self._probabilities(self.decision_ovo(X))

    def predict_with_proba(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` and :meth:`predict_proba` from one evaluation of the decision values
        (the kernel against every support vector is the cost of both): the same two arrays."""
        self._check_probability()
        dec = self.decision_ovo(X)
        return self._voted(dec), self._probabilities(dec)

    def _voted(self, dec: np.ndarray) -> np.ndarray:
        """libsvm's vote: pair (i, j) goes to i where its decision is > 0, else to j; the most
        votes win, ties to the lower class index (argmax). Counted for all pairs at once."""
        k = len(self.classes_)
        pairs = np.array(class_pairs(k), dtype=np.int64).reshape(-1, 2)
        votes = np.zeros((len(dec), k), dtype=np.int64)
        for side, won in ((0, dec > 0), (1, dec <= 0)):  # (a NaN decision votes for neither)
            votes += won.astype(np.int64) @ (pairs[:, side, None] == np.arange(k)).astype(np.int64)
        return self.classes_[np.argmax(votes, axis=1)]

    def _check_probability(self) -> None:
        self._check_fitted()
        if not hasattr(self, "prob_a_"):
            from sklearn.exceptions import NotFittedError

            raise NotFittedError("this model was fitted with probability=False")

    def _probabilities(self, dec: np.ndarray) -> np.ndarray:
        r = np.clip(sigmoid_predict(dec, self.prob_a_, self.prob_b_), 1e-7, 1 - 1e-7)
        return pairwise_coupling(r, len(self.classes_))

    def predict_log_proba(self, X: Any) -> np.ndarray:
        return np.log(self.predict_proba(X))


def ovo_decision(
    X: np.ndarray,
    support_vectors: np.ndarray,
    n_support: np.ndarray,
    dual_coef: np.ndarray,
    intercept: np.ndarray,
    gamma: float,
) -> np.ndarray:
    """libsvm's one-vs-one decision values from the model arrays; shape (n, n_pairs)."""
    K = rbf_kernel_sq(X, support_vectors, gamma)
    k = len(n_support)
    start = np.concatenate([[0], np.cumsum(n_support)])
    out = np.empty((len(X), len(class_pairs(k))))
    for p, (i, j) in enumerate(class_pairs(k)):
        si = slice(start[i], start[i + 1])
        sj = slice(start[j], start[j + 1])
        out[:, p] = K[:, si] @ dual_coef[j - 1, si] + K[:, sj] @ dual_coef[i, sj] + intercept[p]
    return out

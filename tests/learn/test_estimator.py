"""The log-Euclidean SVM: scikit-learn conventions, the paper's kernel, libsvm's decisions,
Platt probabilities and the grid search."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pyriemann.geometry.distance import distance_logeuclid
from sklearn.svm import SVC
from sklearn.utils.estimator_checks import parametrize_with_checks

from occlusion_cli import _kernels
from occlusion_cli.features.spd import expm_sym, log_euclidean_vectors, unvectorize
from occlusion_cli.learn.estimator import LogEuclideanSVC, grid_search, sigmoid_fit
from occlusion_cli.learn.svm import pairwise_coupling, pairwise_coupling_reference, sigmoid_predict


@parametrize_with_checks([LogEuclideanSVC()])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def spd_classes(n_per_class: int, n_classes: int, seed: int, d: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """SPD matrices (n, d, d) whose logs scatter around one mean per class."""
    rng = np.random.default_rng(seed)
    means = rng.normal(0, 1.0, size=(n_classes, d, d))
    mats, labels = [], []
    for c in range(n_classes):
        for _ in range(n_per_class):
            a = means[c] + 0.5 * rng.normal(size=(d, d))
            mats.append(expm_sym(0.5 * (a + a.T)))
            labels.append(f"class{c}")
    return np.asarray(mats), np.asarray(labels)


def test_kernel_is_exp_of_minus_gamma_log_euclidean_distance_squared():
    """Same decisions as an SVC on a precomputed kernel built from pyRiemann's distances."""
    mats, y = spd_classes(15, 3, seed=0)
    test_mats, _ = spd_classes(5, 3, seed=1)
    gamma = 0.05
    ours = LogEuclideanSVC(C=2.0, gamma=gamma, probability=False).fit(log_euclidean_vectors(mats), y)

    def gram(a, b):
        return np.exp(-gamma * np.array([[distance_logeuclid(p, q) ** 2 for q in b] for p in a]))

    ref = SVC(kernel="precomputed", C=2.0, decision_function_shape="ovo").fit(gram(mats, mats), y)
    assert np.allclose(ours.decision_ovo(log_euclidean_vectors(test_mats)), ref.decision_function(gram(test_mats, mats)),
                       atol=1e-7)
    assert (ours.predict(log_euclidean_vectors(test_mats)) == ref.predict(gram(test_mats, mats))).all()


@pytest.mark.parametrize("n_classes", [2, 3, 5])
def test_numpy_decisions_match_libsvm(n_classes):
    X = log_euclidean_vectors(spd_classes(20, n_classes, seed=n_classes)[0])
    y = np.repeat(np.arange(n_classes), 20)
    rng = np.random.default_rng(7)
    X_test = X + rng.normal(0, 0.5, X.shape)
    ours = LogEuclideanSVC(C=1.0, gamma=0.1, probability=False).fit(X, y)
    ref = SVC(C=1.0, gamma=0.1, decision_function_shape="ovo").fit(X, y)
    if n_classes == 2:
        assert np.allclose(ours.decision_function(X_test), ref.decision_function(X_test), atol=1e-10)
    else:
        assert np.allclose(ours.decision_ovo(X_test), ref.decision_function(X_test), atol=1e-10)
    assert (ours.predict(X_test) == ref.predict(X_test)).all()


@pytest.mark.parametrize("coupling", [pairwise_coupling, pairwise_coupling_reference])
@pytest.mark.parametrize("n_classes", [2, 4])
def test_sigmoid_and_coupling_reproduce_libsvm_probabilities(n_classes, coupling):
    """Given libsvm's own sigmoids (probA_, probB_), our coupling gives its probabilities."""
    X = log_euclidean_vectors(spd_classes(20, n_classes, seed=10 + n_classes)[0])
    y = np.repeat(np.arange(n_classes), 20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # SVC(probability=True) is deprecated in 1.9
        ref = SVC(C=1.0, gamma=0.1, probability=True, random_state=0, decision_function_shape="ovo").fit(X, y)
        prob_a, prob_b = ref.probA_, ref.probB_
        X_test = X[::3] + 0.3
        expected = ref.predict_proba(X_test)
    dec = ref.decision_function(X_test).reshape(len(X_test), -1)
    if n_classes == 2:
        dec = -dec  # scikit-learn flips the binary sign; libsvm's dec > 0 favours class 0
    r = np.clip(sigmoid_predict(dec, prob_a, prob_b), 1e-7, 1 - 1e-7)
    assert np.allclose(coupling(r, n_classes), expected, atol=1e-9)


@pytest.mark.skipif(not _kernels.available(), reason="compiled kernels not built")
@pytest.mark.parametrize("n_classes", [2, 3, 6, 9])
def test_compiled_coupling_is_libsvms_iteration_bit_for_bit(n_classes):
    """The compiled coupling gives the bits of libsvm's loop written out in Python floats, on
    pairwise probabilities anywhere in (0, 1), at the clip bounds, and on ones that disagree
    (pairs that cannot all hold: the iteration's hardest case)."""
    rng = np.random.default_rng(n_classes)
    n_pairs = n_classes * (n_classes - 1) // 2
    r = np.concatenate([
        rng.uniform(0, 1, (200, n_pairs)),
        rng.choice([1e-7, 1 - 1e-7, 0.5], (50, n_pairs)),
        np.clip(rng.normal(0.5, 0.4, (50, n_pairs)), 1e-7, 1 - 1e-7),
    ])
    out = _kernels.pairwise_coupling(r, n_classes)
    reference = pairwise_coupling_reference(r, n_classes)
    assert out.tobytes() == reference.tobytes()
    assert np.allclose(out.sum(axis=1), 1.0, atol=1e-9) and np.all(out >= 0)
    with pytest.raises(ValueError, match="shape"):
        _kernels.pairwise_coupling(r[:, :-1], n_classes)


def test_sigmoid_fit_recovers_a_known_sigmoid():
    rng = np.random.default_rng(3)
    f = rng.uniform(-4, 4, 20000)
    true_a, true_b = -1.5, 0.4
    positive = rng.uniform(size=f.size) < 1 / (1 + np.exp(true_a * f + true_b))
    a, b = sigmoid_fit(f, positive)
    assert a == pytest.approx(true_a, abs=0.08) and b == pytest.approx(true_b, abs=0.08)


def test_probabilities_are_calibrated_rows_and_reproducible():
    mats, y = spd_classes(25, 3, seed=4)
    X = log_euclidean_vectors(mats)
    m1 = LogEuclideanSVC(C=1.0, gamma=0.05, random_state=3).fit(X, y)
    m2 = LogEuclideanSVC(C=1.0, gamma=0.05, random_state=3).fit(X, y)
    P = m1.predict_proba(X)
    assert P.shape == (75, 3) and np.allclose(P.sum(axis=1), 1.0)
    assert np.array_equal(P, m2.predict_proba(X))
    # well separated classes: probability of the true class is high on average
    truth = np.searchsorted(m1.classes_, y)
    assert P[np.arange(75), truth].mean() > 0.8


def test_predict_with_proba_is_predict_and_predict_proba():
    """One evaluation of the decision values for both (classify_frame's call): the same arrays."""
    from sklearn.exceptions import NotFittedError

    mats, y = spd_classes(20, 3, seed=6)
    X = log_euclidean_vectors(mats)
    model = LogEuclideanSVC(C=0.5, gamma=0.2, random_state=1).fit(X, y)
    noisy = X + np.random.default_rng(2).normal(0, 0.5, X.shape)  # some votes and probabilities disagree
    labels, probabilities = model.predict_with_proba(noisy)
    assert np.array_equal(labels, model.predict(noisy))
    assert np.array_equal(probabilities, model.predict_proba(noisy))
    with pytest.raises(NotFittedError):
        LogEuclideanSVC(C=0.5, gamma=0.2, probability=False).fit(X, y).predict_with_proba(X)


def test_prediction_inputs_checked_as_scikit_learn_checks_them():
    """A clean float64 array skips validate_data (classify_frame's case); the decisions are
    those of the converted input, and bad input raises as validate_data raises."""
    from sklearn.utils.validation import validate_data

    X = log_euclidean_vectors(spd_classes(15, 3, seed=8)[0])
    y = np.repeat(np.arange(3), 15)
    model = LogEuclideanSVC(C=1.0, gamma=0.1, probability=False).fit(X, y)
    assert model._validated(X) is X
    np.testing.assert_array_equal(model._validated(X), validate_data(model, X, dtype=np.float64, reset=False))
    np.testing.assert_array_equal(model.decision_ovo(X.astype(np.float32)),
                                  model.decision_ovo(X.astype(np.float32).astype(np.float64)))
    np.testing.assert_array_equal(model.predict(X.tolist()), model.predict(X))
    for bad, message in ((np.where(np.eye(len(X), X.shape[1]) > 0, np.nan, X), "NaN"),
                         (X[:, :-1], "features"), (X[:0], "0 sample"), (X[0], "2D array")):
        with pytest.raises(ValueError, match=message):
            model.predict(bad)


@pytest.mark.parametrize("k", [2, 3, 6])
def test_votes_go_as_libsvm_counts_them_ties_to_the_lower_class(k):
    rng = np.random.default_rng(k)
    pairs = [(i, j) for i in range(k) for j in range(i + 1, k)]
    dec = rng.choice([-1.0, 0.0, 1.0, np.nan], (500, len(pairs)))  # zeros go to j, NaN to neither
    model = LogEuclideanSVC()
    model.classes_ = np.array([f"c{i}" for i in range(k)])
    votes = np.zeros((len(dec), k), dtype=int)
    for p, (i, j) in enumerate(pairs):
        votes[:, i] += dec[:, p] > 0
        votes[:, j] += dec[:, p] <= 0
    want = [f"c{int(np.flatnonzero(v == v.max())[0])}" for v in votes]
    assert model._voted(dec).tolist() == want


def test_class_weight_shifts_the_boundary_toward_the_light_class():
    rng = np.random.default_rng(5)
    X = np.r_[rng.normal(0, 1, (60, 3)), rng.normal(1.0, 1, (60, 3))]
    y = np.r_[["a"] * 60, ["b"] * 60]
    plain = LogEuclideanSVC(C=1.0, gamma=0.5, probability=False).fit(X, y)
    heavy_b = LogEuclideanSVC(C=1.0, gamma=0.5, probability=False, class_weight={"b": 10.0}).fit(X, y)
    grid = rng.normal(0.5, 1.5, (2000, 3))
    assert (heavy_b.predict(grid) == "b").mean() > (plain.predict(grid) == "b").mean()
    with pytest.raises(ValueError, match="unknown classes"):
        LogEuclideanSVC(class_weight={"c": 2.0}).fit(X, y)


def test_grid_search_reports_space_and_choice_and_respects_groups():
    mats, y = spd_classes(12, 2, seed=6)
    X = log_euclidean_vectors(mats)
    groups = np.tile(np.arange(6), 4)
    model, report = grid_search(X, y, groups, C_grid=[0.1, 10.0], gamma_grid=[0.001, 0.1], cv="logo")
    assert report["search_space"]["C"] == [0.1, 10.0]
    assert report["search_space"]["gamma"] == [0.001, 0.1]
    assert report["protocol"] == {"kind": "leave-one-group-out", "n_splits": 6}
    assert len(report["results"]) == 4
    best = max(report["results"], key=lambda r: r["mean_score"])
    assert report["best_score"] == pytest.approx(best["mean_score"])
    assert (model.C, model.gamma) == (report["best_params"]["C"], report["best_params"]["gamma"])
    assert hasattr(model, "prob_a_")
    assert report["at_grid_edge"] == {"C": True, "gamma": True}  # a 2 x 2 grid: every choice is an edge
    _, report2 = grid_search(X, y, cv=3)
    assert report2["protocol"]["kind"] == "stratified-k-fold" and len(report2["results"]) == 25
    # vectors are unvectorisable back to the symmetric logs (sanity of the inputs used here)
    assert unvectorize(X[0]).shape == (4, 4)


def test_one_se_rule_picks_the_simplest_setting_among_near_ties():
    """Two well-separated classes: many settings score 1.0 in cross-validation (with zero
    spread), and the one-standard-error rule takes the simplest of them: smallest block
    weight, then C, then gamma. On a harder set it never picks a setting scoring more than
    one standard error below the best."""
    rng = np.random.default_rng(4)
    X = np.r_[rng.normal(0, 0.3, (30, 9)), rng.normal(3, 0.3, (30, 9))]
    y = np.repeat(["a", "b"], 30)
    groups = np.repeat(np.arange(12), 5)
    model, rep = grid_search(X, y, groups, block_sizes=(3, 6), probability=False, selection="one-se",
                             C_grid=[0.1, 1.0, 10.0], block_weight_grid=[0.0, 0.5, 1.0])
    assert rep["selection"] == "one-se"
    assert rep["best_params"]["block_weight"] == 0.0 and rep["best_params"]["C"] == 0.1
    perfect = [r for r in rep["results"] if r["mean_score"] == 1.0]
    simplest = min(perfect, key=lambda r: (r["block_weight"], r["C"], r["gamma"]))
    assert rep["best_params"] == {k: simplest[k] for k in ("C", "gamma", "block_weight")}
    hard = np.r_[rng.normal(0, 1, (30, 9)), rng.normal(0.6, 1, (30, 9))]
    _, plain = grid_search(hard, y, groups, probability=False, selection="best")
    _, simple = grid_search(hard, y, groups, probability=False, selection="one-se")
    top = max(r["mean_score"] for r in plain["results"])
    spread = [r["std_score"] for r in plain["results"] if r["mean_score"] == top][0]
    assert simple["chosen_score"] >= top - spread / np.sqrt(plain["protocol"]["n_splits"]) - 1e-12
    with pytest.raises(ValueError, match="selection"):
        grid_search(hard, y, groups, selection="median")

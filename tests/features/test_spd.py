"""SPD maths against independent implementations (scipy.linalg.logm, pyRiemann) and hand values."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from pyriemann.geometry.distance import distance_logeuclid

from occlusion_cli.errors import DescriptorError
from occlusion_cli.features.spd import (
    dimension_from_length,
    expm_sym,
    log_euclidean_distance,
    log_euclidean_vectors,
    logm_spd,
    unvectorize,
    vectorize_log,
)


def random_spd(n: int, d: int, seed: int, spread: float = 3.0) -> np.ndarray:
    """SPD matrices with eigenvalues spread over ``spread`` decades (like real descriptors)."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(n, d, d)))
    w = 10.0 ** rng.uniform(-spread, 0, size=(n, d))
    return np.einsum("nij,nj,nkj->nik", q, w, q)


def test_logm_matches_scipy_on_a_few_matrices():
    mats = random_spd(5, 9, seed=1)
    ours = logm_spd(mats)
    for m, log_m in zip(mats, ours, strict=True):
        assert np.allclose(log_m, scipy.linalg.logm(m).real, atol=1e-9)


def test_logm_of_diagonal_is_elementwise_log_and_inverse_of_expm():
    diag = np.diag([1.0, np.e, 1e-4])
    assert np.allclose(logm_spd(diag), np.diag([0.0, 1.0, np.log(1e-4)]))
    sym = logm_spd(random_spd(4, 6, seed=2))
    assert np.allclose(logm_spd(expm_sym(sym)), sym, atol=1e-10)


def test_vectorisation_order_and_weights_by_hand():
    L = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 5.0], [3.0, 5.0, 6.0]])
    r2 = np.sqrt(2.0)
    assert np.allclose(vectorize_log(L), [1, 2 * r2, 3 * r2, 4, 5 * r2, 6])
    assert vectorize_log(random_spd(2, 9, 3)).shape == (2, 45)
    assert np.allclose(unvectorize(vectorize_log(L)), L)
    assert dimension_from_length(45) == 9
    with pytest.raises(ValueError):
        dimension_from_length(44)


def test_vector_distance_equals_pyriemann_log_euclidean_distance():
    a = random_spd(20, 9, seed=4)
    b = random_spd(20, 9, seed=5)
    va, vb = log_euclidean_vectors(a), log_euclidean_vectors(b)
    ours = np.linalg.norm(va - vb, axis=1)
    theirs = np.array([distance_logeuclid(x, y) for x, y in zip(a, b, strict=True)])
    assert np.allclose(ours, theirs, rtol=1e-9)
    assert np.allclose(log_euclidean_distance(a, b), theirs, rtol=1e-9)
    assert log_euclidean_distance(a[0], a[0]) == pytest.approx(0.0, abs=1e-12)


def test_not_spd_is_a_typed_error():
    with pytest.raises(DescriptorError, match="positive definite"):
        logm_spd(np.diag([1.0, 0.0, 1.0]))
    with pytest.raises(DescriptorError, match="NaN"):
        logm_spd(np.full((3, 3), np.nan))
    with pytest.raises(ValueError):
        logm_spd(np.zeros((2, 3, 4)))


def test_affine_invariant_distance_mean_and_tangent_space_match_pyriemann():
    from pyriemann.geometry.distance import distance_riemann
    from pyriemann.geometry.mean import mean_riemann
    from pyriemann.geometry.tangentspace import tangent_space

    from occlusion_cli.features.spd import (
        affine_invariant_distance,
        riemannian_mean,
        tangent_vectors,
    )

    covs = random_spd(12, 4, 0)
    d = affine_invariant_distance(covs[:3], covs)
    for i in range(3):
        for j in range(12):
            assert d[i, j] == pytest.approx(distance_riemann(covs[i], covs[j]), rel=1e-8, abs=1e-10)
    mean = riemannian_mean(covs)
    assert np.allclose(mean, mean_riemann(covs), rtol=1e-7, atol=1e-9)
    ours = tangent_vectors(covs, mean)
    theirs = tangent_space(covs, mean)  # pyRiemann: upper triangle, off-diagonals x sqrt(2)
    assert np.allclose(np.linalg.norm(ours[:, None] - ours[None], axis=-1),
                       np.linalg.norm(theirs[:, None] - theirs[None], axis=-1), rtol=1e-7)


def test_affine_invariance_makes_feature_units_irrelevant():
    """Rescaling features (metres to millimetres, 0-255 to 0-1) is a congruence W C W^T: the
    affine-invariant distance does not change, the log-Euclidean one does."""
    from occlusion_cli.features.spd import affine_invariant_distance, log_euclidean_distance

    covs = random_spd(2, 5, 1)
    w = np.diag([1000.0, 1000.0, 1.0, 1 / 255, 1.0])
    scaled = w @ covs @ w.T
    assert affine_invariant_distance(covs[:1], covs[1:])[0, 0] == pytest.approx(
        affine_invariant_distance(scaled[:1], scaled[1:])[0, 0], rel=1e-9)
    assert abs(log_euclidean_distance(covs[0], covs[1]) - log_euclidean_distance(scaled[0], scaled[1])) > 0.1

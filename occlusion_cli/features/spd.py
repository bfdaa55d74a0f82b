"""Maths on symmetric positive definite (SPD) matrices for covariance descriptors.

Pure, batched functions over stacks of matrices, shape ``(n, d, d)``:

- :func:`logm_spd` — the matrix logarithm through a symmetric eigendecomposition,
- :func:`vectorize_log` — the ``d (d + 1) / 2`` numbers of a symmetric matrix (upper triangle,
  row by row, off-diagonal entries times sqrt(2)), the order of CORE's ``.cov17`` files,
- :func:`log_euclidean_vectors` — both at once,
- :func:`log_euclidean_distance` — the paper's eq. (16), ``||log C1 - log C2||_F``.

The sqrt(2) weighting makes the plain Euclidean distance between two vectors equal the
Frobenius distance between the two logarithms, because every off-diagonal entry appears twice
in the full matrix. An ordinary RBF kernel on the vectors is therefore exactly the paper's
``exp(-gamma d^2(C1, C2))``.
"""

from __future__ import annotations

import numpy as np

from occlusion_cli.errors import DescriptorError

SQRT2 = float(np.sqrt(2.0))


def _as_stack(matrices: np.ndarray, name: str) -> tuple[np.ndarray, bool]:
    """Return ``matrices`` as float64 of shape (n, d, d) and whether the input was one matrix."""
    arr = np.asarray(matrices, dtype=np.float64)
    single = arr.ndim == 2
    if single:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1] != arr.shape[2]:
        raise ValueError(f"{name} must have shape (n, d, d) or (d, d), got {np.shape(matrices)}")
    return arr, single


def dimension_from_length(length: int) -> int:
    """The matrix size ``d`` whose vectorisation has ``length = d (d + 1) / 2`` numbers.

    Raises ValueError when ``length`` is not a triangular number.
    """
    d = int(round((np.sqrt(8 * length + 1) - 1) / 2))
    if d < 1 or d * (d + 1) // 2 != length:
        raise ValueError(f"{length} is not d(d+1)/2 for any matrix size d")
    return d


def logm_spd(matrices: np.ndarray) -> np.ndarray:
    """Matrix logarithm of SPD matrices by symmetric eigendecomposition.

    Parameters
    ----------
    matrices : ndarray, shape (n, d, d) or (d, d)
        Symmetric positive definite matrices (they are symmetrised first, so round-off
        asymmetry does not matter).

    Returns
    -------
    ndarray, same shape as ``matrices``
        ``V diag(log w) V^T`` for each ``C = V diag(w) V^T``; symmetric.

    Raises
    ------
    DescriptorError
        If a matrix is not finite or has an eigenvalue <= 0 (not SPD).
    """
    stack, single = _as_stack(matrices, "matrices")
    if not np.all(np.isfinite(stack)):
        raise DescriptorError("cannot take the logarithm of a matrix with NaN or inf entries")
    sym = 0.5 * (stack + np.swapaxes(stack, 1, 2))
    eigvals, eigvecs = np.linalg.eigh(sym)
    if np.any(eigvals <= 0.0):
        worst = int(np.argmin(eigvals.min(axis=1)))
        raise DescriptorError(
            f"matrix {worst} is not positive definite (smallest eigenvalue "
            f"{eigvals[worst].min():.3g}); regularise it before taking the logarithm"
        )
    logs = np.einsum("nij,nj,nkj->nik", eigvecs, np.log(eigvals), eigvecs)
    logs = 0.5 * (logs + np.swapaxes(logs, 1, 2))
    return logs[0] if single else logs


def expm_sym(matrices: np.ndarray) -> np.ndarray:
    """Matrix exponential of symmetric matrices (the inverse of :func:`logm_spd`).

    ``matrices``: ndarray, shape (n, d, d) or (d, d); returns SPD matrices of the same shape.
    """
    stack, single = _as_stack(matrices, "matrices")
    sym = 0.5 * (stack + np.swapaxes(stack, 1, 2))
    eigvals, eigvecs = np.linalg.eigh(sym)
    out = np.einsum("nij,nj,nkj->nik", eigvecs, np.exp(eigvals), eigvecs)
    return out[0] if single else out


def vectorize_log(symmetric: np.ndarray) -> np.ndarray:
    """The upper triangle of symmetric matrices, row by row, off-diagonals times sqrt(2).

    Parameters
    ----------
    symmetric : ndarray, shape (n, d, d) or (d, d)
        Symmetric matrices, typically ``log C``.

    Returns
    -------
    ndarray, shape (n, d (d + 1) / 2) or (d (d + 1) / 2,)
        For d = 9: 45 numbers ``L00, sqrt2 L01, ..., sqrt2 L08, L11, sqrt2 L12, ..., L88`` —
        the same order as CORE's ``.cov17`` files. Euclidean distances between these vectors
        equal Frobenius distances between the matrices.
    """
    stack, single = _as_stack(symmetric, "symmetric")
    d = stack.shape[1]
    rows, cols = np.triu_indices(d)  # row-major order: (0,0), (0,1), ..., (0,d-1), (1,1), ...
    weights = np.where(rows == cols, 1.0, SQRT2)
    vectors = stack[:, rows, cols] * weights
    return vectors[0] if single else vectors


def unvectorize(vectors: np.ndarray) -> np.ndarray:
    """Inverse of :func:`vectorize_log`: shape (n, d (d + 1) / 2) -> symmetric (n, d, d)."""
    arr = np.asarray(vectors, dtype=np.float64)
    single = arr.ndim == 1
    if single:
        arr = arr[None]
    if arr.ndim != 2:
        raise ValueError(f"vectors must have shape (n, m) or (m,), got {np.shape(vectors)}")
    d = dimension_from_length(arr.shape[1])
    rows, cols = np.triu_indices(d)
    weights = np.where(rows == cols, 1.0, SQRT2)
    out = np.zeros((len(arr), d, d))
    out[:, rows, cols] = arr / weights
    out[:, cols, rows] = arr / weights
    return out[0] if single else out


def log_euclidean_vectors(matrices: np.ndarray) -> np.ndarray:
    """``vectorize_log(logm_spd(matrices))``: shape (n, d, d) -> (n, d (d + 1) / 2).

    Raises :class:`DescriptorError` if a matrix is not SPD.
    """
    return vectorize_log(logm_spd(matrices))


def log_euclidean_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray | float:
    """The log-Euclidean distance ``||log A - log B||_F`` (paper eq. 16).

    Parameters
    ----------
    a, b : ndarray, shape (n, d, d) or (d, d)
        SPD matrices; a single matrix broadcasts against a stack.

    Returns
    -------
    ndarray, shape (n,), or a float when both are single matrices.
    """
    la = logm_spd(a)
    lb = logm_spd(b)
    diff = np.asarray(la) - np.asarray(lb)
    dist = np.sqrt(np.sum(diff * diff, axis=(-2, -1)))
    return float(dist) if np.ndim(dist) == 0 else dist


# -- other Riemannian treatments (compared in benchmarks/mosd_classification.py) -------------
def sqrtm_spd(matrices: np.ndarray, power: float = 0.5) -> np.ndarray:
    """``C^power`` of SPD matrices by eigendecomposition (power 0.5: square root, -0.5: inverse
    square root); shape (n, d, d) or (d, d)."""
    stack, single = _as_stack(matrices, "matrices")
    eigvals, eigvecs = np.linalg.eigh(0.5 * (stack + np.swapaxes(stack, 1, 2)))
    if np.any(eigvals <= 0.0):
        raise DescriptorError("a matrix is not positive definite")
    out = np.einsum("nij,nj,nkj->nik", eigvecs, eigvals**power, eigvecs)
    return out[0] if single else out


def affine_invariant_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Affine-invariant (Riemannian) distances ``||log(A^-1/2 B A^-1/2)||_F`` between every
    matrix of ``a`` (n, d, d) and every matrix of ``b`` (m, d, d): shape (n, m). Invariant to
    any congruence ``C -> W C W^T`` (so to every per-feature scaling: units do not matter)."""
    sa, _ = _as_stack(a, "a")
    sb, _ = _as_stack(b, "b")
    out = np.empty((len(sa), len(sb)))
    inv_roots = sqrtm_spd(sa, -0.5)
    for i, r in enumerate(inv_roots):
        whitened = np.einsum("ij,njk,kl->nil", r, sb, r)
        w = np.linalg.eigvalsh(0.5 * (whitened + np.swapaxes(whitened, 1, 2)))
        out[i] = np.sqrt(np.sum(np.log(w) ** 2, axis=1))
    return out


def riemannian_mean(matrices: np.ndarray, *, tol: float = 1e-10, max_iter: int = 100) -> np.ndarray:
    """The affine-invariant (Karcher) mean of SPD matrices (n, d, d): the fixed point of
    ``M <- M^1/2 expm(mean_i log(M^-1/2 C_i M^-1/2)) M^1/2``, started at the log-Euclidean mean."""
    stack, _ = _as_stack(matrices, "matrices")
    mean = expm_sym(np.mean(logm_spd(stack), axis=0))
    for _ in range(max_iter):
        root, inv_root = sqrtm_spd(mean, 0.5), sqrtm_spd(mean, -0.5)
        step = np.mean(logm_spd(np.einsum("ij,njk,kl->nil", inv_root, stack, inv_root)), axis=0)
        mean = root @ expm_sym(step) @ root
        mean = 0.5 * (mean + mean.T)
        if np.linalg.norm(step) < tol:
            break
    return mean


def tangent_vectors(matrices: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Tangent-space vectors at ``reference`` (d, d): ``vectorize_log(R^-1/2 C R^-1/2)``,
    shape (n, d (d + 1) / 2). At the Riemannian mean of a set, Euclidean distances between
    these approximate affine-invariant distances and are congruence-invariant (pyRiemann's
    ``tangent_space``)."""
    stack, _ = _as_stack(matrices, "matrices")
    inv_root = sqrtm_spd(reference, -0.5)
    return vectorize_log(logm_spd(np.einsum("ij,njk,kl->nil", inv_root, stack, inv_root)))

"""Numbering segments: any method's component ids to the labels a segmentation reports.

Its own module, without scipy, because every segmentation ends here, while only the exact
Euclidean clustering (:mod:`.euclidean`, which imports scipy's sparse graphs and k-d tree,
0.5 s) needs more.
"""

from __future__ import annotations

import numpy as np

from occlusion_cli import _kernels

__all__ = ["order_labels"]


def order_labels(
    components: np.ndarray, min_size: int = 1, max_size: int | None = None
) -> np.ndarray:
    """Number components by size (largest first, ties by smallest point index); drop sizes
    outside [min_size, max_size] as -1.

    ``components``: int (M,) component ids (any values >= 0; -1 entries stay -1). Returns
    int32 (M,).
    """
    comp = np.asarray(components, dtype=np.int64)
    if comp.ndim == 1 and _kernels.available():
        # the same numbering compiled: one pass over the points, one over those with an id
        # (a VGA frame's 307,200 ids cost numpy's passes and scattered minimum up to a ms)
        numbered = _kernels.order_labels(comp, min_size, max_size)
        if numbered is not None:
            return numbered
    labels = np.full(len(comp), -1, dtype=np.int32)
    valid = comp >= 0
    if not valid.any():
        return labels
    where = np.flatnonzero(valid)
    ids = comp[where]
    top = int(ids.max())
    if top < 4 * len(ids) + 1024:
        # small ids (a method's component numbers): counts, first points and ranks by table
        # lookup instead of a sort; the same values np.unique gives
        counts = np.bincount(ids, minlength=top + 1)
        uniq = np.flatnonzero(counts)
        sizes = counts[uniq]
        first = np.full(top + 1, len(comp), dtype=np.int64)
        np.minimum.at(first, ids, where)
        first_index = first[uniq]
        rank = np.zeros(top + 1, dtype=np.int64)
        rank[uniq] = np.arange(len(uniq))
        inverse = rank[ids]
    else:
        uniq, first_index, inverse, sizes = np.unique(
            ids, return_index=True, return_inverse=True, return_counts=True
        )
        first_index = where[first_index]
    keep = (sizes >= min_size) & (sizes <= (max_size if max_size is not None else sizes.max()))
    # Sort key: size descending, then smallest point index ascending.
    rank_order = np.lexsort((first_index, -sizes))
    new_id = np.full(len(uniq), -1, dtype=np.int64)
    kept_sorted = rank_order[keep[rank_order]]
    new_id[kept_sorted] = np.arange(len(kept_sorted))
    labels[where] = new_id[inverse].astype(np.int32)
    return labels

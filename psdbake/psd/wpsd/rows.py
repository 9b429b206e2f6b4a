"""Weight rows of weighted PSD: unique rows, how examples merge per row, per-row scales.

Helpers of :mod:`psdbake.psd.wpsd` (see its docstring for the math): finding the unique
skin-weight rows by hashing, the merge structure of examples a row cannot tell apart, the
per-row automatic sigma and the per-row falloff radii.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from psdbake.psd.falloff import own_radii

ROW_TOLERANCE = 1e-9
CHUNK_BYTES = 64 * 2**20


def unique_rows(
    weights: np.ndarray, tolerance: float = ROW_TOLERANCE
) -> tuple[np.ndarray, np.ndarray]:
    """Unique rows of ``weights`` (V, C) rounded to ``tolerance``: (rows (U, C), inverse (V,)).

    ``rows[inverse]`` equals the rounded weights. Rows are ordered by a hash, not
    lexicographically.
    """
    q = np.rint(weights / tolerance).astype(np.int64)
    rng = np.random.default_rng(0x5EED)
    mult = rng.integers(1, 2**62, size=q.shape[1], dtype=np.int64) | 1
    with np.errstate(over="ignore"):
        h = (q * mult).sum(axis=1)  # wraps modulo 2^64: a hash, verified below
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    rows_q = q[first]
    if not np.array_equal(rows_q[inverse], q):  # a hash collision: do it the slow way
        rows_q, inverse = np.unique(q, axis=0, return_inverse=True)
    return rows_q * tolerance, inverse.reshape(-1)


@dataclass(frozen=True)
class Structure:
    """How examples merge for rows with one support pattern: per example its group
    ``label`` (N,), the group representatives ``reps`` (K,), and ``share`` (N,) of the
    group's weight each example receives."""

    labels: np.ndarray
    reps: np.ndarray
    share: np.ndarray

    @property
    def merged(self) -> bool:
        return self.reps.shape[0] < self.labels.shape[0]


def merge_structure(d2_support: np.ndarray, tol2: float, rest_index: int | None) -> Structure:
    adjacency = d2_support <= tol2
    from scipy.sparse.csgraph import connected_components  # here: a PSD bake needs none

    _, labels = connected_components(adjacency, directed=False)
    # representatives: the first example of each group, groups numbered by first example
    _, reps, labels = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(reps)
    relabel = np.empty_like(order)
    relabel[order] = np.arange(order.size)
    labels = relabel[labels.reshape(-1)]
    reps = reps[order]
    sizes = np.bincount(labels, minlength=reps.size).astype(np.float64)
    share = 1.0 / sizes[labels]
    if rest_index is not None:
        group = labels == labels[rest_index]
        share[group] = 0.0
        share[rest_index] = 1.0
    reps = reps.copy()
    if rest_index is not None:  # rest represents its group, so rest stays exact
        reps[labels[rest_index]] = rest_index
    return Structure(labels.astype(np.int64), reps.astype(np.int64), share)


def structure_runs(struct_ids: np.ndarray) -> list[tuple[int, int]]:
    """[lo, hi) runs of equal structure id."""
    cuts = np.flatnonzero(np.diff(struct_ids)) + 1
    return list(zip(np.r_[0, cuts].tolist(), np.r_[cuts, struct_ids.size].tolist(), strict=True))


def row_auto_sigma(
    d2: np.ndarray,
    rows: np.ndarray,
    row_structure: np.ndarray,
    structures: Sequence[Structure],
) -> np.ndarray:
    """Per row: mean pairwise weighted distance between its distinguishable examples."""
    out = np.ones(rows.shape[0])
    for lo, hi in structure_runs(row_structure):
        reps = structures[int(row_structure[lo])].reps
        k = reps.size
        if k < 2:
            continue  # nothing to tell apart: Phi = [phi(0)], any scale works
        iu, ju = np.triu_indices(k, k=1)
        pair_d2 = d2[reps[iu], reps[ju]]  # (pairs, C)
        step = max(1, CHUNK_BYTES // (8 * pair_d2.shape[0]))
        for a in range(lo, hi, step):
            b = min(hi, a + step)
            out[a:b] = np.sqrt(rows[a:b] @ pair_d2.T).mean(axis=1)
    return out


def row_radii(
    d2: np.ndarray, rows: np.ndarray, tolerance: float, chunk_bytes: int = CHUNK_BYTES
) -> np.ndarray:
    """Per row and example: h_ik, the weighted distance to the nearest example the row can
    tell apart (> ``tolerance``), inf when none; (U, N)."""
    n = d2.shape[0]
    out = np.empty((rows.shape[0], n))
    step = max(1, chunk_bytes // (8 * n * n * 2))
    flat = d2.reshape(n * n, -1)
    for a in range(0, rows.shape[0], step):
        b = min(rows.shape[0], a + step)
        r = np.sqrt(np.maximum(rows[a:b] @ flat.T, 0.0)).reshape(b - a, n, n)
        out[a:b] = own_radii(r, tolerance)
    return out

"""Vertex groups of a mesh that a sculpt must keep together, and the seam averaging.

Cached per mesh (the bake reads one sculpt per example against the same mesh): the
bounding-box diagonal, and two groupings: by bind position (what a tool that welds
vertices merges) and by (bind position, skin joints, skin weights) (UV or normal seams:
coincident copies that skin alike and must stay coincident). :func:`close_seams`
averages a sculpt's copies the sculpt moved apart.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable

import numpy as np

from psdbake.bake.spec.rigging import BakeRig


def groups(rig: BakeRig) -> tuple[np.ndarray, np.ndarray]:
    """(first vertex of each distinct bind position in order (G,), group of each vertex
    (V,)), cached per mesh: welding and seams both need it."""
    return _cached(rig, "positions", lambda: _group_rows(rig.mesh.positions))


def diagonal(rig: BakeRig) -> float:
    """``rig.bbox_diagonal()`` (model units), cached per mesh: every sculpt's checks use it."""
    return float(_cached(rig, "diagonal", lambda: (np.array(rig.bbox_diagonal()), np.empty(0)))[0])


def seam_groups(rig: BakeRig) -> tuple[np.ndarray, np.ndarray]:
    """As :func:`groups` over (position, skin joints, skin weights): seam duplicates."""
    positions, (joints, weights) = rig.mesh.positions, rig.influences
    return _cached(rig, "seams", lambda: _group_rows(np.column_stack([positions, joints, weights])))


def _seam_rows(rig: BakeRig) -> tuple[np.ndarray, np.ndarray]:
    """(vertices in a seam group of two or more, in order (R,); their group's local id (R,)),
    cached per mesh: only these rows can move apart."""

    def make() -> tuple[np.ndarray, np.ndarray]:
        first, group = seam_groups(rig)
        rows = np.flatnonzero(np.bincount(group, minlength=len(first))[group] > 1)
        return rows, np.unique(group[rows], return_inverse=True)[1].reshape(-1)

    return _cached(rig, "seam_rows", make)


_CACHE: dict[tuple[int, str], tuple[weakref.ref, tuple[np.ndarray, np.ndarray]]] = {}
# The examples stage reads sculpts on worker threads: every look at _CACHE holds this lock
# (the sweep of dead entries would otherwise iterate while another thread inserts).
_LOCK = threading.Lock()


def _cached(
    rig: BakeRig, kind: str, make: Callable[[], tuple[np.ndarray, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray]:
    key = (id(rig.mesh), kind)
    with _LOCK:
        entry = _CACHE.get(key)
        if entry is not None and entry[0]() is rig.mesh:
            return entry[1]
    value = make()  # outside the lock: make() may look up another kind (seam_rows)
    with _LOCK:
        entry = _CACHE.get(key)
        if entry is not None and entry[0]() is rig.mesh:
            return entry[1]  # another thread made it meanwhile: every caller gets one value
        for dead in [k for k, (ref, _) in _CACHE.items() if ref() is None]:
            del _CACHE[dead]
        _CACHE[key] = (weakref.ref(rig.mesh), value)
    return value


def _group_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first row of each group of equal rows, in order of first occurrence (G,); group of
    each row (V,)): :func:`_group_rows_hashed`, or :func:`_group_rows_sorted` when a hash
    collision or a NaN leaves the answer to it (the same result either way)."""
    return _group_rows_hashed(rows) or _group_rows_sorted(rows)


#: odd 64-bit multiplier of the row hash (any odd constant works; this one mixes well)
_MIX = np.uint64(0x9E3779B97F4A7C15)


def _group_rows_hashed(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The groups of :func:`_group_rows_sorted` from one stable sort of a 64-bit hash of
    each row's bits (500k x 11 rows: 0.05 s against 0.65 s for ``np.unique(axis=0)``'s
    sort of structured rows). Rows equal as floats have equal bits once -0.0 is +0.0, so
    equal rows hash alike; rows of one hash are checked equal, else None. Rows are compared
    as float64, as :func:`_group_rows_sorted` gets them from the callers here (integers,
    such as joint indices, are exact in float64 below 2**53)."""
    x = np.asarray(rows, dtype=np.float64).reshape(len(rows), -1) + 0.0  # -0.0 -> +0.0
    bits = np.ascontiguousarray(x).view(np.uint64)
    h = np.zeros(len(x), dtype=np.uint64)
    for col in bits.T:
        h ^= col
        h *= _MIX
        h ^= h >> np.uint64(29)
    order = np.argsort(h, kind="stable")  # a run of equal hashes keeps row order
    hs = h[order]
    new = np.empty(len(x), dtype=bool)
    new[:1] = True
    np.not_equal(hs[1:], hs[:-1], out=new[1:])
    pair = np.flatnonzero(~new[1:])  # sorted row pair + 1 shares the hash of pair
    if not (x[order[pair + 1]] == x[order[pair]]).all():  # a collision, or NaN (never equal)
        return None
    run = np.cumsum(new) - 1  # group of each sorted row, in hash order
    first = order[new]  # each run's smallest row index (stable sort)
    by_first = np.argsort(first, kind="stable")
    rank = np.empty_like(by_first)
    rank[by_first] = np.arange(len(by_first))
    group = np.empty(len(x), dtype=rank.dtype)
    group[order] = rank[run]
    return first[by_first], group


def _group_rows_sorted(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference: ``np.unique(axis=0)`` (float equality per column), groups
    renumbered in order of first occurrence."""
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # groups in order of first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return first[order], rank[inverse.reshape(-1)]


def close_seams(
    sculpt: np.ndarray, rig: BakeRig, floor: float, name: str
) -> tuple[np.ndarray, list[str]]:
    """Average seam duplicates the sculpt moved apart (see the module docstring).

    Only vertices of seam groups with two or more members are read: a lone vertex is its
    group's mean, so it never moves. The means add the members in vertex order, as a
    bincount over the whole mesh would."""
    if rig.mesh.joints is None:
        return sculpt, []
    first, _ = seam_groups(rig)
    if len(first) == len(sculpt):
        return sculpt, []
    rows, local = _seam_rows(rig)
    n_local = int(local.max()) + 1 if local.size else 0
    part = np.asarray(sculpt[rows], dtype=np.float64)
    counts = np.bincount(local, minlength=n_local).astype(np.float64)
    sums = [np.bincount(local, part[:, k], n_local) for k in range(3)]
    mean = np.stack(sums, axis=1) / counts[:, None]
    spread = np.linalg.norm(part - mean[local], axis=1)
    moved = spread > floor
    if not moved.any():
        return sculpt, []
    note = (
        f"example {name!r}: the sculpt moves {int(moved.sum())} seam vertices (coincident, "
        f"same skin weights) apart, by up to {2 * spread.max():.3g}; they were averaged so "
        "the seams stay closed"
    )
    out = np.array(sculpt, dtype=np.float64)
    out[rows] = mean[local]
    return out, [note]

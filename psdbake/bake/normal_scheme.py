"""The normal-scheme detection's passes (:func:`psdbake.bake.normals.detect_normal_scheme`):
every recipe of ``CANDIDATES`` against the stored normals, with the welded recipes
computed only where welding changes anything.

Why that gives the bits of computing each welded recipe over the whole mesh: a welded
normal sums the contributions of every corner of its weld group, in increasing corner
order (the sparse incidence's row order). For a vertex alone in its group that is its own
corners in the same order, so its welded normal *is* its unwelded one, bit for bit. Only
the vertices of groups with several members (the seams) get their own sums, over just the
faces touching them, with the contributions already computed for the unwelded recipe and
the faces kept in their mesh order (so each row adds the same terms in the same order).
The comparison with the stored normals then runs on the whole (V, 3) array as before, so
every (max, mean) pair is the one the whole-mesh computation gives. Cost: three recipes'
passes over the mesh instead of six (the 500k tube, one thread, one run: 0.86 s against
3.2 s for the whole-mesh reference of ``tests/reference_normals.py``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from psdbake.bake.normal_area import Columns, _cross, _dot, compact, face_terms
from psdbake.bake.normals import NormalScheme, Weighting, shared_region

#: the weightings in the order they are computed
ORDER: tuple[Weighting, ...] = ("area", "uniform", "angle")
#: vertices per block (a block's faces, contributions and sums: a few MB)
VERTEX_BLOCK = 32768


def candidate_errors(
    p: NDArray[np.float64],
    tri: NDArray[np.int64],
    stored_unit: NDArray[np.float64],
    groups: NDArray[np.int64],
) -> dict[tuple[Weighting, bool], tuple[float, float]]:
    """(max, mean) angle in degrees between every candidate's normals and the unit
    ``stored_unit`` (V, 3), over the vertices where both are non-zero (NaN, NaN where
    there is none), keyed by (weighting, weld)."""
    valid_stored = np.any(stored_unit != 0, axis=1)
    stored = [stored_unit[:, k] for k in range(3)]  # views: memory held beside the bake
    counts = np.bincount(groups, minlength=int(groups.max()) + 1 if len(groups) else 0)
    seam = np.zeros(len(p), dtype=bool)
    seam[counts[groups] > 1] = True  # vertices sharing their weld group
    pos = [p[:, k] for k in range(3)]
    rows = _Rows(tri, len(p))
    results: dict[tuple[Weighting, bool], tuple[float, float]] = {}
    for weighting in ORDER:
        alone = rows.unit_normals(pos, weighting)
        results[(weighting, False)] = _errors(alone, stored, valid_stored)
        if seam.any():  # the unwelded normals are the welded ones off the seams
            _weld_seams(alone, p, tri, groups, seam, weighting)
            results[(weighting, True)] = _errors(alone, stored, valid_stored)
        else:  # no two vertices share a position: welding is the identity
            results[(weighting, True)] = results[(weighting, False)]
        del alone
    return results


class _Rows:
    """Each vertex's corners in increasing corner order (the sparse incidence's rows,
    :class:`psdbake.bake.normal_area._Scatter`): ``order`` the corners sorted by vertex
    (stable), ``starts`` (V + 1,) where each vertex's run begins."""

    def __init__(self, tri: NDArray[np.int64], n: int) -> None:
        self.tri = tri
        ids = tri.reshape(-1)
        order = np.argsort(ids, kind="stable")
        self.order = order.astype(np.int32) if len(order) < 2**31 else order
        self.starts = np.concatenate([[0], np.cumsum(np.bincount(ids, minlength=n))])
        self.n = n

    def unit_normals(self, pos: Columns, weighting: str) -> Columns:
        """The unwelded unit normal of every vertex, per axis, a block of vertices at a
        time: the block's faces' contributions, summed per vertex over its corners in
        order (a CSR product of the block's rows, the whole incidence's row terms)."""
        import scipy.sparse

        out = [np.zeros(self.n) for _ in range(3)]
        for v0 in range(0, self.n, VERTEX_BLOCK):
            v1 = min(v0 + VERTEX_BLOCK, self.n)
            a, b = int(self.starts[v0]), int(self.starts[v1])
            if a == b:
                continue
            corners = self.order[a:b]
            faces, local = compact(corners // 3)
            cols = local if weighting != "angle" else (corners % 3) * len(faces) + local
            width = len(faces) * (3 if weighting == "angle" else 1)
            terms = [np.empty(width) for _ in range(3)]
            face_terms(pos, [self.tri[faces, c] for c in range(3)], weighting, 0, len(faces), terms)
            block = scipy.sparse.csr_matrix(
                (np.ones(b - a), cols, self.starts[v0 : v1 + 1] - a), shape=(v1 - v0, width)
            )
            sums = [np.asarray(block @ t, dtype=np.float64) for t in terms]
            length = np.sqrt(_dot(sums, sums))
            ok = length > 0
            for o, x in zip(out, sums, strict=True):
                np.divide(x, length, out=o[v0:v1], where=ok)
        return out


def _weld_seams(
    normals: Columns,
    p: NDArray[np.float64],
    tri: NDArray[np.int64],
    groups: NDArray[np.int64],
    seam: NDArray[np.bool_],
    weighting: Weighting,
) -> None:
    """Overwrite the ``seam`` rows of the unwelded ``normals`` with their welded ones: the
    normals' region of the seam vertices (every face touching a group member, in mesh
    order, summed per group), whose base normals are the whole mesh's welded ones there."""
    region = shared_region(p, tri, seam, NormalScheme(weighting, True, 0, 0, True), groups)
    rows = np.flatnonzero(seam)
    if region is None:
        welded = [np.zeros(len(rows)) for _ in range(3)]
    else:  # a seam vertex in no face (and no member in one) is outside the region
        at = np.minimum(np.searchsorted(region.rows, rows), len(region.rows) - 1)
        found = region.rows[at] == rows
        before = [x[region.region.at] for x in region.region.before]
        welded = [np.where(found, x[at], 0.0) for x in before]
    for x, w in zip(normals, welded, strict=True):
        x[rows] = w


def _errors(n: Columns, stored: Columns, valid_stored: NDArray[np.bool_]) -> tuple[float, float]:
    """(max, mean) of atan2(|a x b|, a . b) in degrees over the rows where both are set.

    Per axis (``n`` and ``stored`` as columns), in the operation order of the (V, 3) form
    it replaced (``np.linalg.norm(c, axis=1)`` and ``np.sum(a * b, axis=1)`` add x, y,
    then z: :func:`psdbake.bake.normal_area._dot`), so the angles are its bits and so
    their max and mean (``tests/test_targets_speed.py``)."""
    parts = []
    for v0 in range(0, len(valid_stored), VERTEX_BLOCK):  # a few MB of temporaries
        rows = slice(v0, v0 + VERTEX_BLOCK)
        nb = [x[rows] for x in n]
        valid = ((nb[0] != 0) | (nb[1] != 0) | (nb[2] != 0)) & valid_stored[rows]
        a = [x[valid] for x in nb]
        b = [x[rows][valid] for x in stored]
        cross = _cross(a, b)
        parts.append(np.degrees(np.arctan2(np.sqrt(_dot(cross, cross)), _dot(a, b))))
    ang = np.concatenate(parts) if parts else np.zeros(0)
    if not len(ang):
        return (float("nan"), float("nan"))
    return (float(ang.max()), float(ang.mean()))  # over the whole array: its bits

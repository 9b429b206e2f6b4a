"""Normal sums over a mesh region: the sparse incidence (:class:`_Scatter`) and the
weighted vertex normals in structure-of-arrays form (:class:`Region`).

The hot loop of :func:`psdbake.bake.normals.normal_deltas_shared` and of the normal-scheme
detection: per target, the region's face normals ``(p1 - p0) x (p2 - p0)`` (twice the area
times the unit normal), weighted by area, corner angle or not at all, summed per normal id
through the region's sparse vertex-face incidence and normalised. Each coordinate is one
contiguous array, so every step is one pass over a contiguous row instead of strided
(n, 3) columns. The arithmetic is the (n, 3) path's term for term: the same products,
differences and sums in the same order (``np.einsum("ij,ij->i")`` adds a 3-vector dot as
x, z, then y, ``np.linalg.norm(axis=1)`` as x, y, z; a CSR product adds a row's terms one
after another from zero), so the normals are bit for bit the same
(``tests/test_bake_speed.py``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Columns = list[np.ndarray]  # three (n,) float64 arrays: x, y, z


class _Scatter:
    """Sum of per-corner (or, for face-constant weightings, per-face) vectors into ids, as a
    sparse (ids x faces) incidence product.

    The incidence rows list each id's corners in increasing corner order, and a CSR product
    adds a row's terms one after another from zero: exactly the order ``np.bincount`` adds
    them in, so the sums are bit for bit those of :func:`psdbake.bake.normals._scatter`.
    Built once per region, applied to every target; (F, 3) face contributions need no 3x
    repeat.
    """

    def __init__(self, corner_ids: NDArray[np.int64], n_ids: int, weighting: str) -> None:
        import scipy.sparse  # here: keeps ``import psdbake`` light

        ids = corner_ids.reshape(-1)
        order = np.argsort(ids, kind="stable")
        self.per_face = weighting != "angle"
        cols = order // 3 if self.per_face else order
        n_cols = corner_ids.shape[0] * (1 if self.per_face else 3)
        indptr = np.concatenate([[0], np.cumsum(np.bincount(ids, minlength=n_ids))])
        self.matrix = scipy.sparse.csr_matrix(
            (np.ones(len(ids)), cols.astype(np.int64), indptr), shape=(n_ids, n_cols)
        )

    def __call__(self, contrib: NDArray[np.float64]) -> NDArray[np.float64]:
        """(F * 3, 3) corner contributions in face-major order (or (F, 3) per face)."""
        if self.per_face and len(contrib) == 3 * self.matrix.shape[1]:
            contrib = contrib[::3]
        return np.asarray(self.matrix @ contrib, dtype=np.float64)


class Region:
    """A region's weighted vertex normals before and after each target's deltas.

    ``base`` (n, 3) the region's vertex positions (model units), ``corners`` (F, 3) local
    vertex indices of its faces, ``scatter`` its :class:`_Scatter` for ``weighting``
    ("area", "angle" or "uniform"), ``at`` (R,) the id of each output row.
    """

    def __init__(
        self,
        base: np.ndarray,
        corners: np.ndarray,
        scatter: _Scatter,
        at: np.ndarray,
        weighting: str,
    ) -> None:
        self.base = [np.ascontiguousarray(base[:, k], dtype=np.float64) for k in range(3)]
        self.corners = [np.ascontiguousarray(corners[:, c]) for c in range(3)]
        self.weighting = weighting
        self.matrix = scatter.matrix
        if weighting == "angle":
            # columns renumbered corner-major (c F + f) so each corner's contributions are
            # one contiguous block; every row keeps its terms in their old order
            import scipy.sparse

            m, n_faces = self.matrix, len(corners)
            cols = (m.indices % 3) * n_faces + m.indices // 3
            self.matrix = scipy.sparse.csr_matrix((m.data, cols, m.indptr), shape=m.shape)
        self.at = at
        self._before: Columns | None = None

    @property
    def before(self) -> Columns:
        """The base positions' unit normal per id."""
        if self._before is None:
            self._before = self.normals(self.base)
        return self._before

    def contributions(self, p: Columns) -> Columns:
        """Weighted face normals: per face ("area": the cross product, twice the area
        times the unit normal; "uniform": the unit normal) or, for "angle", per corner
        (corner-major, (3 F,) per axis)."""
        t0, t1, t2 = self.corners
        # each temporary is (F,) float64 per axis (8 MB per million faces): a list the
        # callee empties, so they are freed as soon as the last use is done
        p0 = [x[t0] for x in p]
        edges = [[x[t] - y for x, y in zip(p, p0, strict=True)] for t in (t1, t2)]
        del p0
        if self.weighting == "angle":
            return _angle_weighted(p, edges, t1, t2)
        cross = _cross(*edges)
        del edges
        if self.weighting == "area":
            return cross
        length = np.sqrt(_einsum_dot(cross, cross))  # "uniform"
        return [np.divide(c, length, out=np.zeros_like(c), where=length > 0) for c in cross]

    def unit_sums(self, contrib: Columns) -> Columns:
        """The contributions summed per id and normalised (zero where the sum is zero)."""
        sums = [np.asarray(self.matrix @ c, dtype=np.float64) for c in contrib]
        length = np.sqrt(_dot(sums, sums))
        ok = length > 0
        return [np.divide(s, length, out=np.zeros_like(s), where=ok) for s in sums]

    def normals(self, p: Columns) -> Columns:
        """Unit normal per id of the region at positions ``p``, dimensionless."""
        return self.unit_sums(self.contributions(p))

    def deltas(self, d: np.ndarray, min_delta: float) -> np.ndarray:
        """(R, 3) float64 normal deltas of the region's vertex deltas ``d`` (n, 3), rows
        whose largest component is under ``min_delta`` set to exactly 0."""
        after = self.normals([b + d[:, k].astype(np.float64) for k, b in enumerate(self.base)])
        delta = np.stack([(a - b)[self.at] for a, b in zip(after, self.before, strict=True)], 1)
        delta[np.max(np.abs(delta), axis=1) < min_delta] = 0.0
        return delta


def _angle_weighted(p: Columns, edges: list[Columns], t1: np.ndarray, t2: np.ndarray) -> Columns:
    """Per corner (corner-major, (3 F,) per axis): the unit face normal times the corner
    angle atan2(2 area, dot of the corner's two edges). ``edges`` [e1, e2] (emptied)."""
    e1, e2 = edges
    edges.clear()
    cross = _cross(e1, e2)
    length = np.sqrt(_einsum_dot(cross, cross))
    unit = [np.divide(c, length, out=np.zeros_like(c), where=length > 0) for c in cross]
    del cross
    e3 = [x[t2] - x[t1] for x in p]
    dots = (_einsum_dot(e1, e2), -_einsum_dot(e1, e3), _einsum_dot(e2, e3))
    del e1, e2, e3
    angles = [np.arctan2(length, d) for d in dots]
    del dots, length
    out = [np.empty(3 * len(u)) for u in unit]
    for o, u in zip(out, unit, strict=True):
        for c, a in enumerate(angles):
            np.multiply(u, a, out=o[c * len(u) : (c + 1) * len(u)])
    return out


def _cross(a: Columns, b: Columns) -> Columns:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a: Columns, b: Columns) -> np.ndarray:
    """The order of ``np.linalg.norm(v, axis=1)`` (a sum over the axis)."""
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]


def _einsum_dot(a: Columns, b: Columns) -> np.ndarray:
    """The order of ``np.einsum("ij,ij->i", a, b)`` on (n, 3) rows (measured: x, z, y)."""
    return (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]

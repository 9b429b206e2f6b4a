"""Normal sums over a mesh region: the sparse incidence (:class:`Scatter`) and the
weighted vertex normals in structure-of-arrays form (:class:`Region`).

The hot loop of :func:`psdbake.bake.targets.normals.normal_deltas_shared` and of the normal-scheme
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

from psdbake.bake.threads import ThreadBuffers

Columns = list[np.ndarray]  # three (n,) float64 arrays: x, y, z

#: faces per block of :meth:`Region.contributions` (its temporaries: ~30 x 256 KB; on two
#: threads 32768 measured best of 2048-131072: smaller blocks pay the GIL per call)
FACE_BLOCK = 32768


#: incidences of at most this many entries (a mesh of about 20k vertices) are summed with
#: numpy (:class:`RowSums`), larger ones by scipy.sparse's CSR product: about twice as fast
#: per call (measured: 14 against 26 ms at 3M entries), but its ~0.1 s import is more than a
#: mesh this size spends in them
NUMPY_ENTRIES = 1 << 17


class RowSums:
    """An all-ones (n_rows x n_cols) incidence without scipy: entry e adds ``x[cols[e]]``
    to row ``rows[e]`` (``rows`` nondecreasing). ``np.bincount`` adds a bin's weights one
    after another from +0.0 in input order, so a row's terms are added in entry order, as
    scipy's CSR product of the same entries adds them: the same bits."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> None:
        self.rows, self.indices, self.shape = rows, cols, shape

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        if x.ndim == 2:
            return np.stack([self @ x[:, k] for k in range(x.shape[1])], axis=1)
        sums = np.bincount(self.rows, weights=x[self.indices], minlength=self.shape[0])
        return sums.astype(np.float64, copy=False)  # (int64 when there is no entry)

    def renumbered(self, cols: np.ndarray) -> RowSums:
        return RowSums(self.rows, cols, self.shape)


def incidence(indptr: np.ndarray, cols: np.ndarray, shape: tuple[int, int], entries: int = 0):
    """The all-ones CSR matrix of ``indptr`` and ``cols``: a :class:`RowSums` when it has
    (or ``entries``, the whole incidence it is a block of, has) at most
    :data:`NUMPY_ENTRIES` entries, else scipy's (the same sums either way)."""
    if max(entries, len(cols)) <= NUMPY_ENTRIES:
        rows = np.repeat(np.arange(shape[0], dtype=np.intp), np.diff(indptr))
        return RowSums(rows, cols, shape)
    import scipy.sparse  # here: keeps ``import psdbake`` light

    return scipy.sparse.csr_matrix((np.ones(len(cols)), cols, indptr), shape=shape)


class Scatter:
    """Sum of per-corner (or, for face-constant weightings, per-face) vectors into ids, as a
    sparse (ids x faces) incidence product (:func:`incidence`).

    The incidence rows list each id's corners in increasing corner order, and a CSR product
    adds a row's terms one after another from zero: exactly the order ``np.bincount`` adds
    them in, so the sums are bit for bit those of :func:`psdbake.bake.targets.normals._scatter`.
    Built once per region, applied to every target; (F, 3) face contributions need no 3x
    repeat.
    """

    def __init__(self, corner_ids: NDArray[np.int64], n_ids: int, weighting: str) -> None:
        ids = corner_ids.reshape(-1)
        order = np.argsort(ids, kind="stable")
        self.per_face = weighting != "angle"
        cols = order // 3 if self.per_face else order
        n_cols = corner_ids.shape[0] * (1 if self.per_face else 3)
        indptr = np.concatenate([[0], np.cumsum(np.bincount(ids, minlength=n_ids))])
        self.matrix = incidence(indptr, cols.astype(np.int64), (n_ids, n_cols))

    def __call__(self, contrib: NDArray[np.float64]) -> NDArray[np.float64]:
        """(F * 3, 3) corner contributions in face-major order (or (F, 3) per face)."""
        if self.per_face and len(contrib) == 3 * self.matrix.shape[1]:
            contrib = contrib[::3]
        return np.asarray(self.matrix @ contrib, dtype=np.float64)


class Region:
    """A region's weighted vertex normals before and after each target's deltas.

    ``base`` (n, 3) the region's vertex positions (model units), ``corners`` (F, 3) local
    vertex indices of its faces, ``scatter`` its :class:`Scatter` for ``weighting``
    ("area", "angle" or "uniform"), ``at`` (R,) the id of each output row.
    """

    def __init__(
        self,
        base: np.ndarray,
        corners: np.ndarray,
        scatter: Scatter,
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
            m, n_faces = self.matrix, len(corners)
            cols = (m.indices % 3) * n_faces + m.indices // 3
            if isinstance(m, RowSums):
                self.matrix = m.renumbered(cols)
            else:
                import scipy.sparse

                self.matrix = scipy.sparse.csr_matrix((m.data, cols, m.indptr), shape=m.shape)
        self.at = at
        self._before: Columns | None = None
        # the contributions' (3, F) or (3, 3 F) array, one per thread, reused from target
        # to target (fresh pages cost the kernel's zeroing on every target)
        self._scratch = ThreadBuffers()

    @property
    def before(self) -> Columns:
        """The base positions' unit normal per id."""
        if self._before is None:
            self._before = self.normals(self.base)
        return self._before

    def contributions(self, p: Columns, out: np.ndarray | None = None) -> Columns:
        """Weighted face normals: per face ("area": the cross product, twice the area
        times the unit normal; "uniform": the unit normal) or, for "angle", per corner
        (corner-major, (3 F,) per axis). ``out``: a (3, F) or (3, 3 F) float64 array to
        write them into (else a fresh one).

        Computed in blocks of :data:`FACE_BLOCK` faces: each face's terms are elementwise
        in the face's own values, so the blocks give the whole-array bits, while the
        block's ~30 temporaries stay in cache instead of each making a pass over memory
        (measured: about half the time of the whole-array passes at a million faces)."""
        n_faces = len(self.corners[0])
        width = 3 * n_faces if self.weighting == "angle" else n_faces
        if out is None:
            out = np.empty((3, width))
        rows = list(out[:, :width])
        for s in range(0, n_faces, FACE_BLOCK):
            face_terms(p, self.corners, self.weighting, s, min(s + FACE_BLOCK, n_faces), rows)
        return rows

    def unit_sums(self, contrib: Columns) -> Columns:
        """The contributions summed per id and normalised (zero where the sum is zero)."""
        sums = [np.asarray(self.matrix @ c, dtype=np.float64) for c in contrib]
        length = np.sqrt(dot(sums, sums))
        ok = length > 0
        return [np.divide(s, length, out=np.zeros_like(s), where=ok) for s in sums]

    def normals(self, p: Columns) -> Columns:
        """Unit normal per id of the region at positions ``p``, dimensionless."""
        width = len(self.corners[0]) * (3 if self.weighting == "angle" else 1)
        return self.unit_sums(self.contributions(p, self._scratch.get((3, width), np.float64)))

    def deltas(self, d: np.ndarray, min_delta: float) -> np.ndarray:
        """(R, 3) float64 normal deltas of the region's vertex deltas ``d`` (n, 3), rows
        whose largest component is under ``min_delta`` set to exactly 0."""
        after = self.normals([b + d[:, k].astype(np.float64) for k, b in enumerate(self.base)])
        cols = [a - b for a, b in zip(after, self.before, strict=True)]
        del after
        if not _is_identity(self.at, len(cols[0])):
            cols = [c[self.at] for c in cols]
        # the largest |component| per row, one column at a time (np.max(axis=1)'s values)
        small = np.maximum(np.maximum(np.abs(cols[0]), np.abs(cols[1])), np.abs(cols[2]))
        small = small < min_delta
        delta = np.stack(cols, 1)
        delta[small] = 0.0
        return delta


def compact(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(f, return_inverse=True)`` of non-negative ints (the inverse shaped
    like ``f``), by marking the span of ``f``: no sort (O(len(f) + span))."""
    if not f.size:
        return np.zeros(0, dtype=f.dtype), np.zeros(f.shape, dtype=np.int64)
    lo = int(f.min())
    mark = np.zeros(int(f.max()) - lo + 1, dtype=bool)
    mark[f - lo] = True
    faces = np.flatnonzero(mark)
    rank = np.cumsum(mark) - 1
    return faces + lo, rank[f - lo]


def _is_identity(index: np.ndarray, n: int) -> bool:
    """``index`` is 0, 1, ..., n - 1 (then gathering with it is a copy)."""
    return (
        len(index) == n
        and (n == 0 or (index[0] == 0 and index[-1] == n - 1))
        and bool(np.all(np.diff(index) == 1))
    )


def face_terms(p: Columns, corners: Columns, weighting: str, s: int, e: int, out: Columns) -> None:
    """Faces s:e of :meth:`Region.contributions` written into ``out``: ``corners`` the
    faces' three corner columns (indices into the positions ``p``), ``out`` per axis
    (F,) per face, or (3 F,) corner-major for "angle"."""
    p0, p1, p2 = ([x[c[s:e]] for x in p] for c in corners)
    e1 = [x - y for x, y in zip(p1, p0, strict=True)]
    e2 = [x - y for x, y in zip(p2, p0, strict=True)]
    if weighting == "area":
        cross(e1, e2, [o[s:e] for o in out])
        return
    normal = cross(e1, e2)
    length = np.sqrt(_einsum_dot(normal, normal))
    ok = length > 0
    if weighting == "uniform":
        for c, o in zip(normal, out, strict=True):
            o[s:e] = 0.0  # where the face is degenerate
            np.divide(c, length, out=o[s:e], where=ok)
        return
    unit = [np.divide(c, length, out=np.zeros_like(c), where=ok) for c in normal]
    e3 = [x - y for x, y in zip(p2, p1, strict=True)]
    dots = (_einsum_dot(e1, e2), -_einsum_dot(e1, e3), _einsum_dot(e2, e3))
    width = len(out[0]) // 3
    for corner, d in enumerate(dots):
        angle = np.arctan2(length, d)  # angle_c = atan2(2 area, the corner's edge dot)
        at = corner * width
        for o, u in zip(out, unit, strict=True):
            np.multiply(u, angle, out=o[at + s : at + e])


def cross(a: Columns, b: Columns, out: Columns | None = None) -> Columns:
    """Row-wise a x b per axis (into ``out`` when given)."""
    if out is None:
        return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    for o, (i, j) in zip(out, ((1, 2), (2, 0), (0, 1)), strict=True):
        np.subtract(a[i] * b[j], a[j] * b[i], out=o)
    return out


def dot(a: Columns, b: Columns) -> np.ndarray:
    """The order of ``np.linalg.norm(v, axis=1)`` (a sum over the axis)."""
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]


def _einsum_dot(a: Columns, b: Columns) -> np.ndarray:
    """The order of ``np.einsum("ij,ij->i", a, b)`` on (n, 3) rows (measured: x, z, y)."""
    return (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]

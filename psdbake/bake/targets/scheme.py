"""The normal-scheme detection's passes (:func:`psdbake.bake.targets.scheme.detect_normal_scheme`):
every recipe of ``CANDIDATES`` against the stored normals, with the welded recipes
computed only where welding changes anything, a block of vertices at a time.

Why that gives the bits of computing each welded recipe over the whole mesh: a welded
normal sums the contributions of every corner of its weld group, in increasing corner
order (the sparse incidence's row order). For a vertex alone in its group that is its own
corners in the same order, so its welded normal *is* its unwelded one, bit for bit. Only
the vertices of groups with several members (the seams) get their own sums, over just the
faces touching them, kept in their mesh order (so each row adds the same terms in the
same order). Every step is row by row (a vertex's sums, its normalisation, its angle to
its stored normal, in the operation order of the (V, 3) code), so blocks of vertices give
the whole array's angles; their max and mean are taken over the whole concatenated array,
so every (max, mean) pair is the one the whole-mesh computation gives. Cost: three
recipes' passes over the mesh instead of six (the 500k tube, one thread: 0.73-0.98 s
against 1.5-1.9 s before, and 2.9-3.5 s for the row-layout reference of
``tests/reference_normals.py``), and a few MB per block beside the whole-mesh arrays.
"""

from __future__ import annotations

import threading

import numpy as np
from numpy.typing import ArrayLike, NDArray

from psdbake.bake.targets.area import Columns, compact, cross, dot, face_terms, incidence
from psdbake.bake.targets.normals import (
    CANDIDATES,
    TIE_DEG,
    NormalScheme,
    Weighting,
    check_positions,
    check_triangles,
    normalize,
    shared_region,
    weld_groups,
)

#: the weightings in the order they are computed
ORDER: tuple[Weighting, ...] = ("area", "uniform", "angle")
#: vertices per block (a block's faces, contributions and sums: a few MB)
VERTEX_BLOCK = 32768


class DetectionStopped(Exception):
    """Raised by :func:`candidate_errors` when its ``stop`` event is set (the bake that
    started it failed: nothing waits for the result)."""


def detect_normal_scheme(
    positions: ArrayLike,
    triangles: ArrayLike,
    normals: ArrayLike,
    *,
    tolerance_deg: float = 0.1,
    stop: threading.Event | None = None,
) -> NormalScheme:
    """Find the recipe of :data:`CANDIDATES` that best reproduces the stored ``normals``.

    Every candidate's normals are compared with the stored ones (normalised) by the angle
    ``atan2(|a x b|, a . b)`` in degrees, over vertices where both are non-zero. The best
    candidate has the smallest mean angle (ties within 1e-6 deg go to the earlier
    candidate); ``reproduces`` is ``max_angle_deg <= tolerance_deg``. The default 0.1 deg
    leaves room for float32 storage and exporters that compute in float32, and is far below
    the differences between recipes on any curved mesh. A mesh whose normals match no recipe
    (hard edges on shared vertices, custom or edited normals) still gets the closest recipe,
    with ``reproduces=False``; its normal deltas then carry the shape change only
    approximately. A mesh with nothing to compare (no triangles) gets ("area", False) with
    NaN angles and ``reproduces=False``.

    Not detected: stored normals pointing against the winding (they show up as ~180 deg and
    ``reproduces=False``). ``stop``: an event that ends the detection early (it raises
    :class:`~psdbake.bake.targets.scheme.DetectionStopped`), for a detection run beside a bake.
    """
    p = np.asarray(positions, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    stored = np.asarray(normals, dtype=np.float64)
    check_positions(p)
    check_triangles(tri, len(p))
    if stored.shape != p.shape or not np.all(np.isfinite(stored)):
        raise ValueError(f"normals must be finite with shape {p.shape}, got {stored.shape}")
    results = candidate_errors(p, tri, stored, weld_groups(p), stop)
    results = {c: results[c] for c in CANDIDATES}  # in preference order
    means = np.array([results[c][1] for c in CANDIDATES])
    if np.all(np.isnan(means)):
        return NormalScheme("area", False, float("nan"), float("nan"), False, results)
    best_mean = np.nanmin(means)
    # First candidate (preference order) that is within the tie band of the best.
    best = CANDIDATES[int(np.flatnonzero(means <= best_mean + TIE_DEG)[0])]
    max_deg, mean_deg = results[best]
    reproduces = bool(max_deg <= tolerance_deg)
    return NormalScheme(best[0], best[1], max_deg, mean_deg, reproduces, results)


def candidate_errors(
    p: NDArray[np.float64],
    tri: NDArray[np.int64],
    stored: NDArray[np.float64],
    groups: NDArray[np.int64],
    stop: threading.Event | None = None,
) -> dict[tuple[Weighting, bool], tuple[float, float]]:
    """(max, mean) angle in degrees between every candidate's normals and the ``stored``
    ones (V, 3; normalised here, a block at a time), over the vertices where both are
    non-zero (NaN, NaN where there is none), keyed by (weighting, weld). ``stop``: checked
    before every vertex block; once set, :class:`DetectionStopped` is raised."""
    counts = np.bincount(groups, minlength=int(groups.max()) + 1 if len(groups) else 0)
    seam = np.flatnonzero(counts[groups] > 1)  # vertices sharing their weld group
    pos = [p[:, k] for k in range(3)]  # views: memory held beside the bake
    rows = _Rows(tri, len(p))
    results: dict[tuple[Weighting, bool], tuple[float, float]] = {}
    for weighting in ORDER:
        welded = _seam_normals(p, tri, groups, seam, weighting) if len(seam) else None
        alone: list[np.ndarray] = []
        weld: list[np.ndarray] = []
        for v0 in range(0, len(p), VERTEX_BLOCK):
            if stop is not None and stop.is_set():
                raise DetectionStopped
            v1 = min(v0 + VERTEX_BLOCK, len(p))
            n = rows.unit_normals(pos, weighting, v0, v1)
            unit = normalize(stored[v0:v1])
            target = ([unit[:, k] for k in range(3)], np.any(unit != 0, axis=1))
            alone.append(_angles(n, *target))
            if welded is None:
                continue
            lo, hi = np.searchsorted(seam, [v0, v1])
            if lo == hi:  # no seam here: the welded normals are these
                weld.append(alone[-1])
                continue
            for x, w in zip(n, welded, strict=True):
                x[seam[lo:hi] - v0] = w[lo:hi]
            weld.append(_angles(n, *target))
        results[(weighting, False)] = _summary(alone)
        results[(weighting, True)] = (
            results[(weighting, False)] if welded is None else _summary(weld)
        )
    return results


class _Rows:
    """Each vertex's corners in increasing corner order (the sparse incidence's rows,
    :class:`psdbake.bake.targets.area.Scatter`): ``order`` the corners sorted by vertex
    (stable), ``starts`` (V + 1,) where each vertex's run begins."""

    def __init__(self, tri: NDArray[np.int64], n: int) -> None:
        self.tri = tri
        ids = tri.reshape(-1)
        order = np.argsort(ids, kind="stable")
        self.order = order.astype(np.int32) if len(order) < 2**31 else order
        self.starts = np.concatenate([[0], np.cumsum(np.bincount(ids, minlength=n))])
        self.n = n

    def unit_normals(self, pos: Columns, weighting: str, v0: int, v1: int) -> Columns:
        """The unwelded unit normals of vertices v0:v1, per axis: their faces'
        contributions, summed per vertex over its corners in order (a CSR product of
        those rows of the whole incidence, so the same terms in the same order)."""
        out = [np.zeros(v1 - v0) for _ in range(3)]
        a, b = int(self.starts[v0]), int(self.starts[v1])
        if a == b:
            return out
        corners = self.order[a:b]
        faces, local = compact(corners // 3)
        cols = local if weighting != "angle" else (corners % 3) * len(faces) + local
        width = len(faces) * (3 if weighting == "angle" else 1)
        terms = [np.empty(width) for _ in range(3)]
        face_terms(pos, [self.tri[faces, c] for c in range(3)], weighting, 0, len(faces), terms)
        block = incidence(self.starts[v0 : v1 + 1] - a, cols, (v1 - v0, width), self.tri.size)
        sums = [np.asarray(block @ t, dtype=np.float64) for t in terms]
        length = np.sqrt(dot(sums, sums))
        ok = length > 0
        for o, x in zip(out, sums, strict=True):
            np.divide(x, length, out=o, where=ok)
        return out


def _seam_normals(
    p: NDArray[np.float64],
    tri: NDArray[np.int64],
    groups: NDArray[np.int64],
    seam: NDArray[np.int64],
    weighting: Weighting,
) -> Columns:
    """The welded unit normals of the ``seam`` vertices (sorted), per axis: the normals'
    region of those vertices (every face touching a group member, in mesh order, summed
    per group), whose base normals are the whole mesh's welded ones there."""
    moved = np.zeros(len(p), dtype=bool)
    moved[seam] = True
    region = shared_region(p, tri, moved, NormalScheme(weighting, True, 0, 0, True), groups)
    if region is None or not len(region.rows):
        return [np.zeros(len(seam)) for _ in range(3)]
    # a seam vertex in no face (and no member in one) is outside the region: no normal
    at = np.minimum(np.searchsorted(region.rows, seam), len(region.rows) - 1)
    found = region.rows[at] == seam
    before = [x[region.region.at] for x in region.region.before]
    return [np.where(found, x[at], 0.0) for x in before]


def _angles(n: Columns, stored: Columns, valid_stored: NDArray[np.bool_]) -> np.ndarray:
    """atan2(|a x b|, a . b) in degrees over the rows where both are set, per axis in the
    operation order of the (V, 3) form it replaced (``np.linalg.norm(c, axis=1)`` and
    ``np.sum(a * b, axis=1)`` add x, y, then z: :func:`psdbake.bake.targets.area.dot`),
    so the angles are its bits (``tests/test_targets_speed.py``)."""
    valid = ((n[0] != 0) | (n[1] != 0) | (n[2] != 0)) & valid_stored
    a = [x[valid] for x in n]
    b = [x[valid] for x in stored]
    c = cross(a, b)
    return np.degrees(np.arctan2(np.sqrt(dot(c, c)), dot(a, b)))


def _summary(parts: list[np.ndarray]) -> tuple[float, float]:
    """(max, mean) over the blocks' angles joined in vertex order: the whole array's."""
    ang = np.concatenate(parts) if parts else np.zeros(0)
    if not len(ang):
        return (float("nan"), float("nan"))
    return (float(ang.max()), float(ang.mean()))

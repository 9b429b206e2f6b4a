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

from psdbake.bake.normal_area import Columns, Region, _cross, _dot, _Scatter
from psdbake.bake.normals import Weighting

#: the weightings in the order they are computed (area and uniform share a scatter)
ORDER: tuple[Weighting, ...] = ("area", "uniform", "angle")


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
    stored = [np.ascontiguousarray(stored_unit[:, k]) for k in range(3)]
    counts = np.bincount(groups, minlength=int(groups.max()) + 1 if len(groups) else 0)
    seam = np.flatnonzero(counts[groups] > 1)  # vertices sharing their weld group
    scatter: _Scatter | None = None
    results: dict[tuple[Weighting, bool], tuple[float, float]] = {}
    for weighting in ORDER:
        if scatter is None or scatter.per_face != (weighting != "angle"):
            scatter = _Scatter(tri, len(p), weighting)
        region = Region(p, tri, scatter, np.arange(len(p)), weighting)
        contrib = region.contributions(region.base)
        alone = region.unit_sums(contrib)
        results[(weighting, False)] = _errors(alone, stored, valid_stored)
        if len(seam):  # the unwelded normals are the welded ones off the seams
            welded = _seam_normals(p, tri, groups, seam, contrib, weighting)
            for x, w in zip(alone, welded, strict=True):
                x[seam] = w
            results[(weighting, True)] = _errors(alone, stored, valid_stored)
        else:  # no two vertices share a position: welding is the identity
            results[(weighting, True)] = results[(weighting, False)]
        del contrib, alone
    return results


def _seam_normals(
    p: NDArray[np.float64],
    tri: NDArray[np.int64],
    groups: NDArray[np.int64],
    seam: NDArray[np.int64],
    contrib: Columns,
    weighting: str,
) -> Columns:
    """The welded unit normals of the ``seam`` vertices, per axis: each group's
    contributions (``contrib``, the whole mesh's, in :meth:`Region.contributions` layout)
    summed over the faces touching the seam, in mesh order."""
    on_seam = np.zeros(len(p), dtype=bool)
    on_seam[seam] = True
    faces = np.flatnonzero(on_seam[tri].any(axis=1))  # increasing: the mesh's order
    local_ids, local = np.unique(groups[tri[faces]], return_inverse=True)
    scatter = _Scatter(local.reshape(-1, 3), len(local_ids), weighting)
    sub = Region(p[:0], tri[faces], scatter, np.zeros(0, dtype=np.int64), weighting)
    if weighting == "angle":  # corner-major (c F + f): each corner's block of the faces
        n = len(tri)
        part = [np.concatenate([x[c * n + faces] for c in range(3)]) for x in contrib]
    else:
        part = [x[faces] for x in contrib]
    sums = sub.unit_sums(part)
    if not len(local_ids):  # no face touches the seams: no normal there
        return [np.zeros(len(seam)) for _ in sums]
    at = np.minimum(np.searchsorted(local_ids, groups[seam]), len(local_ids) - 1)
    found = local_ids[at] == groups[seam]  # a group none of whose members is in a face
    return [np.where(found, x[at], 0.0) for x in sums]


def _errors(n: Columns, stored: Columns, valid_stored: NDArray[np.bool_]) -> tuple[float, float]:
    """(max, mean) of atan2(|a x b|, a . b) in degrees over the rows where both are set.

    Per axis (``n`` and ``stored`` as columns), in the operation order of the (V, 3) form
    it replaced (``np.linalg.norm(c, axis=1)`` and ``np.sum(a * b, axis=1)`` add x, y,
    then z: :func:`psdbake.bake.normal_area._dot`), so the angles are its bits and so
    their max and mean (``tests/test_targets_speed.py``)."""
    valid = ((n[0] != 0) | (n[1] != 0) | (n[2] != 0)) & valid_stored
    if not valid.any():
        return (float("nan"), float("nan"))
    a = [x[valid] for x in n]
    b = [x[valid] for x in stored]
    cross = _cross(a, b)
    ang = np.degrees(np.arctan2(np.sqrt(_dot(cross, cross)), _dot(a, b)))
    return (float(ang.max()), float(ang.mean()))

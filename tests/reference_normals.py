"""The normal-scheme detection as it was before issue 11 part F: every candidate recipe's
normals over the whole mesh (the row-layout vertex normals of ``psdbake.bake.normals`` at
that time), each compared with the stored normals. The reference the detection must
reproduce bit for bit (``tests/test_targets_speed.py``).

Frozen: it imports nothing from psdbake (issue 28), so a change of the package's normals
cannot move the reference with it. The helpers below are copies as of 7008917.
"""

from __future__ import annotations

import numpy as np

#: the recipes in order of preference (weighting, weld)
CANDIDATES = (
    ("area", False),
    ("angle", False),
    ("uniform", False),
    ("area", True),
    ("angle", True),
    ("uniform", True),
)


def candidate_errors(
    positions: np.ndarray, triangles: np.ndarray, normals: np.ndarray
) -> dict[tuple[str, bool], tuple[float, float]]:
    """(max, mean) angle in degrees per (weighting, weld), in CANDIDATES order."""
    p = np.asarray(positions, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    stored_unit = _normalize(np.asarray(normals, dtype=np.float64))
    groups = weld_groups(p)
    valid_stored = np.any(stored_unit != 0, axis=1)
    results: dict[tuple[str, bool], tuple[float, float]] = {}
    for weighting, weld in CANDIDATES:
        n = vertex_normals(p, tri, weighting=weighting, weld=weld, groups=groups)
        valid = np.any(n != 0, axis=1) & valid_stored
        if not valid.any():
            results[(weighting, weld)] = (float("nan"), float("nan"))
            continue
        a, b = n[valid], stored_unit[valid]
        ang = np.degrees(np.arctan2(np.linalg.norm(_cross(a, b), axis=1), np.sum(a * b, axis=1)))
        results[(weighting, weld)] = (float(ang.max()), float(ang.mean()))
    return results


def weld_groups(positions: np.ndarray) -> np.ndarray:
    """Group id per vertex: bit-identical float32 positions (-0.0 folded onto 0.0) share one."""
    p = np.asarray(positions, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    bits = np.ascontiguousarray(p.astype(np.float32) + np.float32(0.0)).view(np.uint32)
    xy = (bits[:, 0].astype(np.uint64) << np.uint64(32)) | bits[:, 1].astype(np.uint64)
    order = np.lexsort((bits[:, 2], xy))
    xs, zs = xy[order], bits[order, 2]
    starts = np.ones(len(p), dtype=bool)
    starts[1:] = (xs[1:] != xs[:-1]) | (zs[1:] != zs[:-1])
    group = np.empty(len(p), dtype=np.int64)
    group[order] = np.cumsum(starts) - 1
    return group


def vertex_normals(
    p: np.ndarray, tri: np.ndarray, *, weighting: str, weld: bool, groups: np.ndarray
) -> np.ndarray:
    """Unit vertex normals ``normalize(sum_{f at v} w_fv nhat_f)``, summed over the weld
    group with ``weld``; vertices in no face get the zero vector. (V, 3) float64."""
    group = groups if weld else np.arange(len(p), dtype=np.int64)
    n_groups = int(group.max()) + 1 if len(group) else 0
    contrib = _face_contributions(p, tri, weighting)
    ids = group[tri].reshape(-1)
    sums = [np.bincount(ids, weights=contrib[:, k], minlength=n_groups) for k in range(3)]
    return _normalize(np.stack(sums, axis=1).astype(np.float64, copy=False))[group]


def _face_contributions(p: np.ndarray, tri: np.ndarray, weighting: str) -> np.ndarray:
    """Weighted face normal at each corner, (F * 3, 3) in face-major corner order."""
    p0, p1, p2 = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    e1, e2, e3 = p1 - p0, p2 - p0, p2 - p1
    cross = _cross(e1, e2)  # |cross| = 2 * area
    if weighting == "area":
        return np.repeat(cross, 3, axis=0)
    length = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    unit = np.divide(cross, length[:, None], out=np.zeros_like(cross), where=length[:, None] > 0)
    if weighting == "uniform":
        return np.repeat(unit, 3, axis=0)
    dots = np.stack(
        [
            np.einsum("ij,ij->i", e1, e2),
            -np.einsum("ij,ij->i", e1, e3),
            np.einsum("ij,ij->i", e2, e3),
        ],
        axis=1,
    )
    angles = np.arctan2(length[:, None], dots)  # (F, 3)
    return (unit[:, None, :] * angles[:, :, None]).reshape(-1, 3)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _normalize(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)

"""The normal-scheme detection as it was before issue 11 part F: every candidate recipe's
normals over the whole mesh (the row-layout :func:`psdbake.bake.targets.normals.vertex_normals`),
each compared with the stored normals. The reference the detection must reproduce bit for
bit (``tests/test_targets_speed.py``)."""

from __future__ import annotations

import numpy as np

from psdbake.bake.targets.normals import CANDIDATES, _cross, vertex_normals, weld_groups
from psdbake.bake.targets.normals import normalize as _normalize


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

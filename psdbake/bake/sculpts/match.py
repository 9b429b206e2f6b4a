"""A sculpt made on the mesh before a tool welded or split its vertices, matched by position.

``gltf-transform optimize`` welds Fox's 1,728 vertices to 434; Blender's export splits
CesiumMan's 3,273 into 4,552. The sculpts made on the original file still say which vertex
is which: vertices that coincide in the mesh coincide in the sculpt (a sculpt moves a
point of the surface, whatever copies of it the file holds). So the sculpt's distinct
positions are matched to the mesh's distinct bind positions by the mesh's posed position
(LBS at the example pose, world space, model units): each mesh position group takes the
sculpt position nearest to its posed position (:func:`match_by_position` for where that
is unclear), and every mesh vertex its group's.

The match is refused (one message, exit 2) only when it is ambiguous: some mesh group has
no clear sculpt position even one to one, or the matched positions lie farther from the
posed mesh than the welded-OBJ check allows (``WELD_MATCH`` of the diagonal, median).
Measured on Fox after ``gltf-transform optimize --simplify false`` (1,728 -> 434 vertices,
290 distinct positions either way) with DQS sculpts at 6 gait keys: 1 of 290 positions
of one sculpt had no clear nearest (its corrective as large as the spacing there), settled
one to one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psdbake.bake.sculpts import seams as sculpt_seams
from psdbake.bake.spec.rigging import BakeRig
from psdbake.errors import PsdbakeError

#: a match is ambiguous where the second-nearest sculpt position is closer than this many
#: times the nearest (the nearest must be clearly the nearest)
AMBIGUOUS = 2.0
#: most (unclear groups x free sculpt positions) distances the one-to-one step computes
MAX_CELLS = 4_000_000


@dataclass(frozen=True)
class Match:
    """``positions`` (V, 3) the sculpt in the mesh's vertex order; ``ambiguous`` how many
    mesh position groups had no clear nearest sculpt position (or shared theirs with
    another group); ``median`` the median
    distance (model units) of the matched positions to the posed mesh."""

    positions: np.ndarray
    ambiguous: int
    median: float


def match_by_position(
    sculpt: np.ndarray, posed: np.ndarray, first: np.ndarray, group: np.ndarray
) -> Match:
    """The sculpt (S, 3) in the mesh's order. ``posed`` (V, 3) the mesh skinned at the
    example pose; ``first`` (G,) / ``group`` (V,) the mesh's bind-position groups
    (:func:`psdbake.bake.sculpt_seams.groups`).

    A mesh group whose nearest sculpt position is clear (the second-nearest at least
    :data:`AMBIGUOUS` times farther) and claimed by no other group takes it. The rest (a
    few, where a corrective is as large as the vertex spacing) are assigned one to one to
    the sculpt positions left over, by least total distance (the counts of distinct
    positions are equal when a tool only welded or split vertices); an assigned distance
    over :data:`AMBIGUOUS` times the largest clear one counts as ambiguous."""
    from scipy.spatial import cKDTree

    distinct = np.unique(np.asarray(sculpt, dtype=np.float64), axis=0)
    at = posed[first]
    k = 2 if len(distinct) > 1 else 1
    d, i = cKDTree(distinct).query(at, k=k)
    d, i = d.reshape(len(first), k), i.reshape(len(first), k)
    clear = d[:, 1] >= AMBIGUOUS * d[:, 0] if k == 2 else np.ones(len(first), dtype=bool)
    claims = np.bincount(i[clear, 0], minlength=len(distinct))
    clear &= claims[i[:, 0]] == 1
    chosen = i[:, 0].copy()
    rest = np.flatnonzero(~clear)
    ambiguous = 0
    if rest.size:
        free = np.setdiff1d(np.arange(len(distinct)), chosen[clear])
        if free.size < rest.size or rest.size * free.size > MAX_CELLS:
            ambiguous = int(rest.size)
        else:
            from scipy.optimize import linear_sum_assignment

            cost = np.linalg.norm(at[rest, None, :] - distinct[None, free, :], axis=2)
            rows, cols = linear_sum_assignment(cost)
            chosen[rest[rows]] = free[cols]
            worst = float(d[clear, 0].max(initial=0.0))
            ambiguous = int(np.count_nonzero(cost[rows, cols] > AMBIGUOUS * worst))
    dist = np.linalg.norm(distinct[chosen] - at, axis=1)
    return Match(distinct[chosen][group], ambiguous, float(np.median(dist)))


def rematch(
    path: Path,
    sculpt: np.ndarray,
    rig: BakeRig,
    posed: Callable[[np.ndarray], np.ndarray],
    fail: Callable[[str], PsdbakeError],
    weld_match: float,
) -> np.ndarray:
    """:func:`match_by_position` for the sculpt file ``path``, or the error ``fail`` builds
    when the match is ambiguous or its median distance is over ``weld_match`` of the
    diagonal. ``posed(rows)``: the mesh skinned at the example pose at those vertices."""
    first, group = sculpt_seams.groups(rig)
    count, vertices = len(sculpt), rig.mesh.vertex_count
    match = match_by_position(sculpt, posed(np.arange(vertices)), first, group)
    if match.ambiguous or match.median > weld_match * sculpt_seams.diagonal(rig):
        why = (
            f"{match.ambiguous} of its {len(first)} distinct positions have no clear nearest "
            f"sculpt vertex (the second-nearest within {AMBIGUOUS:g}x the nearest)"
            if match.ambiguous
            else f"its vertices lie {match.median:.3g} (median) from the posed mesh"
        )
        raise fail(
            f"{path}: has {count} vertices, the mesh has {vertices} ({len(first)} distinct "
            f"positions), and matching them by posed position is ambiguous: {why}. Was the "
            "vertex order or count changed? Sculpt on the file psdbake pose wrote and keep "
            "its vertices"
        )
    return match.positions

"""NORMAL and TANGENT deltas for new morph targets (pure numpy, no glTF).

A corrective morph target moves vertices; shading only follows if the target also carries
NORMAL (and, where the mesh has them, TANGENT) deltas. The deltas are recomputed *the way the
mesh's normals were made*: :func:`detect_normal_scheme` finds which vertex-normal recipe
(face-normal weighting, seam welding) reproduces the stored normals, and :func:`normal_deltas`
applies that same recipe to the base and to the corrected shape.

Conventions
-----------
* ``positions`` (V, 3) float, model units; ``triangles`` (F, 3) int indices into it, counter-
  clockwise front faces (glTF), so the face normal is ``(p1 - p0) x (p2 - p0)`` normalised.
* Normals are unit vectors (dimensionless); deltas are differences of unit vectors.
* Programming errors (wrong shapes, non-finite input) raise ``ValueError`` (the bake checks
  user data first).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from psdbake.bake.targets.area import Region, Scatter, compact

Weighting = Literal["area", "angle", "uniform"]

#: Candidate recipes in order of preference. When several reproduce the stored normals equally
#: well (a regular grid gives the same normals under every weighting), the first one wins:
#: area weighting is what three.js ``computeVertexNormals`` and most generators produce, and
#: not welding is the cheaper and more common default.
CANDIDATES: tuple[tuple[Weighting, bool], ...] = (
    ("area", False),
    ("angle", False),
    ("uniform", False),
    ("area", True),
    ("angle", True),
    ("uniform", True),
)

#: Two candidates whose mean angular errors differ by less than this (degrees) are treated as
#: equally good, so the preference order above decides instead of rounding noise.
TIE_DEG = 1e-6


@dataclass(frozen=True)
class NormalScheme:
    """How a mesh's stored normals were (most likely) computed.

    ``weighting``: how face normals are weighted when summed at a vertex ("area": by triangle
    area, "angle": by the corner angle at the vertex, "uniform": equally). ``weld``: vertices
    with identical float32 positions share one normal (seams split for UVs stay smooth).
    ``max_angle_deg`` / ``mean_angle_deg``: angle between the recomputed and the stored
    normals (degrees) over the vertices where both are defined. ``reproduces``: the maximum
    is within the detection tolerance. ``candidates``: (max, mean) for every recipe tried,
    keyed by (weighting, weld), so a caller can report how clear-cut the choice was.
    """

    weighting: Weighting
    weld: bool
    max_angle_deg: float
    mean_angle_deg: float
    reproduces: bool
    candidates: dict[tuple[Weighting, bool], tuple[float, float]] = field(default_factory=dict)


def weld_groups(positions: ArrayLike) -> NDArray[np.int64]:
    """Group id per vertex: vertices with bit-identical float32 positions share an id.

    Positions are compared after a float32 cast (what a glTF file stores, so split seam
    vertices written by an exporter compare equal) and with ``-0.0`` folded onto ``0.0``.
    Ids are ``0..G-1``. Returns (V,) int64.
    """
    p = np.asarray(positions, dtype=np.float64)
    check_positions(p)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    # + 0.0 turns -0.0 into +0.0 so the two zeros weld; then compare bit patterns. A lexsort
    # on (x|y packed into 64 bits, z) is ~4x faster than np.unique(axis=0).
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
    positions: ArrayLike,
    triangles: ArrayLike,
    *,
    weighting: Weighting = "area",
    weld: bool = False,
    groups: NDArray[np.int64] | None = None,
) -> NDArray[np.float64]:
    """Unit vertex normals, ``n_v = normalize(sum_{f ∋ v} w_fv * nhat_f)``.

    ``nhat_f`` is the unit face normal of triangle f (counter-clockwise winding) and the
    weight ``w_fv`` is the triangle's area ("area"), its interior angle at v in radians
    ("angle") or 1 ("uniform"). With ``weld=True`` the sum runs over every face touching any
    vertex of v's weld group (:func:`weld_groups`, or the precomputed ``groups``) and all group
    members get that one normal. Degenerate (zero-area) triangles contribute nothing.
    Vertices in no (non-degenerate) triangle, and vertices whose weighted sum cancels
    exactly, get the zero vector: they have no defined normal, and a zero here makes
    :func:`normal_deltas` leave them untouched. Returns (V, 3) float64.
    """
    p = np.asarray(positions, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    check_positions(p)
    check_triangles(tri, len(p))
    _check_weighting(weighting)
    if weld:
        group = weld_groups(p) if groups is None else np.asarray(groups, dtype=np.int64)
    else:
        group = np.arange(len(p), dtype=np.int64)
    n_groups = int(group.max()) + 1 if len(group) else 0
    sums = _accumulate(p, tri, group[tri], n_groups, weighting)
    return normalize(sums)[group]


def normal_deltas(
    positions: ArrayLike,
    triangles: ArrayLike,
    position_deltas: ArrayLike,
    scheme: NormalScheme,
    *,
    groups: NDArray[np.int64] | None = None,
    min_delta: float = 1e-7,
) -> NDArray[np.float64]:
    """NORMAL morph-target deltas ``N(p + d) - N(p)`` with N the scheme's normal function.

    Adding the delta to whatever normal the mesh stores carries the shape change onto it
    (exactly the recomputed normal of the deformed mesh when the scheme reproduces). Only
    vertices whose normal can change are computed: corners of triangles with a moved vertex
    (``d != 0``), plus, when welding, the rest of their weld groups; both normals are summed
    over just the triangles touching those vertices, so the cost scales with the corrected
    region, not the mesh. Every other row is exactly 0.0 (sparse accessors rely on it), and so
    is every row whose contributing triangles did not change, and every row whose largest
    component is below ``min_delta``: the default 1e-7 is about one float32 ulp of a unit
    vector, so such a delta is rounding noise (a region scaled uniformly keeps its normals
    but recomputes them with ~1e-16 differences) and storing it would only defeat sparsity.
    Weld groups always come from
    the *base* positions: a corrective that moves two seam copies differently (a sculpt that
    split the seam) still gives both copies one normal. ``groups`` lets a caller baking many
    targets pass :func:`weld_groups` of the base once. Returns (V, 3) float64, dimensionless.
    """
    p = np.asarray(positions, dtype=np.float64)
    d = np.asarray(position_deltas, dtype=np.float64)
    if d.shape != p.shape:
        raise ValueError(f"position_deltas must be finite with shape {p.shape}, got {d.shape}")
    return normal_deltas_shared(p, triangles, d[None], scheme, groups=groups, min_delta=min_delta)[
        0
    ]


def normal_deltas_shared(
    positions: ArrayLike,
    triangles: ArrayLike,
    position_deltas: ArrayLike,
    scheme: NormalScheme,
    *,
    groups: NDArray[np.int64] | None = None,
    min_delta: float = 1e-7,
    workers: int = 1,
    dtype: type[np.floating] = np.float64,
) -> NDArray[np.floating]:
    """:func:`normal_deltas` of every target in ``position_deltas`` (M, V, 3), with the
    touched region and the base normals N(p) computed once over the union of the targets'
    moved vertices. The same numbers as one call per target (faces no corner of which a
    target moves contribute identically to both sums, so their rows stay exactly zero),
    faster when the targets share a support (a WPSD basis). The region's vertex-face
    incidence is a sparse matrix built once; ``workers`` threads take the targets (the
    result does not depend on their number). float32 ``position_deltas`` are widened per
    target (the sums of a float64 copy). Returns (M, V, 3) ``dtype`` (float32: stored).
    """
    p = np.asarray(positions, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    d = np.asarray(position_deltas)
    d = d if d.dtype in (np.float32, np.float64) else d.astype(np.float64)
    check_positions(p)
    check_triangles(tri, len(p))
    if d.ndim != 3 or d.shape[1:] != p.shape or not np.all(np.isfinite(d)):
        raise ValueError(f"position_deltas must be finite (M, {len(p)}, 3), got {d.shape}")
    _check_weighting(scheme.weighting)
    out = np.zeros(d.shape, dtype=dtype)
    shared = shared_region(p, tri, np.any(d != 0, axis=(0, 2)), scheme, groups)
    if shared is None:
        return out

    def one(m: int) -> None:
        out[m, shared.rows] = shared.deltas(d[m], min_delta)

    _run(one, range(d.shape[0]), workers)
    return out


@dataclass(frozen=True)
class SharedRegion:
    """The normals' region of some moved vertices, built once for all targets moving them:
    ``rows`` the vertices whose normal can change, ``verts`` the region's vertices."""

    region: Region
    rows: NDArray[np.int64]
    verts: NDArray[np.int64]

    def deltas(self, d: NDArray[np.floating], min_delta: float) -> NDArray[np.float64]:
        """(len(rows), 3) normal deltas of one target's (V, 3) position deltas ``d``."""
        whole = len(self.verts) == len(d) and self.verts[-1] == len(d) - 1  # sorted, unique
        return self.region.deltas(d if whole else d[self.verts], min_delta)


def shared_region(
    p: NDArray[np.float64],
    tri: NDArray[np.int64],
    moved: NDArray[np.bool_],
    scheme: NormalScheme,
    groups: NDArray[np.int64] | None,
) -> SharedRegion | None:
    """The region of the (V,) ``moved`` vertices; None when none moves (or no face)."""
    if not moved.any() or len(tri) == 0:
        return None
    group = (
        (weld_groups(p) if groups is None else np.asarray(groups, dtype=np.int64))
        if scheme.weld
        else np.arange(len(p), dtype=np.int64)
    )
    touched = np.zeros(len(p), dtype=bool)
    touched[tri[moved[tri].any(axis=1)]] = True
    if scheme.weld:
        g_touched = np.zeros(int(group.max()) + 1, dtype=bool)
        g_touched[group[touched]] = True
        touched = g_touched[group]
    sub = tri[touched[tri].any(axis=1)]
    # Compact the region: its vertices (local positions) and its normal ids (groups).
    verts, corner_verts = compact(sub)
    local_ids, local = compact(group[sub])
    scatter = Scatter(local.reshape(sub.shape), len(local_ids), scheme.weighting)
    base = p[verts]
    rows = np.flatnonzero(touched)
    at = np.searchsorted(local_ids, group[rows])
    return SharedRegion(Region(base, corner_verts, scatter, at, scheme.weighting), rows, verts)


def _run(fn: Callable[[int], None], items: range, workers: int) -> None:
    """``fn`` on every item, on ``workers`` threads (each writes its own rows)."""
    if workers > 1 and len(items) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(fn, items))
    else:
        for i in items:
            fn(i)


def tangent_deltas(
    normals: ArrayLike, tangents: ArrayLike, normal_deltas: ArrayLike
) -> NDArray[np.float64]:
    """TANGENT morph-target deltas (xyz) that keep the tangent frame orthonormal.

    With ``n' = normalize(n + dn)`` the corrected normal, the stored tangent is
    re-orthogonalised by Gram-Schmidt, ``t' = normalize(t - (n' . t) n')``, and the delta is
    ``t' - t`` (xyz; glTF TANGENT targets are VEC3, the handedness ``w`` is unchanged). Rows
    where ``dn`` is exactly zero get exactly zero. Where the tangent is (nearly) parallel to
    the new normal (``|t - (n'.t) n'| < 1e-12``) there is no defined projection and the
    delta is zero too. Returns (V, 3) float64, dimensionless.
    """
    n = np.asarray(normals, dtype=np.float64)
    t4 = np.asarray(tangents, dtype=np.float64)
    dn = np.asarray(normal_deltas, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3 or dn.shape != n.shape:
        raise ValueError(f"normals and normal_deltas must be (V, 3), got {n.shape}, {dn.shape}")
    if t4.shape != (len(n), 4):
        raise ValueError(f"tangents must be ({len(n)}, 4), got {t4.shape}")
    out = np.zeros_like(n)
    rows = np.flatnonzero(np.any(dn != 0, axis=1))
    if len(rows) == 0:
        return out
    new_n = normalize(n[rows] + dn[rows])
    t = t4[rows, :3]
    proj = t - np.sum(new_n * t, axis=1, keepdims=True) * new_n
    length = np.linalg.norm(proj, axis=1, keepdims=True)
    ok = length[:, 0] > 1e-12
    new_t = np.where(ok[:, None], proj / np.where(ok[:, None], length, 1.0), t)
    out[rows] = new_t - t
    return out


# --------------------------------------------------------------------------------------------


def _accumulate(
    p: NDArray[np.float64],
    tri: NDArray[np.int64],
    corner_ids: NDArray[np.int64],
    n_ids: int,
    weighting: str,
) -> NDArray[np.float64]:
    """Sum of weighted face normals per id; ``corner_ids`` (F, 3) maps each corner to an id."""
    return _scatter(_face_contributions(p, tri, weighting, per_face=False), corner_ids, n_ids)


def _face_contributions(
    p: NDArray[np.float64], tri: NDArray[np.int64], weighting: str, *, per_face: bool = True
) -> NDArray[np.float64]:
    """Weighted face normal at each corner, (F * 3, 3) in face-major corner order; for the
    face-constant weightings (area, uniform) and ``per_face``, once per face, (F, 3)."""
    p0, p1, p2 = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    e1, e2, e3 = p1 - p0, p2 - p0, p2 - p1
    cross = _cross(e1, e2)  # |cross| = 2 * area
    if weighting == "area":
        # The factor 2 is common to all faces and vanishes in the normalisation.
        return cross if per_face else np.repeat(cross, 3, axis=0)
    length = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    unit = np.divide(cross, length[:, None], out=np.zeros_like(cross), where=length[:, None] > 0)
    if weighting == "uniform":
        return unit if per_face else np.repeat(unit, 3, axis=0)
    # Corner angles: every pair of edges of a triangle spans |cross| = 2 * area, so
    # angle_c = atan2(2 * area, dot of the two edges leaving corner c) (accurate near 0, pi).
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


def _scatter(
    contrib: NDArray[np.float64], corner_ids: NDArray[np.int64], n_ids: int
) -> NDArray[np.float64]:
    """Scatter-add (F * 3, 3) corner contributions into (n_ids, 3)."""
    ids = corner_ids.reshape(-1)
    # bincount per component is a vectorised scatter-add (much faster than np.add.at); with no
    # triangles it returns int64, hence the cast.
    sums = [np.bincount(ids, weights=contrib[:, k], minlength=n_ids) for k in range(3)]
    return np.stack(sums, axis=1).astype(np.float64, copy=False)


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise cross product (np.cross is several times slower on (N, 3) arrays)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def normalize(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows scaled to unit length; exactly-zero rows stay zero."""
    length = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)


def check_positions(p: NDArray[np.float64]) -> None:
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"positions must be finite with shape (V, 3), got {p.shape}")


def check_triangles(tri: NDArray[np.int64], n_vertices: int) -> None:
    if tri.ndim != 2 or tri.shape[1] != 3:
        raise ValueError(f"triangles must have shape (F, 3), got {tri.shape}")
    if tri.size and (tri.min() < 0 or tri.max() >= n_vertices):
        raise ValueError(f"triangle indices must lie in [0, {n_vertices})")


def _check_weighting(weighting: str) -> None:
    if weighting not in ("area", "angle", "uniform"):
        raise ValueError(f"weighting must be 'area', 'angle' or 'uniform', got {weighting!r}")

"""Tests for psdbake.bake.targets.normals.

Meshes are built here (jittered UV spheres and cylinders, with a UV seam split into duplicate
vertices). Stored normals come from a deliberately naive per-triangle Python loop, an
implementation independent of the vectorised module under test.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from psdbake.bake.targets.normals import (
    CANDIDATES,
    NormalScheme,
    normal_deltas,
    tangent_deltas,
    vertex_normals,
    weld_groups,
)
from psdbake.bake.targets.scheme import detect_normal_scheme

# ------------------------------------------------------------------------------ mesh builders


def _grid_mesh(rings: np.ndarray, n_lon: int, *, seam: bool) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate rings of points (R, n_lon, 3). ``seam``: duplicate the first column as a
    last column (a UV seam: same positions, separate vertices), else wrap indices."""
    n_rows = rings.shape[0]
    if seam:
        rings = np.concatenate([rings, rings[:, :1]], axis=1)
    cols = rings.shape[1]
    pos = rings.reshape(-1, 3)
    faces = []
    n_quads = n_lon
    for r in range(n_rows - 1):
        for c in range(n_quads):
            c1 = c + 1 if seam else (c + 1) % n_lon
            a, b = r * cols + c, r * cols + c1
            d, e = (r + 1) * cols + c, (r + 1) * cols + c1
            faces.append((a, b, e))
            faces.append((a, e, d))
    return pos, np.array(faces, dtype=np.int64)


def jittered_cylinder(n_rows=7, n_lon=16, *, seam=True, seed=0):
    """Open cylinder along z with radial jitter, outward-facing counter-clockwise triangles."""
    rng = np.random.default_rng(seed)
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    z = np.linspace(-1.0, 1.0, n_rows)
    r = 1.0 + 0.15 * rng.standard_normal((n_rows, n_lon))
    # Irregular column spacing makes area- and angle-weighting disagree clearly.
    lon = lon + 0.1 * rng.standard_normal(n_lon)
    rings = np.stack(
        [r * np.cos(lon)[None, :], r * np.sin(lon)[None, :], np.broadcast_to(z[:, None], r.shape)],
        axis=-1,
    )
    # With z increasing by row and longitude by column, (a, b, e) is counter-clockwise seen
    # from outside.
    return _grid_mesh(rings, n_lon, seam=seam)


def jittered_sphere(n_lat=9, n_lon=14, *, seam=True, seed=1):
    """UV sphere with radial jitter; pole rows are repeated points (degenerate triangles)."""
    rng = np.random.default_rng(seed)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat)
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    r = 1.0 + 0.1 * rng.standard_normal((n_lat, n_lon))
    r[0, :] = r[0, 0]
    r[-1, :] = r[-1, 0]
    cl, sl = np.cos(lat)[:, None], np.sin(lat)[:, None]
    rings = np.stack(
        [r * cl * np.cos(lon)[None, :], r * cl * np.sin(lon)[None, :], r * sl + 0 * lon], axis=-1
    )
    rings[0, :] = rings[0, 0]
    rings[-1, :] = rings[-1, 0]
    return _grid_mesh(rings, n_lon, seam=seam)


def reference_normals(pos, faces, weighting, weld):
    """Naive loop implementation: the definition, written out independently."""
    keys = (
        [tuple(np.float32(x) + np.float32(0.0) for x in p) for p in pos]
        if weld
        else list(range(len(pos)))
    )
    acc: dict = {}
    for f in faces:
        p = pos[f]
        cross = np.cross(p[1] - p[0], p[2] - p[0])
        area2 = np.sqrt(cross @ cross)
        if area2 == 0:
            continue
        unit = cross / area2
        for corner in range(3):
            a = p[(corner + 1) % 3] - p[corner]
            b = p[(corner + 2) % 3] - p[corner]
            ang = np.arccos(np.clip(a @ b / np.sqrt((a @ a) * (b @ b)), -1, 1))
            w = {"area": area2 / 2, "angle": ang, "uniform": 1.0}[weighting]
            k = keys[f[corner]]
            acc[k] = acc.get(k, np.zeros(3)) + w * unit
    out = np.zeros_like(pos)
    for i, k in enumerate(keys):
        if k in acc and np.any(acc[k] != 0):
            out[i] = acc[k] / np.linalg.norm(acc[k])
    return out


def _angles_deg(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1)))


MESHES = {
    "sphere": jittered_sphere,
    "cylinder": jittered_cylinder,
}

# ------------------------------------------------------------------------------ vertex_normals


@pytest.mark.parametrize("mesh", MESHES)
@pytest.mark.parametrize("weighting,weld", CANDIDATES)
def test_vertex_normals_match_reference_loop(mesh, weighting, weld):
    pos, faces = MESHES[mesh]()
    got = vertex_normals(pos, faces, weighting=weighting, weld=weld)
    want = reference_normals(pos, faces, weighting, weld)
    np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
    nonzero = np.linalg.norm(got, axis=1) > 0
    np.testing.assert_allclose(np.linalg.norm(got[nonzero], axis=1), 1.0, atol=1e-14)


def test_cylinder_normals_point_outward():
    pos, faces = jittered_cylinder()
    n = vertex_normals(pos, faces, weighting="area", weld=True)
    radial = pos.copy()
    radial[:, 2] = 0
    assert np.all(np.sum(n * radial, axis=1) > 0)


def test_unreferenced_vertex_gets_zero_normal_and_zero_delta():
    pos, faces = jittered_cylinder()
    pos = np.vstack([pos, [[5.0, 5.0, 5.0]]])  # a stray vertex in no triangle
    n = vertex_normals(pos, faces, weighting="angle")
    assert np.array_equal(n[-1], np.zeros(3))
    d = np.zeros_like(pos)
    d[-1] = [1.0, 0.0, 0.0]
    scheme = NormalScheme("angle", False, 0.0, 0.0, True)
    assert np.array_equal(normal_deltas(pos, faces, d, scheme), np.zeros_like(pos))


def test_weld_groups_fold_signed_zero_and_match_float32():
    pos = np.array([[0.0, 1.0, 2.0], [-0.0, 1.0, 2.0], [0.0, 1.0 + 1e-12, 2.0], [0.0, 1.1, 2.0]])
    g = weld_groups(pos)
    # -0.0 == 0.0, and 1 + 1e-12 rounds to the same float32 as 1.
    assert g[0] == g[1] == g[2] != g[3]


# ------------------------------------------------------------------------------ detection


@pytest.mark.parametrize("mesh", MESHES)
@pytest.mark.parametrize("weighting,weld", CANDIDATES)
def test_detects_the_scheme_that_made_the_normals(mesh, weighting, weld):
    pos, faces = MESHES[mesh](seam=True)
    stored = reference_normals(pos, faces, weighting, weld).astype(np.float32)
    scheme = detect_normal_scheme(pos, faces, stored)
    assert (scheme.weighting, scheme.weld) == (weighting, weld)
    assert scheme.reproduces
    assert scheme.max_angle_deg < 1e-4  # float32 storage of unit vectors: ~1e-5 deg
    # The mesh discriminates: every other recipe is clearly worse on average.
    others = [v[1] for k, v in scheme.candidates.items() if k != (weighting, weld)]
    assert min(others) > 100 * scheme.mean_angle_deg + 1e-3


def test_mesh_without_duplicates_prefers_no_weld():
    pos, faces = jittered_cylinder(seam=False)
    stored = reference_normals(pos, faces, "angle", True)
    scheme = detect_normal_scheme(pos, faces, stored)
    # No duplicate positions: weld and no-weld are the same function; the cheaper one wins.
    assert (scheme.weighting, scheme.weld) == ("angle", False)
    assert scheme.reproduces


def test_custom_normals_get_closest_scheme_and_reproduces_false():
    pos, faces = jittered_sphere()
    stored = reference_normals(pos, faces, "angle", True)
    rng = np.random.default_rng(7)
    stored = stored + 0.05 * rng.standard_normal(stored.shape)  # "edited" normals, ~3 deg
    scheme = detect_normal_scheme(pos, faces, stored)
    assert not scheme.reproduces
    assert scheme.max_angle_deg > 1.0
    best = min(scheme.candidates.values(), key=lambda v: v[1])
    assert scheme.mean_angle_deg == best[1]


def test_no_triangles_gives_nan_scheme():
    pos = np.zeros((4, 3))
    scheme = detect_normal_scheme(pos, np.zeros((0, 3), np.int64), np.tile([0, 0, 1.0], (4, 1)))
    assert not scheme.reproduces and np.isnan(scheme.max_angle_deg)


# ------------------------------------------------------------------------------ normal_deltas


def _scheme(weighting, weld):
    return NormalScheme(weighting, weld, 0.0, 0.0, True)


def _bump(pos, center, radius, amount):
    w = np.clip(1 - np.linalg.norm(pos - center, axis=1) / radius, 0, None) ** 2
    return amount * w[:, None] * pos  # radial push, zero outside the radius


@pytest.mark.parametrize("weighting,weld", CANDIDATES)
def test_zero_delta_gives_exact_zero(weighting, weld):
    pos, faces = jittered_sphere()
    out = normal_deltas(pos, faces, np.zeros_like(pos), _scheme(weighting, weld))
    assert out.dtype == np.float64 and np.array_equal(out, np.zeros_like(pos))
    assert not np.signbit(out).any()  # +0.0, not -0.0


@pytest.mark.parametrize("mesh", MESHES)
@pytest.mark.parametrize("weighting,weld", CANDIDATES)
def test_stored_plus_delta_is_recomputed_normal_of_deformed_mesh(mesh, weighting, weld):
    pos, faces = MESHES[mesh](seam=True)
    stored = reference_normals(pos, faces, weighting, weld).astype(np.float32).astype(float)
    scheme = detect_normal_scheme(pos, faces, stored)
    assert scheme.reproduces
    # A bump centred on the seam (x > 0, y ~ 0) so welding matters.
    d = _bump(pos, np.array([1.0, 0.0, 0.2]), 0.8, 0.3)
    assert 0 < np.count_nonzero(np.any(d != 0, axis=1)) < len(pos) // 3
    delta = normal_deltas(pos, faces, d, scheme)
    want = vertex_normals(pos + d, faces, weighting=weighting, weld=weld)
    # float32 storage of the base normals is the only error left (~6e-8).
    np.testing.assert_allclose(stored + delta, want, atol=1e-6, rtol=0)

    # Sparsity: non-zero rows are the vertices whose recomputed normal changed by more than
    # rounding noise (min_delta = 1e-7; the band around it is left to either side).
    base = vertex_normals(pos, faces, weighting=weighting, weld=weld, groups=weld_groups(pos))
    change = np.max(np.abs(want - base), axis=1)
    nonzero = np.any(delta != 0, axis=1)
    assert np.all(nonzero[change > 1.1e-7]) and not np.any(nonzero[change < 0.9e-7])
    assert nonzero.sum() > 20


def test_uniformly_scaled_region_keeps_its_normals_exactly_zero():
    pos, faces = jittered_sphere(seam=True)
    inside = pos[:, 2] > 0.3
    d = np.where(inside[:, None], 0.01 * pos, 0.0)  # the cap scaled by 1.01 about the origin
    for weighting, weld in CANDIDATES:
        delta = normal_deltas(pos, faces, d, _scheme(weighting, weld))
        nonzero = np.any(delta != 0, axis=1)
        # Interior of the cap: same shape, same normals, exact zeros despite the recompute.
        ring = np.zeros(len(pos), bool)
        ring[faces[(~inside[faces]).any(axis=1)]] = True
        assert nonzero.any() and not np.any(nonzero[inside & ~ring])


def test_only_one_seam_copy_moved_still_welds():
    pos, faces = jittered_cylinder(seam=True)
    g = weld_groups(pos)
    counts = np.bincount(g)
    dup = np.flatnonzero(counts[g] == 2)
    first = dup[0]
    d = np.zeros_like(pos)
    d[first] = [0.1, 0.05, 0.0]  # only one of the two copies (the sculpt split the seam)
    scheme = _scheme("area", True)
    delta = normal_deltas(pos, faces, d, scheme)
    want = vertex_normals(pos + d, faces, weighting="area", weld=True, groups=g)
    base = vertex_normals(pos, faces, weighting="area", weld=True, groups=g)
    np.testing.assert_allclose(base + delta, want, atol=1e-12, rtol=0)
    twin = dup[(g[dup] == g[first]) & (dup != first)][0]
    assert np.any(delta[twin] != 0)  # the unmoved copy's normal follows too


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    frac=st.floats(0.01, 0.6),
    scale=st.floats(1e-4, 0.3),
    scheme_i=st.integers(0, len(CANDIDATES) - 1),
)
def test_random_sparse_deformations_match_full_recompute(seed, frac, scale, scheme_i):
    pos, faces = jittered_sphere(seam=True)
    rng = np.random.default_rng(seed)
    moved = rng.random(len(pos)) < frac
    d = np.where(moved[:, None], scale * rng.standard_normal(pos.shape), 0.0)
    weighting, weld = CANDIDATES[scheme_i]
    g = weld_groups(pos)  # the base mesh's groups: copies may now have moved apart
    base = vertex_normals(pos, faces, weighting=weighting, weld=weld, groups=g)
    want = vertex_normals(pos + d, faces, weighting=weighting, weld=weld, groups=g)
    # Without the noise floor the local recompute equals the full one to rounding...
    exact = normal_deltas(pos, faces, d, _scheme(weighting, weld), min_delta=0.0)
    np.testing.assert_allclose(base + exact, want, atol=1e-12, rtol=0)
    # ...and the default floor costs at most min_delta per component.
    delta = normal_deltas(pos, faces, d, _scheme(weighting, weld))
    np.testing.assert_allclose(base + delta, want, atol=1e-7 + 1e-12, rtol=0)
    # Nothing outside the one-ring of the moved vertices (closed over weld groups).
    ring = np.zeros(len(pos), bool)
    ring[faces[moved[faces].any(axis=1)]] = True
    if weld:
        ring = np.isin(g, g[ring])
    assert not np.any(exact[~ring] != 0)


def test_rejects_bad_shapes_and_nan():
    pos, faces = jittered_cylinder()
    with pytest.raises(ValueError):
        normal_deltas(pos, faces, np.zeros((3, 3)), _scheme("area", False))
    bad = np.zeros_like(pos)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        normal_deltas(pos, faces, bad, _scheme("area", False))
    with pytest.raises(ValueError):
        vertex_normals(pos, faces + len(pos))
    with pytest.raises(ValueError):
        vertex_normals(pos, faces, weighting="cotangent")  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ tangents


def _tangents_for(normals, rng):
    """Unit tangents orthogonal to the normals, with random handedness."""
    ref = np.where(np.abs(normals[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(normals, ref)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    w = rng.choice([-1.0, 1.0], size=(len(t), 1))
    return np.hstack([t, w])


@pytest.mark.parametrize("weighting,weld", [("area", False), ("angle", True)])
def test_tangents_stay_orthonormal_to_new_normal(weighting, weld):
    pos, faces = jittered_sphere(seam=True)
    rng = np.random.default_rng(3)
    n = vertex_normals(pos, faces, weighting=weighting, weld=weld)
    live = np.linalg.norm(n, axis=1) > 0
    n[~live] = [0.0, 0.0, 1.0]  # no vertex of this mesh lacks a normal, but be explicit
    tan = _tangents_for(n, rng)
    d = _bump(pos, np.array([0.0, 1.0, 0.0]), 0.9, 0.4)
    dn = normal_deltas(pos, faces, d, _scheme(weighting, weld))
    dt = tangent_deltas(n, tan, dn)
    rows = np.any(dn != 0, axis=1)
    assert rows.sum() > 10
    new_n = (n + dn)[rows]
    new_n /= np.linalg.norm(new_n, axis=1, keepdims=True)
    new_t = tan[rows, :3] + dt[rows]
    np.testing.assert_allclose(np.linalg.norm(new_t, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.sum(new_n * new_t, axis=1), 0.0, atol=1e-6)
    # The tangent turns only as much as it must: it stays within the normal's turn angle.
    assert np.all(_angles_deg(new_t, tan[rows, :3]) <= _angles_deg(new_n, n[rows]) + 1e-9)
    assert np.array_equal(dt[~rows], np.zeros_like(dt[~rows]))
    assert dt.shape == (len(pos), 3)


def test_tangent_parallel_to_new_normal_gets_zero_delta():
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    tan = np.array([[1.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, -1.0]])
    dn = np.array([[1.0, 0.0, -1.0], [0.0, 0.0, 0.0]])  # first normal turns onto the tangent
    dt = tangent_deltas(n, tan, dn)
    assert np.array_equal(dt, np.zeros((2, 3)))


def test_shared_region_gives_the_same_deltas_as_one_call_per_target() -> None:
    """normal_deltas_shared == normal_deltas per target, bit for bit, for targets with
    overlapping and disjoint supports, welded or not."""
    from psdbake.bake.targets.normals import normal_deltas_shared

    rng = np.random.default_rng(5)
    p, tri = jittered_sphere(n_lat=12, n_lon=16, seam=True, seed=3)
    for weld in (False, True):
        scheme = _scheme("angle", weld)
        d = np.zeros((3, len(p), 3))
        d[0, :40] = rng.normal(size=(40, 3)) * 0.01
        d[1, 30:70] = rng.normal(size=(40, 3)) * 0.01
        d[2, -10:] = rng.normal(size=(10, 3)) * 0.01
        shared = normal_deltas_shared(p, tri, d, scheme)
        for m in range(3):
            assert np.array_equal(shared[m], normal_deltas(p, tri, d[m], scheme))

"""The targets stage as it was before issue 11 part D (all targets' full-mesh deltas held,
then every accessor appended), kept as the reference the streamed path must reproduce
byte for byte (``tests/test_bake_memory.py``).

Frozen: it imports nothing from psdbake (issue 28). The normal-scheme choice, the normal
and tangent deltas (the row-layout code of ``psdbake.bake.normals`` at dc05e38, before
the structure-of-arrays rewrite) and the accessor encoding (``gltf.encoding.add_accessor``
at 857604a, before the streamed encoder; here only its float32 VEC3 vertex-attribute
case) are copies, so a change of the package cannot move the reference with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tests.reference_normals import (
    CANDIDATES,
    _face_contributions,
    _normalize,
    candidate_errors,
    weld_groups,
)

#: normal deltas share one region when the union of moved vertices is at most this many
#: times the largest target's (the value of psdbake.bake.targets.SHARED_REGION then)
SHARED_REGION = 2
ARRAY_BUFFER = 34962
FLOAT = 5126
#: UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT with their item sizes
SPARSE_INDEX_TYPES = ((5121, np.uint8), (5123, np.uint16), (5125, np.uint32))
#: candidates whose mean angles differ by less than this (degrees) tie; within this max
#: angle (degrees) a recipe reproduces the stored normals
TIE_DEG, TOLERANCE_DEG = 1e-6, 0.1


@dataclass(frozen=True)
class Scheme:
    weighting: str
    weld: bool
    max_angle_deg: float
    reproduces: bool


@dataclass(frozen=True)
class TargetData:
    """One new morph target over the whole mesh: name and attribute -> (V, 3) deltas."""

    name: str
    attributes: dict[str, np.ndarray]


def detect_scheme(positions: np.ndarray, triangles: np.ndarray, normals: np.ndarray) -> Scheme:
    """The first recipe (preference order) within TIE_DEG of the smallest mean angle."""
    results = candidate_errors(positions, triangles, normals)
    means = np.array([results[c][1] for c in CANDIDATES])
    if np.all(np.isnan(means)):
        return Scheme("area", False, float("nan"), False)
    best = CANDIDATES[int(np.flatnonzero(means <= np.nanmin(means) + TIE_DEG)[0])]
    max_deg = results[best][0]
    return Scheme(best[0], best[1], max_deg, bool(max_deg <= TOLERANCE_DEG))


def target_data(prep: Any, enc: Any, names: list[str]) -> list[TargetData]:
    """Full-mesh POSITION deltas plus NORMAL/TANGENT deltas recomputed like the mesh's."""
    mesh = prep.rig.mesh
    scheme = None
    if mesh.normals is not None and mesh.triangles.size:
        scheme = detect_scheme(mesh.positions, mesh.triangles, mesh.normals)
        if not scheme.reproduces:
            prep.warnings.append(
                f"the mesh's normals match no standard recipe (closest: {scheme.weighting}"
                f"{', welded' if scheme.weld else ''}, max {scheme.max_angle_deg:.2g} deg off);"
                " normal deltas carry the shape change onto them"
            )
    p = np.asarray(mesh.positions, dtype=np.float64)
    groups = weld_groups(p) if scheme is not None and scheme.weld else None
    # what is stored is float32: normals follow the stored shape, not the float64 one
    positions = np.zeros((len(names), mesh.vertex_count, 3), dtype=np.float32)
    for m in range(len(names)):
        positions[m, enc.support] = enc.targets[m]
    # output.weights: unit (issue 23): the normals are those of the signed targets d_k,
    # mixed linearly (target k = s_k d_k: s_k times its own; the constant: sum_k a_k times)
    unit = getattr(enc, "unit", None)
    shapes = positions
    if unit is not None:
        shapes = np.zeros((unit.low.size, mesh.vertex_count, 3), dtype=np.float32)
        for k in range(unit.low.size):
            shapes[k, enc.support] = enc.targets[k] / unit.span[k]
    normal_dtype = np.float64 if mesh.tangents is not None else np.float32
    shared = None
    moved = np.any(positions != 0, axis=2)  # (M, V)
    union = int(moved.any(axis=0).sum())
    if scheme is not None and union <= SHARED_REGION * max(moved.sum(axis=1).max(initial=0), 1):
        shared = normal_deltas(p, mesh.triangles, shapes, scheme, groups).astype(normal_dtype)

    def signed(k: int) -> np.ndarray:
        if shared is not None:
            return shared[k]
        one = normal_deltas(p, mesh.triangles, shapes[k : k + 1], scheme, groups)
        return one[0].astype(normal_dtype)

    out = []
    for m, name in enumerate(names):
        attrs = {"POSITION": positions[m]}
        if scheme is not None:
            if unit is None:
                dn = signed(m)
            elif m < unit.low.size:
                dn = (unit.span[m] * signed(m)).astype(normal_dtype)
            else:
                dn = np.zeros((mesh.vertex_count, 3), dtype=normal_dtype)
                for k in np.flatnonzero(unit.low):
                    dn += unit.low[k] * signed(k)
            attrs["NORMAL"] = dn
            if mesh.tangents is not None:
                attrs["TANGENT"] = tangent_deltas(mesh.normals, mesh.tangents, dn)
        out.append(TargetData(name, attrs))
    return out


def normal_deltas(
    p: np.ndarray,
    triangles: np.ndarray,
    d: np.ndarray,
    scheme: Scheme,
    groups: np.ndarray | None,
    min_delta: float = 1e-7,
) -> np.ndarray:
    """``N(p + d_m) - N(p)`` per target (M, V, 3) float64, over the faces touching the
    moved vertices (and their weld groups); rows below ``min_delta`` are exactly zero."""
    tri = np.asarray(triangles, dtype=np.int64)
    out = np.zeros(d.shape)
    moved = np.any(d != 0, axis=(0, 2))
    if not moved.any() or len(tri) == 0:
        return out
    group = groups if scheme.weld else np.arange(len(p), dtype=np.int64)
    touched = np.zeros(len(p), dtype=bool)
    touched[tri[moved[tri].any(axis=1)]] = True
    if scheme.weld:
        g_touched = np.zeros(int(group.max()) + 1, dtype=bool)
        g_touched[group[touched]] = True
        touched = g_touched[group]
    sub = tri[touched[tri].any(axis=1)]
    local_ids, local = np.unique(group[sub], return_inverse=True)
    local = local.reshape(sub.shape)

    def normals(q: np.ndarray) -> np.ndarray:
        contrib = _face_contributions(q, sub, scheme.weighting)
        ids = local.reshape(-1)
        sums = [np.bincount(ids, weights=contrib[:, k], minlength=len(local_ids)) for k in range(3)]
        return _normalize(np.stack(sums, axis=1).astype(np.float64, copy=False))

    before = normals(p)
    rows = np.flatnonzero(touched)
    at = np.searchsorted(local_ids, group[rows])
    for m in range(d.shape[0]):
        delta = (normals(p + d[m].astype(np.float64)) - before)[at]
        delta[np.max(np.abs(delta), axis=1) < min_delta] = 0.0
        out[m, rows] = delta
    return out


def tangent_deltas(normals: np.ndarray, tangents: np.ndarray, dn: np.ndarray) -> np.ndarray:
    """TANGENT deltas (xyz) keeping the frame orthonormal: ``t' = normalize(t - (n'.t) n')``
    with ``n' = normalize(n + dn)``; zero where dn is zero or t is parallel to n'."""
    n = np.asarray(normals, dtype=np.float64)
    t4 = np.asarray(tangents, dtype=np.float64)
    dn = np.asarray(dn, dtype=np.float64)
    out = np.zeros_like(n)
    rows = np.flatnonzero(np.any(dn != 0, axis=1))
    if len(rows) == 0:
        return out
    new_n = _normalize(n[rows] + dn[rows])
    t = t4[rows, :3]
    proj = t - np.sum(new_n * t, axis=1, keepdims=True) * new_n
    length = np.linalg.norm(proj, axis=1, keepdims=True)
    ok = length[:, 0] > 1e-12
    new_t = np.where(ok[:, None], proj / np.where(ok[:, None], length, 1.0), t)
    out[rows] = new_t - t
    return out


def add_targets(
    doc: Any,
    mesh_index: int,
    primitive_ranges: list[tuple[int, int]],
    targets: list[TargetData],
    *,
    sparse: str = "auto",
) -> int:
    """Append ``targets`` to every primitive of the mesh; return the first new target index.

    A primitive gets only the attributes it has (NORMAL / TANGENT deltas where it has
    NORMAL / TANGENT); POSITION always, with min/max.
    """
    mesh = doc.json["meshes"][mesh_index]
    prims = mesh["primitives"]
    first = len(prims[0].get("targets", []))
    for prim, (start, stop) in zip(prims, primitive_ranges, strict=True):
        prim_targets = prim.setdefault("targets", [])
        for target in targets:
            entry: dict[str, int] = {}
            for attr, delta in target.attributes.items():
                if attr != "POSITION" and attr not in prim["attributes"]:
                    continue
                entry[attr] = add_vec3(
                    doc, np.asarray(delta[start:stop]), min_max=attr == "POSITION", sparse=sparse
                )
            prim_targets.append(entry)
    return first


def add_vec3(doc: Any, data: np.ndarray, *, min_max: bool, sparse: str) -> int:
    """A float32 VEC3 vertex-attribute accessor: dense, or sparse (smallest index type)
    where that takes fewer bytes (``auto``); all zeros with ``auto`` or ``always``: no
    bufferView and no sparse (the spec's zeros)."""
    stored = data.astype(np.float32)
    assert stored.ndim == 2 and stored.shape[1] == 3 and len(stored) and np.isfinite(stored).all()
    count, nbytes = len(stored), 12
    nonzero = np.flatnonzero(np.any(stored != 0, axis=1))
    index = None
    if sparse != "never":
        max_index = int(nonzero[-1]) if len(nonzero) else 0
        index = next(t for t in SPARSE_INDEX_TYPES if max_index <= np.iinfo(t[1]).max)
        sparse_bytes = -(-len(nonzero) * index[1]().itemsize // 4) * 4 + len(nonzero) * nbytes
        if sparse != "always" and sparse_bytes >= count * nbytes:
            index = None
    acc: dict = {}
    acc_sparse = None
    if index is not None and len(nonzero):
        ind_view = _append_view(doc, nonzero.astype(index[1]).tobytes())
        val_view = _append_view(doc, stored[nonzero].tobytes())
        acc_sparse = {
            "count": len(nonzero),
            "indices": {"bufferView": ind_view, "componentType": index[0]},
            "values": {"bufferView": val_view},
        }
    elif index is None:
        acc["bufferView"] = _append_view(doc, stored.tobytes(), target=ARRAY_BUFFER)
    acc["componentType"] = FLOAT
    acc["count"] = count
    acc["type"] = "VEC3"
    if min_max:
        acc["max"] = stored.max(axis=0).tolist()
        acc["min"] = stored.min(axis=0).tolist()
    if acc_sparse is not None:
        acc["sparse"] = acc_sparse
    accessors = doc.json.setdefault("accessors", [])
    accessors.append(acc)
    return len(accessors) - 1


def _append_view(doc: Any, data: bytes, *, target: int | None = None) -> int:
    """Append ``data`` to buffer 0 at a 4-byte aligned offset as a new bufferView."""
    if not doc.json.get("buffers"):
        doc.json["buffers"] = [{"byteLength": 0}]
        doc.buffers = [bytearray()]
    if not isinstance(doc.buffers[0], bytearray):
        doc.buffers[0] = bytearray(doc.buffers[0])
    buf = doc.buffers[0]
    buf.extend(b"\0" * (-len(buf) % 4))
    view: dict = {"buffer": 0, "byteOffset": len(buf), "byteLength": len(data)}
    buf.extend(data)
    doc.json["buffers"][0]["byteLength"] = len(buf)
    if target is not None:
        view["target"] = target
    views = doc.json.setdefault("bufferViews", [])
    views.append(view)
    return len(views) - 1

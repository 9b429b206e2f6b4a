"""The targets stage as it was before issue 11 part D (all targets' full-mesh deltas held,
then every accessor appended), kept as the reference the streamed path must reproduce
byte for byte (``tests/test_bake_memory.py``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psdbake.bake.encode import Encoding
from psdbake.bake.normals import (
    detect_normal_scheme,
    normal_deltas,
    normal_deltas_shared,
    tangent_deltas,
    weld_groups,
)
from psdbake.bake.state import Prepared
from psdbake.bake.targets import SHARED_REGION
from psdbake.bake.threads import worker_count
from psdbake.gltf.accessors import ARRAY_BUFFER
from psdbake.gltf.document import Document
from psdbake.gltf.encoding import SparseMode, add_accessor


@dataclass(frozen=True)
class TargetData:
    """One new morph target over the whole mesh: name and attribute -> (V, 3) deltas."""

    name: str
    attributes: dict[str, np.ndarray]


def target_data(prep: Prepared, enc: Encoding, names: list[str]) -> list[TargetData]:
    """Full-mesh POSITION deltas plus NORMAL/TANGENT deltas recomputed like the mesh's."""
    mesh = prep.rig.mesh
    scheme = None
    if mesh.normals is not None and mesh.triangles.size:
        scheme = detect_normal_scheme(mesh.positions, mesh.triangles, mesh.normals)
        if not scheme.reproduces:
            prep.warnings.append(
                f"the mesh's normals match no standard recipe (closest: {scheme.weighting}"
                f"{', welded' if scheme.weld else ''}, max {scheme.max_angle_deg:.2g} deg off);"
                " normal deltas carry the shape change onto them"
            )
    groups = weld_groups(mesh.positions) if scheme is not None and scheme.weld else None
    # What is stored is float32: normals follow the stored shape, not the float64 one.
    # Held as float32 (the writer's values exactly), converted per target where used.
    positions = np.zeros((len(names), mesh.vertex_count, 3), dtype=np.float32)
    for m in range(len(names)):  # one target at a time: no second full-size copy
        positions[m, enc.support] = enc.targets[m]
    # output.weights: unit (psdbake.bake.encode_unit): the normals are those of the signed
    # targets, mixed linearly (target k: s_k times its own, the constant: sum_k a_k times)
    unit = enc.unit
    shapes = positions
    if unit is not None:
        shapes = np.zeros((unit.low.size, mesh.vertex_count, 3), dtype=np.float32)
        for k in range(unit.low.size):
            shapes[k, enc.support] = enc.targets[k] / unit.span[k]
    # NORMAL deltas are stored as float32 too; TANGENT deltas are computed from the
    # float64 ones, so with tangents they stay float64
    normal_dtype = np.float64 if mesh.tangents is not None else np.float32
    shared = None
    moved = np.any(positions != 0, axis=2)  # (M, V): the stored targets decide the region
    union = int(moved.any(axis=0).sum())
    if scheme is not None and union <= SHARED_REGION * max(moved.sum(axis=1).max(initial=0), 1):
        # the targets share most of their support (a WPSD basis, or examples that all move
        # the same region): one region, one incidence matrix, the targets on both cores
        shared = normal_deltas_shared(
            mesh.positions,
            mesh.triangles,
            shapes,
            scheme,
            groups=groups,
            workers=worker_count(),
            dtype=normal_dtype,
        )
    out = []
    for m, name in enumerate(names):
        attrs = {"POSITION": positions[m]}
        if scheme is not None:

            def signed(k: int) -> np.ndarray:
                if shared is not None:
                    return shared[k]
                return normal_deltas(
                    mesh.positions, mesh.triangles, shapes[k], scheme, groups=groups
                )

            if unit is None:
                dn = signed(m)
            elif m < unit.low.size:
                dn = unit.span[m] * signed(m)
            else:
                dn = np.zeros((mesh.vertex_count, 3), dtype=normal_dtype)
                for k in np.flatnonzero(unit.low):
                    dn += unit.low[k] * signed(k)
            dn = dn.astype(normal_dtype, copy=False)
            attrs["NORMAL"] = dn
            if mesh.tangents is not None and mesh.normals is not None:
                attrs["TANGENT"] = tangent_deltas(mesh.normals, mesh.tangents, dn)
        out.append(TargetData(name, attrs))
    return out


def add_targets(
    doc: Document,
    mesh_index: int,
    primitive_ranges: list[tuple[int, int]],
    targets: list[TargetData],
    *,
    sparse: SparseMode = "auto",
) -> int:
    """Append ``targets`` to every primitive of the mesh; return the first new target index.

    A primitive gets only the attributes it has (NORMAL / TANGENT deltas where the primitive
    has NORMAL / TANGENT); POSITION always, with min/max. Zero deltas become accessors with
    no bufferView (the spec's zeros), non-zero ones sparse where that is smaller.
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
                entry[attr] = add_accessor(
                    doc,
                    np.asarray(delta[start:stop], dtype=np.float32),
                    target=ARRAY_BUFFER,
                    min_max=attr == "POSITION",
                    sparse=sparse,
                )
            prim_targets.append(entry)
    return first

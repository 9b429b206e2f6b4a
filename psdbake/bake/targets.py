"""The targets stage: each new morph target's POSITION, NORMAL and TANGENT deltas.

POSITION deltas are the encoding's targets (bind space, model units). NORMAL deltas are
recomputed from the corrected shape with the recipe that reproduces the mesh's own normals
(:mod:`psdbake.bake.normals`); the targets share one normal region when their moved
vertices overlap enough (``SHARED_REGION``), which costs one pass for all of them.
TANGENT deltas keep each tangent orthogonal to its corrected normal.
"""

from __future__ import annotations

import numpy as np

from psdbake.bake import write
from psdbake.bake.encode import Encoding
from psdbake.bake.normals import (
    detect_normal_scheme,
    normal_deltas,
    normal_deltas_shared,
    tangent_deltas,
    weld_groups,
)
from psdbake.bake.state import Prepared
from psdbake.bake.threads import worker_count

#: normal deltas share one region when the targets' union of moved vertices is at most
#: this many times the largest target's (else each target gets its own, smaller region)
SHARED_REGION = 2


def target_data(prep: Prepared, enc: Encoding, names: list[str]) -> list[write.TargetData]:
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
    # NORMAL deltas are stored as float32 too; TANGENT deltas are computed from the
    # float64 ones, so with tangents they stay float64
    normal_dtype = np.float64 if mesh.tangents is not None else np.float32
    shared = None
    moved = np.any(positions != 0, axis=2)  # (M, V)
    union = int(moved.any(axis=0).sum())
    if scheme is not None and union <= SHARED_REGION * max(moved.sum(axis=1).max(initial=0), 1):
        # the targets share most of their support (a WPSD basis, or examples that all move
        # the same region): one region, one incidence matrix, the targets on both cores
        shared = normal_deltas_shared(
            mesh.positions,
            mesh.triangles,
            positions,
            scheme,
            groups=groups,
            workers=worker_count(),
            dtype=normal_dtype,
        )
    out = []
    for m, name in enumerate(names):
        attrs = {"POSITION": positions[m]}
        if scheme is not None:
            dn = (
                shared[m]
                if shared is not None
                else normal_deltas(
                    mesh.positions, mesh.triangles, positions[m], scheme, groups=groups
                )
            )
            attrs["NORMAL"] = dn
            if mesh.tangents is not None and mesh.normals is not None:
                attrs["TANGENT"] = tangent_deltas(mesh.normals, mesh.tangents, dn)
        out.append(write.TargetData(name, attrs))
    return out

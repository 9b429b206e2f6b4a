"""The targets stage: each new morph target's POSITION, NORMAL and TANGENT deltas.

POSITION deltas are the encoding's targets (bind space, model units). NORMAL deltas are
recomputed from the corrected shape with the recipe that reproduces the mesh's own normals
(:mod:`psdbake.bake.targets.normals`); the targets share one normal region when their moved
vertices overlap enough (``SHARED_REGION``), which costs one pass for all of them.
TANGENT deltas keep each tangent orthogonal to its corrected normal.

Streamed (issue 11): one target at a time, on :func:`worker_count` threads, its full-mesh
deltas are built, encoded per primitive (:func:`psdbake.gltf.encoding.encode_accessor`:
float32, sparse where smaller, POSITION min/max) and dropped; the main thread appends the
accessors in the order of one pass per primitive over the targets
(:func:`psdbake.bake.write.document.append_targets`). So what is held is the encoded bytes waiting
for their turn (at most the output's share of the later primitives), not (M, V, 3) float
deltas; each target is computed the same way on any thread, so the bytes do not depend on
the thread count.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from psdbake.bake.encode.encoding import Encoding
from psdbake.bake.state import Prepared
from psdbake.bake.targets.fallback import WARN_DEG, FallbackMeter
from psdbake.bake.targets.normals import (
    NormalScheme,
    SharedRegion,
    normal_deltas,
    shared_region,
    tangent_deltas,
    vertex_normals,
    weld_groups,
)
from psdbake.bake.targets.scheme import detect_normal_scheme
from psdbake.bake.threads import worker_count
from psdbake.bake.write import document as write
from psdbake.gltf.accessors import ARRAY_BUFFER
from psdbake.gltf.encoding import Encoded, SparseMode, encode_accessor, nonzero_rows

#: normal deltas share one region when the targets' union of moved vertices is at most
#: this many times the largest target's (else each target gets its own, smaller region)
SHARED_REGION = 2
#: normal deltas below this (about one float32 ulp of a unit vector) are stored as 0
NORMAL_MIN_DELTA = 1e-7


@dataclass(frozen=True)
class PendingScheme:
    """The normal-scheme detection running on a thread of its own (:func:`detect_soon`)."""

    future: Future[NormalScheme]

    def result(self) -> NormalScheme:
        """The scheme (waits for it; raises what the detection raised)."""
        return self.future.result()


@contextmanager
def detect_soon(prep: Prepared, enabled: bool = True) -> Iterator[PendingScheme | None]:
    """Start the mesh's normal-scheme detection on a thread of its own (it reads only the
    bind mesh), so that it overlaps the stages before the targets stage instead of
    running serially inside it; yields None when there is nothing to detect, one worker,
    or not ``enabled``. Leaving the block, normally or by an error, stops the detection at
    its next vertex block and waits for its thread: no work outlives the bake."""
    mesh = prep.rig.mesh
    if not enabled or mesh.normals is None or not mesh.triangles.size or worker_count() == 1:
        yield None
        return
    from concurrent.futures import ThreadPoolExecutor

    stop = threading.Event()
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="psdbake-normals")
    try:
        future = pool.submit(
            detect_normal_scheme, mesh.positions, mesh.triangles, mesh.normals, stop=stop
        )
        yield PendingScheme(future)
    finally:
        stop.set()  # a finished detection ignores it; a running one ends at its next block
        pool.shutdown(wait=True)


def write_targets(
    prep: Prepared,
    enc: Encoding,
    names: list[str],
    *,
    sparse: SparseMode = "auto",
    pending: PendingScheme | None = None,
) -> int:
    """Append the new targets (POSITION deltas with min/max; NORMAL/TANGENT deltas
    recomputed like the mesh's, where a primitive has them) to every primitive of the
    mesh; returns the first new target index. ``pending``: the detection started by
    :func:`detect_soon` (else it runs here)."""
    mesh = prep.rig.mesh
    scheme = _normal_scheme(prep, pending)
    build = _TargetBuilder(prep, enc, scheme)
    prims = prep.doc.json["meshes"][mesh.index]["primitives"]
    have = [set(prim["attributes"]) for prim in prims]

    def one(m: int) -> list[list[tuple[str, Encoded]]]:
        attrs = build(m)
        return [
            [
                (
                    attr,
                    encode_accessor(
                        np.asarray(delta[start:stop], dtype=np.float32),
                        target=ARRAY_BUFFER,
                        min_max=attr == "POSITION",
                        sparse=sparse,
                    ),
                )
                for attr, delta in attrs.items()
                if attr == "POSITION" or attr in have[p]
            ]
            for p, (start, stop) in enumerate(mesh.primitive_ranges)
        ]

    workers = worker_count()
    if workers > 1 and len(names) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            # map yields in target order: the accessor order does not depend on threads
            first = write.append_targets(prep.doc, mesh.index, pool.map(one, range(len(names))))
    else:
        first = write.append_targets(prep.doc, mesh.index, map(one, range(len(names))))
    _fallback_warning(prep, scheme, build.meter, names)
    return first


def _fallback_warning(
    prep: Prepared, scheme: NormalScheme | None, meter: FallbackMeter | None, names: list[str]
) -> None:
    """Where the mesh's normals match no recipe: a warning only when the NORMAL deltas
    are measurably off (:data:`fallback.WARN_DEG`), saying by how much and what to do."""
    if scheme is None or meter is None or meter.worst[0] <= WARN_DEG:
        return
    angle, target = meter.worst
    prep.warnings.append(
        f"the mesh's normals match no standard recipe (closest: {scheme.weighting}"
        f"{', welded' if scheme.weld else ''}, max {scheme.max_angle_deg:.2g} deg off): the "
        f"NORMAL deltas of target {names[target]!r} leave its normals up to {angle:.2g} deg "
        "from the authored normals turned with the surface; export the mesh with normals "
        "its DCC recomputes (smooth shading, no custom split normals) for exact NORMAL "
        "deltas, or keep these where the shading looks right"
    )


def _normal_scheme(prep: Prepared, pending: PendingScheme | None) -> NormalScheme | None:
    """The recipe that reproduces the mesh's normals (else the closest), or None when the
    mesh has no normals (no NORMAL deltas then)."""
    mesh = prep.rig.mesh
    if mesh.normals is None or not mesh.triangles.size:
        return None
    if pending is not None:  # the same function on the same arrays: the same result
        scheme = pending.result()
    else:
        scheme = detect_normal_scheme(mesh.positions, mesh.triangles, mesh.normals)
    return scheme  # not reproduced: measured per target, warned after them (fallback.py)


class _TargetBuilder:
    """One target's full-mesh deltas: ``POSITION`` the encoding's target as stored
    (float32: the normals follow the stored shape, not the float64 one), ``NORMAL`` the
    recomputed normals' change (a unit encoding's: the signed targets' changes mixed
    linearly, :mod:`psdbake.bake.encode.unit`), ``TANGENT`` where the mesh has tangents."""

    def __init__(self, prep: Prepared, enc: Encoding, scheme: NormalScheme | None) -> None:
        mesh = prep.rig.mesh
        self.mesh, self.enc, self.scheme = mesh, enc, scheme
        self.groups = weld_groups(mesh.positions) if scheme is not None and scheme.weld else None
        # NORMAL deltas are stored as float32 too; TANGENT deltas are computed from the
        # float64 ones, so with tangents they stay float64
        self.normal_dtype = np.float64 if mesh.tangents is not None else np.float32
        self.shared = False
        self.region: SharedRegion | None = None
        self.meter: FallbackMeter | None = None
        if scheme is None:
            return
        if not scheme.reproduces and mesh.normals is not None:  # the fallback, measured
            recipe = vertex_normals(
                mesh.positions,
                mesh.triangles,
                weighting=scheme.weighting,
                weld=scheme.weld,
                groups=self.groups,
            )
            self.meter = FallbackMeter(mesh.normals, recipe)
        moved = (
            np.stack([_moved(t) for t in enc.targets])  # (M, S)
            if len(enc.targets)
            else np.zeros((0, enc.support.size), dtype=bool)
        )
        union = moved.any(axis=0)
        # the targets share most of their support (a WPSD basis, or examples that all
        # move the same region): one region, one incidence matrix for all of them
        if int(union.sum()) <= SHARED_REGION * max(moved.sum(axis=1).max(initial=0), 1):
            self.shared = True
            full = np.zeros(mesh.vertex_count, dtype=bool)
            full[enc.support[union]] = True
            self.region = shared_region(
                np.asarray(mesh.positions, dtype=np.float64),
                np.asarray(mesh.triangles, dtype=np.int64),
                full,
                scheme,
                self.groups,
            )

    def __call__(self, m: int) -> dict[str, np.ndarray]:
        mesh = self.mesh
        position = self._full(self.enc.targets[m])
        attrs: dict[str, np.ndarray] = {"POSITION": position}
        if self.scheme is None:
            return attrs
        unit = self.enc.unit
        dn: np.ndarray
        if unit is None:
            dn = self._normals(position)
        elif m < unit.low.size:  # s_m times the normal delta of the signed target
            dn = unit.span[m] * self._normals(self._full(self.enc.targets[m] / unit.span[m]))
        else:  # the constant target: sum_k a_k times the signed targets' normal deltas
            dn = np.zeros((mesh.vertex_count, 3), dtype=self.normal_dtype)
            for k in np.flatnonzero(unit.low):
                signed = self._full(self.enc.targets[k] / unit.span[k])
                dn += unit.low[k] * self._normals(signed)
        dn = dn.astype(self.normal_dtype, copy=False)
        attrs["NORMAL"] = dn
        if self.meter is not None:
            self.meter.add(m, dn)
        if mesh.tangents is not None and mesh.normals is not None:
            attrs["TANGENT"] = tangent_deltas(mesh.normals, mesh.tangents, dn)
        return attrs

    def _full(self, rows: np.ndarray) -> np.ndarray:
        """(V, 3) float32: a target's support rows as stored, zeros elsewhere."""
        if self.enc.support.size == self.mesh.vertex_count:  # sorted and unique: all
            return rows.astype(np.float32)
        position = np.zeros((self.mesh.vertex_count, 3), dtype=np.float32)
        position[self.enc.support] = rows
        return position

    def _normals(self, position: np.ndarray) -> np.ndarray:
        """The NORMAL delta of the shape ``position`` (V, 3) (the scheme's recipe)."""
        mesh, scheme = self.mesh, self.scheme
        assert scheme is not None
        if not self.shared:  # stored precision first: a unit target scales the stored one
            dn = normal_deltas(mesh.positions, mesh.triangles, position, scheme, groups=self.groups)
            return dn.astype(self.normal_dtype, copy=False)
        if self.region is not None and len(self.region.rows) == mesh.vertex_count:
            return self.region.deltas(position, NORMAL_MIN_DELTA).astype(self.normal_dtype)
        dn = np.zeros((mesh.vertex_count, 3), dtype=self.normal_dtype)
        if self.region is not None:
            dn[self.region.rows] = self.region.deltas(position, NORMAL_MIN_DELTA)
        return dn


def _moved(t: np.ndarray) -> np.ndarray:
    """(S,) bool: the rows of a (S, 3) target whose stored (float32) value is non-zero."""
    return nonzero_rows(t.astype(np.float32))

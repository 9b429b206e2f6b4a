"""Checks that catch the sculpt mistakes people make, before they bake into nonsense.

A sculpt ``S`` (V, 3) is the posed mesh as the artist wants it at an example pose. With
``P = LBS(b)`` the mesh skinned at that pose and ``R = LBS(p)`` the mesh at rest (both
world space, model units), a sound sculpt stays close to ``P``: its corrective ``S - P``
is a fix of the skinning, rarely larger than the skinning's own motion ``P - R``.

Reading (:func:`load_sculpt`, errors exit 2 and name the example's spec line):

- **Welding.** A sculpt with fewer vertices was welded (seams merged): matched through
  its faces when they are the mesh's triangles in order (any weld of coincident vertices),
  else, with one vertex per distinct bind position, in order of first occurrence; accepted
  with a warning when it agrees with the posed mesh (median distance under
  :data:`WELD_MATCH` of the diagonal), else an error says how to export without welding.
  Any other count: the mesh was welded or split since the sculpt was made (gltf-transform
  optimize, a Blender export), matched by posed position (:mod:`psdbake.bake.sculpts.match`),
  refused only when that is ambiguous.
- **Vertex order.** When the OBJ has faces, its polygon edges must be the mesh's triangle
  edges: below :data:`MIN_EDGE_MATCH` of them, the vertices were reordered (error).
- **Units and axes.** ``S`` is fitted as ``s Q P + t`` over the 48 signed axis permutations
  ``Q`` (least squares in ``s`` and ``t``). When the best non-trivial fit leaves less than
  :data:`SIMILARITY_GAIN` of the plain residual ``rms(S - P)`` and that residual is over
  :data:`FAR_OFF` of the diagonal, the sculpt is the posed mesh rescaled, re-axed (Y-up
  against Z-up) or moved: an error names the transform.
- **Seams.** Coincident vertices with identical skin weights (UV or normal seams) must stay
  coincident; a sculpt that moves them apart by more than the noise floor is averaged per
  group, with a warning.

The checks over all the examples together are in
:mod:`psdbake.bake.examples.pose_checks`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path

import numpy as np

from psdbake.bake.sculpts import seams
from psdbake.bake.sculpts.formats import SculptFile, map_positions, read_sculpt
from psdbake.bake.sculpts.match import rematch
from psdbake.bake.spec.rigging import BakeRig
from psdbake.errors import PsdbakeError

#: a welded sculpt is accepted when its matched vertices' median distance to the posed
#: mesh is under this fraction of the bounding-box diagonal
WELD_MATCH = 0.02
#: a sculpt may have at most this many times the mesh's vertices (one made before a tool
#: welded the mesh: sculpts.match)
MAX_SPLIT = 8
#: fewer OBJ polygon edges than this fraction found among the mesh's edges: reordered
MIN_EDGE_MATCH = 0.9
#: a similarity transform is named when it leaves under this share of the plain residual
SIMILARITY_GAIN = 0.1
#: ... and the plain residual is over this fraction of the diagonal
FAR_OFF = 0.02
#: most vertices the similarity and pose checks look at
SAMPLE = 4096

Fail = Callable[[str], PsdbakeError]
#: the mesh skinned at the example pose, at the given vertex indices: (rows,) -> (rows, 3)
Posed = Callable[[np.ndarray], np.ndarray]


# ----------------------------------------------------------------------------- reading
def load_sculpt(
    path: Path,
    rig: BakeRig,
    posed: Posed,
    name: str,
    floor: float,
    fail: Fail,
) -> tuple[np.ndarray, list[str]]:
    """The sculpt (V, 3) in the mesh's vertex order, checked as the module docstring says,
    and the warnings. ``posed(rows)`` is the mesh skinned at the example pose at those
    vertex indices (rows, 3): the checks pose only the vertices they compare (a sample,
    or every vertex of a welded file). ``floor`` the noise floor (model units);
    ``fail(message)`` builds the error to raise. A ``.npy`` sculpt comes back
    memory-mapped in its own float dtype unless seams were averaged (float64 then):
    converting it to float64 gives the values of a whole read."""
    sculpt = _read(path, rig.mesh.vertex_count)
    mesh = rig.mesh
    notes: list[str] = []
    positions, triangles, count = sculpt.positions, mesh.triangles, mesh.vertex_count
    if len(positions) != mesh.vertex_count:
        first, group = seams.groups(rig)
        owner = _weld_by_faces(sculpt, rig, group)
        if owner is None and len(positions) == len(first):
            owner = group  # one vertex per distinct position, in order of first occurrence
        if owner is not None:  # welded by the sculpting tool (an OBJ export)
            positions = _unweld(sculpt, rig, posed, fail, owner)
            # the welded file's faces index its own vertices: owner maps the mesh's to them
            triangles, count = owner[mesh.triangles], len(sculpt.positions)
            notes.append(
                f"example {name!r}: {path.name} is welded ({len(sculpt.positions)} vertices "
                f"for the mesh's {mesh.vertex_count}); matched by position. Export without "
                "merging vertices to keep seams apart"
            )
        else:  # the mesh was welded or split since the sculpt was made on it
            positions = rematch(sculpt.path, sculpt.positions, rig, posed, fail, WELD_MATCH)
            triangles = np.zeros((0, 3), dtype=np.int64)  # the sculpt's faces are not ours
            notes.append(
                f"example {name!r}: {path.name} has {len(sculpt.positions)} vertices, the "
                f"mesh {mesh.vertex_count} (welded or split since the sculpt was made); "
                "matched by posed position"
            )
    if sculpt.edges is not None and triangles.size:
        _check_order(sculpt.edges, triangles, count, path, fail)
    _check_similarity(positions, posed, seams.diagonal(rig), path, fail)
    positions, note = seams.close_seams(positions, rig, floor, name)
    return positions, notes + note


def _read(path: Path, vertices: int) -> SculptFile:
    """:func:`read_sculpt`, but a ``.npy`` file memory-mapped (:func:`map_positions`); a
    file with more than :data:`MAX_SPLIT` times the mesh's ``vertices`` is refused from its
    header or while it is read, before it is mapped or held (a sculpt made before a tool
    welded the mesh has more vertices than it: Fox 1,728 against 434 after gltf-transform
    optimize; a triangle soup welds to about a sixth)."""
    limit = MAX_SPLIT * vertices
    if path.suffix.lower() != ".npy":
        return read_sculpt(path, max_vertices=limit)
    return SculptFile(path, map_positions(path, max_vertices=limit), None)


def _unweld(
    sculpt: SculptFile, rig: BakeRig, posed: Posed, fail: Fail, owner: np.ndarray
) -> np.ndarray:
    """The welded sculpt spread back over the mesh's vertices (V, 3); ``owner`` (V,) the
    sculpt vertex of each mesh vertex: through the file's faces when they are the mesh's
    triangles in order (:func:`_weld_by_faces`, any weld that keeps every position), else
    one sculpt vertex per distinct bind position in order of first occurrence."""
    count, vertices = len(sculpt.positions), rig.mesh.vertex_count
    full = np.asarray(sculpt.positions, dtype=np.float64)[owner]
    off = np.median(np.linalg.norm(full - posed(np.arange(vertices)), axis=1))
    if off > WELD_MATCH * seams.diagonal(rig):
        raise fail(
            f"{sculpt.path}: has {count} vertices for the mesh's {vertices}: it was welded "
            "(seam vertices merged) and its order cannot be matched to the mesh; export "
            "without merging vertices (Blender: no Merge by Distance; keep vertex order)"
        )
    return full


def _weld_by_faces(sculpt: SculptFile, rig: BakeRig, group: np.ndarray) -> np.ndarray | None:
    """The sculpt vertex of each mesh vertex (V,) read from the file's triangles, when they
    are the mesh's triangles in order and the weld only merged coincident vertices (each
    sculpt vertex stands for mesh vertices of one bind position); else None. Mesh vertices
    no triangle uses take the sculpt vertex of their position group."""
    tri, edges, count = rig.mesh.triangles, sculpt.edges, len(sculpt.positions)
    if edges is None or not tri.size or len(edges) != 3 * len(tri):
        return None
    corners = edges[:, 0].reshape(-1, 3)  # a triangle's boundary edges start at its corners
    if not np.array_equal(edges[:, 1].reshape(-1, 3), np.roll(corners, -1, axis=1)):
        return None  # not all triangles
    owner = np.full(rig.mesh.vertex_count, -1, dtype=np.int64)
    owner[tri.ravel()] = corners.ravel()
    if not np.array_equal(owner[tri.ravel()], corners.ravel()):
        return None  # a mesh vertex split over two sculpt vertices: not a weld
    loose = owner < 0
    if loose.any():
        of_group = np.full(int(group.max()) + 1, -1, dtype=np.int64)
        of_group[group[~loose]] = owner[~loose]
        owner[loose] = of_group[group[loose]]
        if (owner < 0).any():
            return None
    position = np.full(count, -1, dtype=np.int64)
    position[owner] = group
    if (position < 0).any() or not np.array_equal(position[owner], group):
        return None  # a sculpt vertex unused, or standing for two bind positions
    return owner


def _check_order(
    edges: np.ndarray, triangles: np.ndarray, vertices: int, path: Path, fail: Fail
) -> None:
    """OBJ polygon edges against the mesh's triangle edges (as sorted index pairs)."""
    tri = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    mesh_keys = np.unique(np.sort(tri, axis=1) @ np.array([vertices, 1]))
    obj_keys = np.unique(np.sort(edges, axis=1) @ np.array([vertices, 1]))
    share = float(np.isin(obj_keys, mesh_keys).mean()) if obj_keys.size else 1.0
    if share < MIN_EDGE_MATCH:
        raise fail(
            f"{path}: its faces do not match the mesh's triangles (only {share:.0%} of its "
            "edges are mesh edges): the vertices were reordered; re-export keeping the vertex "
            "order of the file psdbake pose wrote (README: sculpting tools)"
        )


def _signed_permutations() -> list[np.ndarray]:
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            q = np.zeros((3, 3))
            q[range(3), perm] = signs
            out.append(q)
    return out


_PERMUTATIONS = _signed_permutations()


def _check_similarity(
    sculpt: np.ndarray, posed: Posed, diagonal: float, path: Path, fail: Fail
) -> None:
    """Name a uniform scale, axis swap/flip or offset between the sculpt and the posed mesh."""
    idx = spread(len(sculpt), SAMPLE)
    s, p = np.asarray(sculpt[idx], dtype=np.float64), posed(idx)
    plain = rms(s - p)
    if not plain > FAR_OFF * diagonal:
        return
    sc, pc = s - s.mean(axis=0), p - p.mean(axis=0)
    best = (np.inf, 1.0, np.eye(3))
    for q in _PERMUTATIONS:
        qp = pc @ q.T
        denom = float((qp * qp).sum())
        scale = float((sc * qp).sum()) / denom if denom > 0 else 0.0
        if scale > 0:
            err = rms(sc - scale * qp)
            if err < best[0]:
                best = (err, scale, q)
    err, scale, q = best
    if not err < SIMILARITY_GAIN * plain:
        return
    shift = s.mean(axis=0) - scale * (p.mean(axis=0) @ q.T)
    shift[np.abs(shift) < 1e-2 * np.abs(shift).max()] = 0.0  # (0, 0.5, 0), not 1e-3 noise
    parts = []
    if abs(np.log(scale)) > np.log(1.01):
        power = round(float(np.log10(scale)))
        shown = f"{10.0**power:g}" if abs(np.log10(scale) - power) < 0.01 else f"{scale:.4g}"
        unit = " (centimetres against metres?)" if abs(power) == 2 and shown[0] == "1" else ""
        parts.append(f"scaled by {shown}{unit}")
    if not np.array_equal(q, np.eye(3)):
        axes = ", ".join(
            f"{'xyz'[i]} = {'-' if q[i].sum() < 0 else ''}{'xyz'[int(np.argmax(abs(q[i])))]}"
            for i in range(3)
        )
        yz = " (Y-up against Z-up)" if abs(q[1, 2]) == 1 and abs(q[2, 1]) == 1 else ""
        parts.append(f"with its axes changed ({axes}){yz}")
    if not parts or np.linalg.norm(shift) > FAR_OFF * diagonal * scale:
        parts.append(f"moved by ({', '.join(f'{v:.3g}' for v in shift)})")
    raise fail(
        f"{path}: is the posed mesh {' and '.join(parts)} (that fits it to {err:.3g} rms, "
        f"as it is it is {plain:.3g} off); export it in the glTF's units and axes (scale 1, "
        "Y up, no object transform), as psdbake pose wrote it"
    )


# ----------------------------------------------------------------------------- helpers
def rms(d: np.ndarray) -> float:
    """Root mean square of the row lengths of ``d`` (..., 3); 0 for no rows."""
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1)))) if d.size else 0.0


def spread(count: int, most: int) -> np.ndarray:
    """At most ``most`` indices spread evenly over ``range(count)``, sorted, unique."""
    return np.unique(np.linspace(0, count - 1, min(count, most)).astype(np.int64))

"""A glTF mesh as one vertex array: all primitives concatenated in primitive order.

The concatenated order (``MeshData.primitive_ranges``) is the vertex order the whole tool uses
(pose output, sculpt files, targets, reports). Positions are in mesh space, in the file's
units (metres per the spec).

Attributes missing from some primitives but present in others are filled (zeros for normals,
tangents, morph deltas; zero weights for skin influences) and the fill is noted in
``MeshData.notes``. Skin influences from JOINTS_n/WEIGHTS_n for any n are concatenated to
(V, 4n) with n the largest set count of any primitive.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from psdbake.errors import GltfError
from psdbake.gltf.accessors import read_accessor, read_finite
from psdbake.gltf.document import Document
from psdbake.names import did_you_mean

TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN = 4, 5, 6


@dataclass(frozen=True)
class MeshData:
    """Concatenated vertex data of one glTF mesh.

    ``positions`` (V, 3) float64; ``normals`` (V, 3) | None (None only if no primitive has
    NORMAL); ``tangents`` (V, 4) | None; ``joints`` (V, K) int64 indices into the skin's joint
    list | None; ``weights`` (V, K) float64 | None (as stored, not renormalized);
    ``targets[t]``: attribute name -> (V, 3) deltas (zeros where a primitive lacks it);
    ``target_names`` (T,); ``default_weights`` (T,) from mesh.weights (else zeros);
    ``primitive_ranges``: (start, stop) per primitive; ``triangles`` (F, 3) int64 into the
    concatenated order (points and lines contribute none); ``skin`` index used by the nodes
    instancing the mesh | None; ``nodes`` those node indices.
    """

    index: int
    name: str
    positions: np.ndarray
    normals: np.ndarray | None
    tangents: np.ndarray | None
    joints: np.ndarray | None
    weights: np.ndarray | None
    targets: list[dict[str, np.ndarray]]
    target_names: list[str]
    default_weights: np.ndarray
    primitive_ranges: list[tuple[int, int]]
    triangles: np.ndarray
    skin: int | None
    nodes: list[int]
    notes: list[str] = field(default_factory=list)

    @property
    def vertex_count(self) -> int:
        return int(self.positions.shape[0])

    @property
    def target_count(self) -> int:
        return len(self.targets)

    def target_positions(self) -> np.ndarray:
        """POSITION deltas of every target stacked, (T, V, 3)."""
        if not self.targets:
            return np.zeros((0, self.vertex_count, 3))
        return np.stack([t.get("POSITION", np.zeros((self.vertex_count, 3))) for t in self.targets])


def _mesh_name(mesh: dict, index: int) -> str:
    name = mesh.get("name")
    return name if isinstance(name, str) and name else f"mesh_{index}"


def find_mesh(doc: Document, ref: int | str) -> int:
    """Mesh index from an index or a name."""
    meshes = doc.json.get("meshes", [])
    names = [_mesh_name(m, i) for i, m in enumerate(meshes)]
    if isinstance(ref, int | np.integer) and not isinstance(ref, bool):
        if 0 <= ref < len(meshes):
            return int(ref)
        raise GltfError(f"mesh {ref} out of range ({len(meshes)} meshes)", path=doc.path)
    hits = [i for i, n in enumerate(names) if n == ref]
    if len(hits) == 1:
        return hits[0]
    if hits:
        raise GltfError(
            f"mesh name {ref!r} is ambiguous (meshes {hits}); use an index", path=doc.path
        )
    listed = ", ".join(names) if names else "none"
    hint = did_you_mean(ref, names)
    raise GltfError(f"mesh {ref!r} not found{hint} (meshes: {listed})", path=doc.path)


def mesh_nodes(doc: Document, mesh_index: int) -> list[int]:
    """Indices of the nodes that instance mesh ``mesh_index``."""
    return [i for i, n in enumerate(doc.json.get("nodes", [])) if n.get("mesh") == mesh_index]


def _triangles(mode: int, index: np.ndarray) -> np.ndarray:
    """Triangle list (F, 3) for a primitive's vertex index sequence, per the spec's
    primitive-mode rules (strips alternate winding; fans pivot on the first vertex)."""
    n = index.size
    if mode == TRIANGLES:
        return index[: n - n % 3].reshape(-1, 3)
    if n < 3:
        return np.zeros((0, 3), dtype=np.int64)
    i = np.arange(n - 2)
    if mode == TRIANGLE_STRIP:
        # p_i = {v_i, v_{i+(1+i%2)}, v_{i+(2-i%2)}}: odd triangles swap to keep the winding.
        odd = i % 2
        return np.stack([index[i], index[i + 1 + odd], index[i + 2 - odd]], axis=1)
    if mode == TRIANGLE_FAN:
        # p_i = {v_{i+1}, v_{i+2}, v_0}
        return np.stack([index[i + 1], index[i + 2], np.full_like(i, index[0])], axis=1)
    return np.zeros((0, 3), dtype=np.int64)


def _set_count(attrs: dict, prefix: str) -> int:
    n = 0
    while f"{prefix}_{n}" in attrs:
        n += 1
    return n


def _mesh_skin(
    doc: Document, name: str, nodes: list[int], node: int | None, notes: list[str]
) -> int | None:
    """The skin the mesh is bound with: that of ``node`` when given, else the one skin all
    instancing nodes agree on (error when they use different skins: pick a node)."""
    all_nodes = doc.json.get("nodes", [])
    if node is not None:
        if node not in nodes:
            raise GltfError(
                f"node {node} does not instance mesh {name!r} (nodes: {nodes})", path=doc.path
            )
        return all_nodes[node].get("skin")
    by_skin: dict[int | None, list[int]] = {}
    for i in nodes:
        by_skin.setdefault(all_nodes[i].get("skin"), []).append(i)
    skins = sorted(s for s in by_skin if s is not None)
    if len(skins) > 1:
        shown = ", ".join(f"node {by_skin[s][0]} -> skin {s}" for s in skins[:4])
        more = f", ... ({len(skins)} skins)" if len(skins) > 4 else ""
        raise GltfError(
            f"mesh {name!r} is instanced with different skins ({shown}{more}); "
            "choose the instancing node",
            path=doc.path,
        )
    if skins and None in by_skin:
        notes.append(f"nodes {by_skin[None]} instance mesh {name!r} without its skin {skins[0]}")
    return skins[0] if skins else None


@dataclass
class _Primitive:
    """One primitive's arrays, before the primitives are concatenated."""

    positions: np.ndarray
    normals: np.ndarray | None
    tangents: np.ndarray | None
    joints: np.ndarray
    weights: np.ndarray
    targets: list[dict[str, np.ndarray]]
    triangles: np.ndarray  # local indices


def _primitive_index(doc: Document, name: str, pi: int, prim: dict, count: int) -> np.ndarray:
    """The primitive's vertex indices (its ``indices`` accessor, or 0..count-1), checked."""
    if "indices" not in prim:
        return np.arange(count, dtype=np.int64)
    index = np.asarray(read_accessor(doc, prim["indices"]), dtype=np.int64).reshape(-1)
    if index.size and (index.min() < 0 or index.max() >= count):
        raise GltfError(
            f"mesh {name!r} primitive {pi}: index out of range ({count} vertices)", path=doc.path
        )
    return index


def _read_primitive(
    doc: Document, name: str, pi: int, prim: dict, sets: int, notes: list[str]
) -> _Primitive:
    """Decode primitive ``pi``: attributes, ``sets`` JOINTS/WEIGHTS sets (missing ones are
    weight 0), morph target attributes and triangles."""
    attrs = prim.get("attributes", {})
    if "POSITION" not in attrs:
        raise GltfError(f"mesh {name!r} primitive {pi} has no POSITION", path=doc.path)
    where = f"mesh {name!r} primitive {pi}"
    p = np.asarray(read_finite(doc, attrs["POSITION"], f"POSITION of {where}"), dtype=np.float64)
    count = p.shape[0]
    pj = np.zeros((count, 4 * sets), dtype=np.int64)
    pw = np.zeros((count, 4 * sets))
    have = min(_set_count(attrs, "JOINTS"), _set_count(attrs, "WEIGHTS"))
    for s in range(have):
        pj[:, 4 * s : 4 * s + 4] = read_accessor(doc, attrs[f"JOINTS_{s}"])
        pw[:, 4 * s : 4 * s + 4] = read_finite(
            doc, attrs[f"WEIGHTS_{s}"], f"WEIGHTS_{s} of {where}"
        )
    if sets and have < sets:
        notes.append(
            f"primitive {pi}: {have} of {sets} JOINTS/WEIGHTS sets; "
            "missing influences filled with weight 0"
        )
    targets = [
        {
            attr: np.asarray(read_finite(doc, acc, f"{attr} of {where} target {ti}"), np.float64)
            for attr, acc in t.items()
        }
        for ti, t in enumerate(prim.get("targets", []))
    ]
    mode = prim.get("mode", TRIANGLES)
    if mode not in (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN):
        notes.append(f"primitive {pi}: mode {mode} (points/lines) has no faces")
    return _Primitive(
        positions=p,
        normals=read_accessor(doc, attrs["NORMAL"]) if "NORMAL" in attrs else None,
        tangents=read_accessor(doc, attrs["TANGENT"]) if "TANGENT" in attrs else None,
        joints=pj,
        weights=pw,
        targets=targets,
        triangles=_triangles(mode, _primitive_index(doc, name, pi, prim, count)),
    )


def _concat(
    parts: list[np.ndarray | None], counts: list[int], width: int, label: str, notes: list[str]
) -> np.ndarray | None:
    """Per-primitive arrays concatenated; a primitive that lacks the attribute gets zeros
    (noted), and None when no primitive has it."""
    if all(x is None for x in parts):
        return None
    missing = [i for i, x in enumerate(parts) if x is None]
    if missing:
        notes.append(f"{label} missing on primitives {missing}: filled with zeros")
    return np.concatenate(
        [
            np.zeros((c, width)) if x is None else np.asarray(x, dtype=np.float64)
            for x, c in zip(parts, counts, strict=True)
        ]
    )


def _concat_targets(
    prims: list[_Primitive], counts: list[int], n_targets: int, notes: list[str]
) -> list[dict[str, np.ndarray]]:
    targets: list[dict[str, np.ndarray]] = []
    for t in range(n_targets):
        attrs = list(dict.fromkeys(a for p in prims for a in p.targets[t]))  # file order
        td: dict[str, np.ndarray] = {}
        for attr in attrs:
            parts = [p.targets[t].get(attr) for p in prims]
            width = next(x.shape[1] for x in parts if x is not None)
            merged = _concat(parts, counts, width, f"target {t} {attr}", notes)
            assert merged is not None  # some primitive has the attribute
            td[attr] = merged
        targets.append(td)
    return targets


def _target_names(md: dict, n_targets: int, notes: list[str]) -> list[str]:
    """``mesh.extras.targetNames`` when it matches the target count, else target_0.."""
    extras = md.get("extras")
    names = extras.get("targetNames") if isinstance(extras, dict) else None
    if (
        isinstance(names, list)
        and len(names) == n_targets
        and all(isinstance(x, str) for x in names)
    ):
        return list(names)
    if names is not None:
        notes.append("extras.targetNames does not match the target count: ignored")
    return [f"target_{i}" for i in range(n_targets)]


def _mesh_json(doc: Document, mesh_index: int) -> tuple[dict, str, list[dict], int, int]:
    """(mesh JSON, name, primitives, target count, JOINTS/WEIGHTS sets), checked."""
    meshes = doc.json.get("meshes", [])
    if not 0 <= mesh_index < len(meshes):
        raise GltfError(f"mesh {mesh_index} out of range ({len(meshes)} meshes)", path=doc.path)
    md = meshes[mesh_index]
    name = _mesh_name(md, mesh_index)
    prims = md.get("primitives", [])
    if not prims:
        raise GltfError(f"mesh {name!r} has no primitives", path=doc.path)
    target_counts = {len(p.get("targets", [])) for p in prims}
    if len(target_counts) > 1:
        raise GltfError(
            f"mesh {name!r}: primitives have different morph target counts {sorted(target_counts)}",
            path=doc.path,
        )
    sets = max(
        min(_set_count(p["attributes"], "JOINTS"), _set_count(p["attributes"], "WEIGHTS"))
        for p in prims
    )
    return md, name, prims, target_counts.pop(), sets


def read_mesh(doc: Document, mesh_index: int, *, node: int | None = None) -> MeshData:
    """Read mesh ``mesh_index`` into one :class:`MeshData` (see module doc).

    ``node``: the instancing node whose skin applies (needed only when the mesh is instanced
    by nodes with different skins, as in RecursiveSkeletons).
    """
    md, name, prim_json, n_targets, sets = _mesh_json(doc, mesh_index)
    notes: list[str] = []
    prims = [_read_primitive(doc, name, pi, p, sets, notes) for pi, p in enumerate(prim_json)]
    counts = [len(p.positions) for p in prims]
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(int).tolist()
    ranges = [(starts[i], starts[i + 1]) for i in range(len(prims))]
    targets = _concat_targets(prims, counts, n_targets, notes)
    default = np.asarray(md.get("weights", np.zeros(n_targets)), dtype=np.float64)
    if default.shape != (n_targets,):
        raise GltfError(
            f"mesh {name!r}: {default.size} weights for {n_targets} targets", path=doc.path
        )
    nodes = mesh_nodes(doc, mesh_index)
    skin = _mesh_skin(doc, name, nodes, node, notes)
    if skin is not None and not sets:
        raise GltfError(
            f"mesh {name!r} is skinned (skin {skin}) but has no JOINTS_0/WEIGHTS_0", path=doc.path
        )
    return MeshData(
        index=mesh_index,
        name=name,
        positions=np.concatenate([p.positions for p in prims]),
        normals=_concat([p.normals for p in prims], counts, 3, "NORMAL", notes),
        tangents=_concat([p.tangents for p in prims], counts, 4, "TANGENT", notes),
        joints=np.concatenate([p.joints for p in prims]) if sets else None,
        weights=np.concatenate([p.weights for p in prims]) if sets else None,
        targets=targets,
        target_names=_target_names(md, n_targets, notes),
        default_weights=default,
        primitive_ranges=ranges,
        triangles=np.concatenate(
            [p.triangles + s for p, s in zip(prims, starts, strict=False)]
        ).astype(np.int64),
        skin=skin,
        nodes=nodes,
        notes=notes,
    )

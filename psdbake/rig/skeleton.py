"""Node hierarchy, batched poses, forward kinematics and skins.

A :class:`Skeleton` covers *all* nodes of the document (glTF has no separate bone type; any
node may be a joint). A :class:`NodePose` holds local TRS for every node at ``T`` poses
(frames), shapes (T, N, 3) / (T, N, 4) / (T, N, 3), plus morph weights per mesh node.
Quaternions are glTF order (x, y, z, w). Matrices are math convention (``M @ v``), row-major.

Forward kinematics: ``G_n = G_parent(n) @ L_n`` with ``L_n = T(t) R(q) S(s)``, vectorized over
all poses and over every node of one depth level, looping over depth levels only.

Nodes given by ``matrix`` keep that exact matrix at rest (``NodePose.use_rest_matrix``):
decomposing and recomposing would lose shear and round, and FK must reproduce the file. Their
TRS decomposition is still provided (for pose features and overrides); a pose that overrides
such a node switches it to TRS.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from psdbake.errors import ErrorPath, GltfError
from psdbake.gltf.accessors import read_finite
from psdbake.gltf.document import Document
from psdbake.names import did_you_mean
from psdbake.rig.node_checks import check_finite_rest, depths
from psdbake.rig.rotation_math import matrix_quaternion, quaternion_matrices

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


def compose_trs(translation: np.ndarray, rotation: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``T(t) @ R(q) @ S(s)``: (..., 3), (..., 4) xyzw, (..., 3) -> (..., 4, 4).

    Quaternions are normalized (:func:`quaternion_matrices`); a zero quaternion is a
    GltfError upstream.
    """
    lead = translation.shape[:-1]
    rot = quaternion_matrices(np.asarray(rotation, dtype=np.float64).reshape(-1, 4))
    out = np.zeros((*lead, 4, 4))
    out[..., :3, :3] = rot.reshape(*lead, 3, 3) * scale[..., None, :]
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def decompose_matrix(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Split a 4x4 affine matrix into (translation, rotation xyzw, scale, exact).

    ``M = T R S``: scale = column norms of the 3x3 block; a negative determinant (mirror) is
    folded into a negative x scale; rotation = nearest rotation to the normalized block (scipy
    orthonormalizes). ``exact`` is False when the block has shear (the recomposed TRS differs
    from the matrix by more than 1e-9 relative), which TRS cannot represent.
    """
    m = np.asarray(matrix, dtype=np.float64)
    lin = m[:3, :3]
    scale = np.linalg.norm(lin, axis=0)
    if np.linalg.det(lin) < 0:
        scale[0] = -scale[0]
    safe = np.where(scale == 0, 1.0, scale)
    rot = lin / safe[None, :]
    if np.any(scale == 0):
        quat = IDENTITY_QUAT.copy()  # degenerate scale: no rotation recoverable
    else:
        quat = matrix_quaternion(rot)
    translation = m[:3, 3].copy()
    recomposed = compose_trs(translation, quat, scale)
    exact = bool(np.allclose(recomposed, m, rtol=0, atol=1e-9 * max(1.0, float(np.abs(m).max()))))
    return translation, quat, scale, exact


@dataclass(frozen=True)
class NodePose:
    """Local TRS of every node at T poses, plus morph weights of mesh nodes.

    ``translation`` (T, N, 3), ``rotation`` (T, N, 4) xyzw, ``scale`` (T, N, 3);
    ``weights``: node index -> (T, targets) morph weights; ``use_rest_matrix`` (N,) bool: node
    uses its exact rest ``matrix`` from the file instead of the TRS arrays (cleared by any
    override of that node).
    """

    translation: np.ndarray
    rotation: np.ndarray
    scale: np.ndarray
    weights: dict[int, np.ndarray] = field(default_factory=dict)
    use_rest_matrix: np.ndarray | None = None

    @property
    def frames(self) -> int:
        """Number of poses T."""
        return int(self.translation.shape[0])

    @property
    def node_count(self) -> int:
        return int(self.translation.shape[1])

    def _set(self, attr: str, node: int, value: np.ndarray, width: int) -> NodePose:
        value = np.asarray(value, dtype=np.float64)
        if value.shape not in ((width,), (self.frames, width)):
            raise ValueError(
                f"{attr} for node {node}: expected ({width},) or "
                f"({self.frames}, {width}), got {value.shape}"
            )
        arr = getattr(self, attr).copy()
        arr[:, node] = value
        mask = None if self.use_rest_matrix is None else self.use_rest_matrix.copy()
        if mask is not None:
            mask[node] = False
        return replace(self, **{attr: arr}, use_rest_matrix=mask)

    def with_translation(self, node: int, translation: np.ndarray) -> NodePose:
        """Copy with node's local translation set: (3,) for every pose or (T, 3)."""
        return self._set("translation", node, translation, 3)

    def with_rotation(self, node: int, rotation: np.ndarray | Rotation) -> NodePose:
        """Copy with node's local rotation set: quaternion(s) xyzw (4,) / (T, 4) or a Rotation."""
        from scipy.spatial.transform import Rotation

        if isinstance(rotation, Rotation):
            rotation = rotation.as_quat()
        return self._set("rotation", node, rotation, 4)

    def with_scale(self, node: int, scale: np.ndarray) -> NodePose:
        """Copy with node's local scale set: (3,) or (T, 3)."""
        return self._set("scale", node, scale, 3)

    def with_weights(self, node: int, weights: np.ndarray) -> NodePose:
        """Copy with node's morph weights set: (targets,) or (T, targets)."""
        w = np.asarray(weights, dtype=np.float64)
        w = np.broadcast_to(w, (self.frames, w.shape[-1])).copy()
        return replace(self, weights={**self.weights, node: w})

    def frame(self, index: int | np.ndarray | slice) -> NodePose:
        """Sub-pose of the given frame(s) (keeps the frame axis)."""
        if isinstance(index, int | np.integer):
            index = slice(int(index), int(index) + 1)
        return replace(
            self,
            translation=self.translation[index],
            rotation=self.rotation[index],
            scale=self.scale[index],
            weights={n: w[index] for n, w in self.weights.items()},
        )

    def local_matrices(self, rest_matrix: np.ndarray | None = None) -> np.ndarray:
        """Local matrices (T, N, 4, 4); nodes flagged ``use_rest_matrix`` take ``rest_matrix``."""
        local = compose_trs(self.translation, self.rotation, self.scale)
        if self.use_rest_matrix is not None and rest_matrix is not None:
            local[:, self.use_rest_matrix] = rest_matrix[self.use_rest_matrix]
        return local


@dataclass(frozen=True)
class Skeleton:
    """All nodes of a document: hierarchy and rest transforms.

    ``parents`` (N,) int64 (-1 for roots); ``order`` (N,) a topological order (parents first);
    ``depth`` (N,) distance from the root; ``rest_translation`` (N, 3), ``rest_rotation``
    (N, 4) xyzw, ``rest_scale`` (N, 3); ``rest_matrix`` (N, 4, 4) the exact local rest matrix;
    ``has_matrix`` (N,) node was given as ``matrix``; ``mesh`` / ``skin`` (N,) indices or -1;
    ``default_weights``: mesh node -> its morph weights at rest (node.weights, else
    mesh.weights, else zeros).
    """

    names: list[str]
    parents: np.ndarray
    order: np.ndarray
    depth: np.ndarray
    rest_translation: np.ndarray
    rest_rotation: np.ndarray
    rest_scale: np.ndarray
    rest_matrix: np.ndarray
    has_matrix: np.ndarray
    mesh: np.ndarray
    skin: np.ndarray
    default_weights: dict[int, np.ndarray] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def node_count(self) -> int:
        return len(self.names)

    def children(self, node: int) -> np.ndarray:
        return np.flatnonzero(self.parents == node)

    def rest_pose(self, frames: int = 1) -> NodePose:
        """The rest pose repeated ``frames`` times."""
        t = np.repeat(self.rest_translation[None], frames, axis=0)
        r = np.repeat(self.rest_rotation[None], frames, axis=0)
        s = np.repeat(self.rest_scale[None], frames, axis=0)
        w = {n: np.repeat(v[None], frames, axis=0) for n, v in self.default_weights.items()}
        return NodePose(t, r, s, w, self.has_matrix.copy())

    def global_matrices(self, pose: NodePose) -> np.ndarray:
        """World matrices (T, N, 4, 4): ``G_n = G_parent @ L_n``, roots ``G = L``.

        Scene-root transforms are the node's own; glTF scenes add no transform.
        """
        if pose.node_count != self.node_count:
            raise ValueError(f"pose has {pose.node_count} nodes, skeleton {self.node_count}")
        glob = pose.local_matrices(self.rest_matrix)
        # One matmul per depth level: every node of a level has its parent already final.
        # The levels are slices of the topological order (sorted by depth), so the whole
        # traversal is O(N) plus one small matmul per level (a 100k chain: 100k of them).
        parents = self.parents.tolist()
        for nodes in self.levels()[1:]:
            if len(nodes) == 1:  # a chain link: basic indexing (views), a third of the cost
                n = int(nodes[0])
                np.matmul(glob[:, parents[n]], glob[:, n], out=glob[:, n])
            else:
                glob[:, nodes] = glob[:, self.parents[nodes]] @ glob[:, nodes]
        return glob

    def levels(self) -> list[np.ndarray]:
        """The nodes of each depth, level 0 (roots) first: ``order`` cut where depth changes."""
        cached = self.__dict__.get("_levels")
        if cached is None:
            cuts = np.flatnonzero(np.diff(self.depth[self.order])) + 1
            cached = np.split(self.order, cuts) if len(self.order) else []
            object.__setattr__(self, "_levels", cached)  # frozen: a cache, not state
        return cached


def _node_name(node: dict, index: int) -> str:
    name = node.get("name")
    return name if isinstance(name, str) and name else f"node_{index}"


def _mesh_target_count(doc: Document, mesh_index: int) -> int:
    prims = doc.json["meshes"][mesh_index].get("primitives", [])
    return max((len(p.get("targets", [])) for p in prims), default=0)


def read_skeleton(doc: Document) -> Skeleton:
    """Build the :class:`Skeleton` of every node in ``doc.json["nodes"]``.

    Errors: a node listed as child of two parents, a child index out of range, a cycle.
    """
    nodes = doc.json.get("nodes", [])
    parents, depth, order = _hierarchy(doc, nodes)
    notes: list[str] = []
    trans, rot, scale, has_matrix, rest = _rest_transforms(doc, nodes, notes)

    mesh = np.array([node.get("mesh", -1) for node in nodes], dtype=np.int64)
    skin = np.array([node.get("skin", -1) for node in nodes], dtype=np.int64)
    default_weights: dict[int, np.ndarray] = {}
    for node_index in np.flatnonzero(mesh >= 0).tolist():
        count = _mesh_target_count(doc, int(mesh[node_index]))
        if count == 0:
            continue
        w = nodes[node_index].get("weights", doc.json["meshes"][mesh[node_index]].get("weights"))
        w = np.zeros(count) if w is None else np.asarray(w, dtype=np.float64)
        if w.shape != (count,):
            raise GltfError(
                f"node {_node_name(nodes[node_index], node_index)!r}: {w.size} morph weights for "
                f"{count} targets",
                path=doc.path,
            )
        default_weights[node_index] = w
    return Skeleton(
        names=[_node_name(node, i) for i, node in enumerate(nodes)],
        parents=parents,
        order=order,
        depth=depth,
        rest_translation=trans,
        rest_rotation=rot,
        rest_scale=scale,
        rest_matrix=rest,
        has_matrix=has_matrix,
        mesh=mesh,
        skin=skin,
        default_weights=default_weights,
        notes=notes,
    )


def _hierarchy(doc: Document, nodes: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(parents, depth, topological order) of the node forest; -1 parent for roots.

    Errors: a node listed as child of two parents, a child index out of range, a cycle.
    """
    n = len(nodes)
    parents = np.full(n, -1, dtype=np.int64)
    for i, node in enumerate(nodes):
        for c in node.get("children", []):
            if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < n:
                raise GltfError(f"node {i} has child {c!r} out of range ({n} nodes)", path=doc.path)
            if parents[c] != -1:
                raise GltfError(
                    f"node {c} has two parents ({int(parents[c])} and {i})", path=doc.path
                )
            parents[c] = i
    depth = depths(nodes, parents)
    if (depth < 0).any():
        bad = np.flatnonzero(depth < 0)[:5].tolist()
        raise GltfError(f"node hierarchy has a cycle (nodes {bad})", path=doc.path)
    return parents, depth, np.argsort(depth, kind="stable")


def _rest_transforms(
    doc: Document, nodes: list, notes: list[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rest (translation, rotation, scale, has_matrix, matrix) of every node. A node given
    by ``matrix`` keeps that exact matrix; its TRS is a decomposition (noted when sheared)."""
    n = len(nodes)
    trans = np.zeros((n, 3))
    rot = np.tile(IDENTITY_QUAT, (n, 1))
    scale = np.ones((n, 3))
    has_matrix = np.zeros(n, dtype=bool)
    matrices: dict[int, np.ndarray] = {}
    for i, node in enumerate(nodes):
        if "matrix" in node:
            # glTF stores matrices column-major: reshape gives the transpose.
            m = np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
            t, q, s, exact = decompose_matrix(m)
            trans[i], rot[i], scale[i] = t, q, s
            has_matrix[i] = True
            matrices[i] = m
            if not exact:
                notes.append(
                    f"node {_node_name(node, i)!r}: matrix has shear; its TRS "
                    "decomposition is approximate (rest keeps the exact matrix)"
                )
        else:
            if "translation" in node:
                trans[i] = node["translation"]
            if "rotation" in node:
                rot[i] = node["rotation"]
            if "scale" in node:
                scale[i] = node["scale"]
    check_finite_rest(doc, nodes, trans, rot, scale, matrices)
    zero = np.flatnonzero(~(np.einsum("ij,ij->i", rot, rot) > 0) & ~has_matrix)
    if zero.size:  # one vectorized test (100k nodes: a norm per node took 1 s)
        i = int(zero[0])
        raise GltfError(
            f"node {_node_name(nodes[i], i)!r} has a zero rotation quaternion", path=doc.path
        )
    rest = compose_trs(trans, rot, scale)
    for i, m in matrices.items():
        rest[i] = m
    return trans, rot, scale, has_matrix, rest


def find_node(skeleton: Skeleton, ref: int | str, *, path: ErrorPath = None) -> int:
    """Node index from an index or a name (exact match; ambiguous names are an error)."""
    if isinstance(ref, int | np.integer) and not isinstance(ref, bool):
        if 0 <= ref < skeleton.node_count:
            return int(ref)
        raise GltfError(f"node {ref} out of range ({skeleton.node_count} nodes)", path=path)
    hits = [i for i, name in enumerate(skeleton.names) if name == ref]
    if len(hits) == 1:
        return hits[0]
    if hits:
        raise GltfError(f"node name {ref!r} is ambiguous (nodes {hits}); use an index", path=path)
    raise GltfError(
        f"node {ref!r} not found{did_you_mean(ref, skeleton.names)} "
        f"({_sample_names(skeleton.names)})",
        path=path,
    )


def _sample_names(names: Sequence[str], limit: int = 12) -> str:
    shown = ", ".join(names[:limit])
    more = f", ... ({len(names)} in all)" if len(names) > limit else ""
    return f"nodes: {shown}{more}" if names else "no nodes"


@dataclass(frozen=True)
class Skin:
    """A glTF skin: ``joints`` (J,) node indices, ``inverse_binds`` (J, 4, 4) (identity when
    the skin has no inverseBindMatrices), ``skeleton`` root node or None."""

    index: int
    name: str
    joints: np.ndarray
    inverse_binds: np.ndarray
    skeleton: int | None = None

    @property
    def joint_count(self) -> int:
        return int(self.joints.size)


def read_skin(doc: Document, index: int) -> Skin:
    """Read skin ``index``; errors on a bad index, out-of-range joints or a wrong IBM count."""
    skins = doc.json.get("skins", [])
    if not 0 <= index < len(skins):
        raise GltfError(f"skin {index} out of range ({len(skins)} skins)", path=doc.path)
    sd = skins[index]
    joints = np.asarray(sd.get("joints", []), dtype=np.int64)
    n_nodes = len(doc.json.get("nodes", []))
    if joints.size and (joints.min() < 0 or joints.max() >= n_nodes):
        raise GltfError(f"skin {index} has a joint out of range ({n_nodes} nodes)", path=doc.path)
    if "inverseBindMatrices" in sd:
        what = f"inverseBindMatrices of skin {index}"
        ibm = np.asarray(read_finite(doc, sd["inverseBindMatrices"], what), dtype=np.float64)
        if ibm.shape != (joints.size, 4, 4):
            raise GltfError(
                f"skin {index}: inverseBindMatrices has shape {ibm.shape}, "
                f"expected ({joints.size}, 4, 4)",
                path=doc.path,
            )
    else:
        ibm = np.tile(np.eye(4), (joints.size, 1, 1))
    name = sd.get("name") or f"skin_{index}"
    return Skin(index, name, joints, ibm, sd.get("skeleton"))


def joint_matrices(skin: Skin, globals_: np.ndarray) -> np.ndarray:
    """Joint matrices (T, J, 4, 4) = ``global(joint) @ inverseBind``.

    The skinned mesh node's own transform is ignored (glTF spec): the result maps bind-space
    vertices straight to world (scene) space.
    """
    return globals_[:, skin.joints] @ skin.inverse_binds[None]

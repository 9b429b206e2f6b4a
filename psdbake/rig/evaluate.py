"""Posing a mesh: morph targets first, then skinning (the glTF order).

``posed_i = A_i [p_i + sum_t w_t D_ti; 1]`` with ``D_t`` the POSITION deltas of target t and
``A_i`` the LBS blend of the skin's joint matrices (see ``skinning``).

Spaces: a *skinned* mesh comes out in world (scene) space, as the spec defines it: joint
matrices map bind space straight to world and the mesh node's own transform is ignored.
An *unskinned* mesh comes out in its mesh space (morphed positions, no node transform): the
bake only poses skinned meshes, and mesh space keeps unskinned results comparable with
sculpts authored on the mesh; callers wanting world space apply
``skeleton.global_matrices(pose)[:, node]`` themselves.
"""

from __future__ import annotations

import numpy as np

from psdbake.rig.mesh import MeshData
from psdbake.rig.skeleton import NodePose, Skeleton, Skin, joint_matrices
from psdbake.rig.skinning import DEFAULT_CHUNK, lbs

#: Frames per batch in ``pose_mesh_frames``: bounds the (frames, J, 4, 4) globals and keeps
#: per-frame work vectorized over vertices.
FRAME_CHUNK = 64


def morphed_positions(mesh: MeshData, weights: np.ndarray) -> np.ndarray:
    """``p + sum_t w_t D_t``: (targets,) weights -> (V, 3); (F, targets) -> (F, V, 3).

    A mesh without targets gets a read-only view of its bind positions (no copy per pose:
    the bake holds one base per example, 12 MB each at 500k vertices)."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape[-1] != mesh.target_count:
        raise ValueError(
            f"{w.shape[-1]} morph weights for {mesh.target_count} targets of mesh {mesh.name!r}"
        )
    if mesh.target_count == 0:
        return np.broadcast_to(mesh.positions, (*w.shape[:-1], *mesh.positions.shape))
    deltas = mesh.target_positions()  # (T, V, 3)
    return mesh.positions + np.tensordot(w, deltas, axes=([-1], [0]))


def _mesh_node(mesh: MeshData, node_index: int | None) -> int | None:
    if node_index is not None:
        return node_index
    return mesh.nodes[0] if mesh.nodes else None


def morph_weights(
    mesh: MeshData, skeleton: Skeleton, pose: NodePose, node_index: int | None = None
) -> np.ndarray:
    """Morph weights (T_frames, targets) of the mesh in ``pose``: the pose's weights for the
    mesh node, else node.weights, else mesh.weights (zeros when the mesh has none)."""
    node = _mesh_node(mesh, node_index)
    if node is not None and node in pose.weights:
        return np.asarray(pose.weights[node], dtype=np.float64)
    if node is not None and node in skeleton.default_weights:
        w = skeleton.default_weights[node]
    else:
        w = mesh.default_weights
    return np.repeat(np.asarray(w, dtype=np.float64)[None], pose.frames, axis=0)


def pose_mesh_frames(
    mesh: MeshData,
    skeleton: Skeleton,
    skin: Skin | None,
    pose: NodePose,
    node_index: int | None = None,
    *,
    frame_chunk: int = FRAME_CHUNK,
    chunk: int = DEFAULT_CHUNK,
) -> np.ndarray:
    """Posed positions for every frame of ``pose``: (T, V, 3).

    Skinned (``skin`` given): world space; unskinned (``skin`` None): mesh space.
    """
    weights = morph_weights(mesh, skeleton, pose, node_index)
    out = np.empty((pose.frames, mesh.vertex_count, 3))
    if skin is None:
        for s in range(0, pose.frames, frame_chunk):
            out[s : s + frame_chunk] = morphed_positions(mesh, weights[s : s + frame_chunk])
        return out
    if mesh.joints is None or mesh.weights is None:
        raise ValueError(f"mesh {mesh.name!r} has no JOINTS/WEIGHTS to skin with")
    for s in range(0, pose.frames, frame_chunk):
        sub = pose.frame(slice(s, s + frame_chunk))
        mats = joint_matrices(skin, skeleton.global_matrices(sub))
        for f in range(sub.frames):  # per frame: vectorized over vertices inside lbs
            base = morphed_positions(mesh, weights[s + f])
            out[s + f] = lbs(base, mesh.joints, mesh.weights, mats[f], chunk=chunk)
    return out


def pose_mesh(
    mesh: MeshData,
    skeleton: Skeleton,
    skin: Skin | None,
    pose: NodePose,
    node_index: int | None = None,
    *,
    frame: int = 0,
) -> np.ndarray:
    """Posed positions (V, 3) of one frame of ``pose`` (morph, then skin; see module doc)."""
    return pose_mesh_frames(mesh, skeleton, skin, pose.frame(frame), node_index)[0]

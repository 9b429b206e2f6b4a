"""Morph-then-skin evaluation on a hand-built skinned, morphed mesh."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_rig_support import DocBuilder

from psdbake.rig.evaluate import morph_weights, morphed_positions, pose_mesh, pose_mesh_frames
from psdbake.rig.mesh import read_mesh
from psdbake.rig.skeleton import read_skeleton, read_skin

Z90 = Rotation.from_euler("z", 90, degrees=True).as_quat()


def _doc(node_weights=None):
    b = DocBuilder()
    pos = b.accessor(np.array([[1.0, 0, 0], [2.0, 0, 0]]))
    joints = b.accessor(np.array([[0, 0, 0, 0], [1, 0, 0, 0]]), 5121)
    weights = b.accessor(np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]))
    d0 = b.accessor(np.array([[0.0, 1, 0], [0, 0, 0]]))
    d1 = b.accessor(np.array([[0.0, 0, 0], [1, 0, 0]]))
    b.add(
        "meshes",
        {
            "weights": [0.25, 0.0],
            "primitives": [
                {
                    "attributes": {"POSITION": pos, "JOINTS_0": joints, "WEIGHTS_0": weights},
                    "targets": [{"POSITION": d0}, {"POSITION": d1}],
                }
            ],
        },
    )
    mesh_node = {"mesh": 0, "skin": 0, "translation": [100.0, 0, 0]}  # ignored by skinning
    if node_weights is not None:
        mesh_node["weights"] = node_weights
    b.add("nodes", {"children": [1, 2]})
    b.add("nodes", mesh_node)
    b.add("nodes", {"name": "j0", "children": [3]})
    b.add("nodes", {"name": "j1", "translation": [0, 0, 5]})
    ibm = np.stack([np.eye(4), np.eye(4)])
    ibm[1, 2, 3] = -5.0
    b.add("skins", {"joints": [2, 3], "inverseBindMatrices": b.accessor(ibm, mat4=True)})
    return b.build()


def test_morphed_positions() -> None:
    mesh = read_mesh(_doc(), 0)
    np.testing.assert_allclose(morphed_positions(mesh, [0.5, 2.0]), [[1, 0.5, 0], [4, 0, 0]])
    batch = morphed_positions(mesh, [[0, 0], [1, 1]])
    assert batch.shape == (2, 2, 3)
    np.testing.assert_allclose(batch[1], [[1, 1, 0], [3, 0, 0]])
    with pytest.raises(ValueError, match="3 morph weights for 2 targets"):
        morphed_positions(mesh, [1, 2, 3])


def test_morph_then_skin_in_world_space() -> None:
    doc = _doc()
    mesh, sk = read_mesh(doc, 0), read_skeleton(doc)
    skin = read_skin(doc, mesh.skin)
    # Rest: joint matrices are identity, mesh weights (0.25, 0) apply, node transform ignored.
    np.testing.assert_allclose(
        pose_mesh(mesh, sk, skin, sk.rest_pose()), [[1, 0.25, 0], [2, 0, 0]], atol=1e-7
    )
    # Rotate j0 by 90 deg about z: both vertices follow (j1 is its child); morph applies
    # before the rotation, so vertex 0's +y delta ends up along -x.
    pose = sk.rest_pose().with_rotation(2, Z90).with_weights(1, [1.0, 1.0])
    out = pose_mesh(mesh, sk, skin, pose)
    np.testing.assert_allclose(out, [[-1, 1, 0], [0, 3, 0]], atol=1e-7)


def test_weight_precedence() -> None:
    doc = _doc(node_weights=[0.0, 0.5])
    mesh, sk = read_mesh(doc, 0), read_skeleton(doc)
    np.testing.assert_allclose(morph_weights(mesh, sk, sk.rest_pose(), 1), [[0.0, 0.5]])
    pose = sk.rest_pose().with_weights(1, [1.0, 0.0])
    np.testing.assert_allclose(morph_weights(mesh, sk, pose, 1), [[1.0, 0.0]])
    # A pose without weights for the node (e.g. built by hand) falls back to the skeleton's.
    bare = sk.rest_pose()
    bare.weights.clear()
    np.testing.assert_allclose(morph_weights(mesh, sk, bare, 1), [[0.0, 0.5]])


def test_frames_batch_matches_single_frames_and_unskinned_is_mesh_space() -> None:
    doc = _doc()
    mesh, sk = read_mesh(doc, 0), read_skeleton(doc)
    skin = read_skin(doc, 0)
    angles = np.linspace(0, np.pi, 5)[:, None]
    pose = sk.rest_pose(5).with_rotation(3, Rotation.from_euler("x", angles).as_quat())
    batch = pose_mesh_frames(mesh, sk, skin, pose, frame_chunk=2)
    for f in range(5):
        np.testing.assert_allclose(batch[f], pose_mesh(mesh, sk, skin, pose, frame=f))
    unskinned = pose_mesh_frames(mesh, sk, None, pose)
    np.testing.assert_allclose(
        unskinned, np.broadcast_to(morphed_positions(mesh, [0.25, 0]), (5, 2, 3))
    )

"""Skeleton: hierarchy, matrix nodes, FK, poses, skins."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_rig_support import DocBuilder

from psdbake.errors import GltfError
from psdbake.rig.skeleton import (
    compose_trs,
    decompose_matrix,
    find_node,
    joint_matrices,
    read_skeleton,
    read_skin,
)

Z90 = Rotation.from_euler("z", 90, degrees=True).as_quat().tolist()


def _chain_doc(extra_nodes=()):
    b = DocBuilder()
    b.add("nodes", {"name": "root", "translation": [1, 0, 0], "children": [1]})
    b.add("nodes", {"name": "mid", "translation": [0, 1, 0], "rotation": Z90, "children": [2]})
    b.add("nodes", {"name": "tip", "translation": [2, 0, 0], "scale": [2, 2, 2]})
    for n in extra_nodes:
        b.add("nodes", n)
    return b


def test_fk_chain_known_answer() -> None:
    sk = read_skeleton(_chain_doc().build())
    assert sk.parents.tolist() == [-1, 0, 1]
    assert sk.order.tolist() == [0, 1, 2]
    g = sk.global_matrices(sk.rest_pose())
    assert g.shape == (1, 3, 4, 4)
    # mid sits at (1, 1, 0) rotated 90 deg about z; tip's (2, 0, 0) maps to (0, 2, 0) there.
    np.testing.assert_allclose(g[0, 2, :3, 3], [1, 3, 0], atol=1e-15)
    np.testing.assert_allclose(
        g[0, 2, :3, :3], 2 * Rotation.from_euler("z", 90, degrees=True).as_matrix(), atol=1e-15
    )


def test_fk_is_batched_over_poses() -> None:
    sk = read_skeleton(_chain_doc().build())
    angles = np.radians([0.0, 90.0, 180.0])
    pose = sk.rest_pose(3).with_rotation(0, Rotation.from_euler("z", angles[:, None]).as_quat())
    g = sk.global_matrices(pose)
    for f in range(3):
        single = sk.global_matrices(pose.frame(f))[0]
        np.testing.assert_allclose(g[f], single, atol=1e-15)
    # Frame 1: root turned 90 deg: the tip, at (0, 3, 0) in root space, lands at (1 - 3, 0, 0).
    np.testing.assert_allclose(g[1, 2, :3, 3], [-2, 0, 0], atol=1e-12)


def test_children_listed_before_parents_still_get_a_valid_order() -> None:
    b = DocBuilder()
    b.add("nodes", {"name": "leaf", "translation": [0, 0, 1]})
    b.add("nodes", {"name": "top", "translation": [5, 0, 0], "children": [0]})
    sk = read_skeleton(b.build())
    assert sk.order.tolist() == [1, 0]
    np.testing.assert_allclose(sk.global_matrices(sk.rest_pose())[0, 0, :3, 3], [5, 0, 1])


def test_matrix_node_decomposed_and_kept_exact() -> None:
    t, q, s = np.array([1.0, -2.0, 3.0]), Rotation.from_rotvec([0.3, -0.2, 0.9]), [1.5, 2, 0.5]
    m = compose_trs(t, q.as_quat(), np.array(s))
    shear = m.copy()
    shear[0, 1] += 0.25  # not representable as TRS
    b = DocBuilder()
    b.add("nodes", {"matrix": m.T.reshape(-1).tolist(), "children": [1]})  # column-major
    b.add("nodes", {"matrix": shear.T.reshape(-1).tolist()})
    sk = read_skeleton(b.build())
    np.testing.assert_allclose(sk.rest_translation[0], t)
    np.testing.assert_allclose(sk.rest_scale[0], s)
    assert Rotation.from_quat(sk.rest_rotation[0]).approx_equal(q, atol=1e-12)
    assert sk.has_matrix.tolist() == [True, True]
    assert any("shear" in n for n in sk.notes)
    g = sk.global_matrices(sk.rest_pose())[0]
    np.testing.assert_array_equal(g[0], m)  # exactly the file's matrix
    np.testing.assert_allclose(g[1], m @ shear, atol=1e-15)
    # Overriding the matrix node switches it to TRS with the override.
    pose = sk.rest_pose().with_translation(1, [0.0, 0.0, 0.0])
    assert not pose.use_rest_matrix[1] and pose.use_rest_matrix[0]


def test_decompose_mirror() -> None:
    m = compose_trs(
        np.zeros(3),
        Rotation.from_euler("y", 30, degrees=True).as_quat(),
        np.array([-2.0, 1.0, 1.0]),
    )
    t, q, s, exact = decompose_matrix(m)
    assert exact
    np.testing.assert_allclose(compose_trs(t, q, s), m, atol=1e-15)
    assert s[0] < 0


def test_names_and_find_node() -> None:
    sk = read_skeleton(_chain_doc([{}, {"name": "tip"}]).build())
    assert sk.names[3] == "node_3"
    assert find_node(sk, "mid") == 1
    assert find_node(sk, 2) == 2
    assert find_node(sk, "node_3") == 3
    with pytest.raises(GltfError, match="ambiguous"):
        find_node(sk, "tip")
    with pytest.raises(GltfError, match=r"node 'elbow' not found \(nodes: root, mid"):
        find_node(sk, "elbow")
    with pytest.raises(GltfError, match="out of range"):
        find_node(sk, 9)


def test_hierarchy_errors() -> None:
    b = DocBuilder()
    b.add("nodes", {"children": [1]})
    b.add("nodes", {"children": [0]})
    with pytest.raises(GltfError, match="cycle"):
        read_skeleton(b.build())
    b = DocBuilder()
    b.add("nodes", {"children": [2]})
    b.add("nodes", {"children": [2]})
    b.add("nodes", {})
    with pytest.raises(GltfError, match="two parents"):
        read_skeleton(b.build())


def test_pose_overrides() -> None:
    sk = read_skeleton(_chain_doc().build())
    pose = sk.rest_pose(2)
    p2 = pose.with_rotation(1, np.array([[0, 0, 0, 1.0], Z90]))
    np.testing.assert_array_equal(pose.rotation[:, 1], [Z90, Z90])  # original untouched
    np.testing.assert_allclose(p2.rotation[0, 1], [0, 0, 0, 1])
    p3 = p2.with_scale(2, [1, 1, 1]).with_weights(0, [0.5])
    assert p3.weights[0].shape == (2, 1)
    with pytest.raises(ValueError, match="expected"):
        pose.with_translation(0, np.zeros((3, 3)))


def test_skin_joint_matrices() -> None:
    b = _chain_doc()
    ibm = np.stack(
        [
            np.linalg.inv(m)
            for m in read_skeleton(_chain_doc().build()).global_matrices(
                read_skeleton(_chain_doc().build()).rest_pose()
            )[0][1:]
        ]
    )
    acc = b.accessor(ibm, mat4=True)
    b.add("skins", {"joints": [1, 2], "inverseBindMatrices": acc})
    b.add("skins", {"joints": [0]})
    doc = b.build()
    sk = read_skeleton(doc)
    skin = read_skin(doc, 0)
    mats = joint_matrices(skin, sk.global_matrices(sk.rest_pose()))
    assert mats.shape == (1, 2, 4, 4)
    np.testing.assert_allclose(mats[0], np.tile(np.eye(4), (2, 1, 1)), atol=1e-6)  # float32 IBM
    plain = read_skin(doc, 1)
    np.testing.assert_array_equal(plain.inverse_binds, np.eye(4)[None])
    with pytest.raises(GltfError, match="skin 5 out of range"):
        read_skin(doc, 5)

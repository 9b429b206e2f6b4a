"""The wrong-angle sweep's closed form against skinning each swept pose (issue 27).

:class:`~psdbake.bake.examples.sweep.SubtreeSplit` turns a joint's subtree rigidly
and measures a sculpt's rms distance from sums over the sample, at any rotation and, as
the sweep does, as a quadratic form in the turn's sine and cosine (issue 26: every joint
of an example in one pass); here both are compared with
the mesh skinned at each swept pose by the rig layer (``lbs``), on the leg fixture, whose
frames are tilted and whose root is a Z-up matrix.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.bake.examples.sweep import SubtreeSplit
from psdbake.bake.spec.rigging import load_rig
from psdbake.gltf.document import load
from psdbake.rig.evaluate import morph_weights, morphed_positions
from psdbake.rig.skeleton import joint_matrices
from psdbake.rig.skinning import lbs

LEG = Path(__file__).resolve().parent.parent / "fixtures" / "leg" / "leg.glb"
RIG = load_rig(load(LEG), 0)


def _skinned(pose, idx: np.ndarray) -> np.ndarray:
    mesh = RIG.mesh
    mats = joint_matrices(RIG.skin, RIG.skeleton.global_matrices(pose))[0]
    base = morphed_positions(mesh, morph_weights(mesh, RIG.skeleton, pose, RIG.mesh_node)[0])
    return lbs(base[idx], mesh.joints[idx], mesh.weights[idx], mats)


@settings(max_examples=25, deadline=None)
@given(
    joint=st.sampled_from(["node_3", "node_4", "node_5"]),
    start=st.floats(-90, 90),
    degrees=st.lists(st.floats(-180, 180), min_size=1, max_size=5),
    seed=st.integers(0, 2**16),
)
@example(joint="node_5", start=30.0, degrees=[0.0, 60.0, 90.0], seed=1)
def test_closed_form_rms_is_the_skinned_distance(joint, start, degrees, seed) -> None:
    skeleton = RIG.skeleton
    node = skeleton.names.index(joint)
    rest = skeleton.rest_rotation[node]
    axis = np.random.default_rng(seed).normal(size=3)
    axis /= np.linalg.norm(axis)

    def turn(d):
        return (Rotation.from_quat(rest) * Rotation.from_rotvec(np.radians(d) * axis)).as_quat()

    pose = skeleton.rest_pose().with_rotation(node, turn(start))
    idx = np.arange(RIG.mesh.vertex_count)
    sculpt = _skinned(pose, idx) + np.random.default_rng(seed).normal(
        scale=0.01, size=(len(idx), 3)
    )
    split = SubtreeSplit(RIG, pose, node, idx)
    split.fit(sculpt)
    np.testing.assert_allclose(split.at_pose(), _skinned(pose, idx), atol=1e-12)
    quats = np.array([turn(d) for d in degrees])
    direct = [
        np.sqrt(np.mean(np.sum((sculpt - _skinned(pose.with_rotation(node, q), idx)) ** 2, axis=1)))
        for q in quats
    ]
    # the expanded sum loses ~1e-16 of |sculpt - b|^2 to rounding: 1e-9 model units
    np.testing.assert_allclose(split.rms(quats), direct, rtol=1e-6, atol=1e-9)
    # the sweep's quadratic form in (1, sin, 1 - cos) of the turn: the same distances
    turned = split.turned_rms(rest, axis, np.asarray(degrees))
    np.testing.assert_allclose(turned, direct, rtol=1e-6, atol=1e-9)

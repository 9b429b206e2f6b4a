"""rig/bones against rigs whose hinge is known by construction (issue 27).

A two-joint chain with a random rest rotation on each joint and a clip that turns the second
joint by known angles about a random axis of its rest frame: the measured main axis is that
axis (up to float32 storage), signed so that the clip's mean bend is positive, and the
range is the angles' extremes.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.rigs import (  # noqa: E402
    Channel,
    Clip,
    Primitive,
    Rig,
    chain_weights,
    quat_axis_angle,
    quat_mul,
    rig_glb,
    tube,
)
from psdbake.gltf.document import load  # noqa: E402
from psdbake.rig.bones import joint_motions  # noqa: E402
from psdbake.rig.clips import read_clips  # noqa: E402
from psdbake.rig.skeleton import read_skeleton, read_skin  # noqa: E402

unit = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.2)


def _rig(rest_axis, rest_deg, hinge, angles) -> Rig:
    pos, nrm, tri, s = tube(
        np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 2.0, 0.1, 8, 6
    )
    joints, weights = chain_weights(s, [1.0], 0.2)
    rest = np.array([quat_axis_angle((0, 0, 1), 10.0), quat_axis_angle(rest_axis, rest_deg)])
    keys = np.array([quat_mul(rest[1], quat_axis_angle(hinge, a)) for a in angles])
    for k in range(1, len(keys)):
        if np.dot(keys[k], keys[k - 1]) < 0:
            keys[k] = -keys[k]
    times = np.linspace(0.0, 1.0, len(angles))
    return Rig("chain", "Mesh", "Mesh", ["a", "b"], [-1, 0], np.array([[0, 0, 0], [1.0, 0, 0]]),
               rest, [Primitive(pos, nrm, joints, weights, tri)],
               Clip("c", [Channel("b", "rotation", times, keys)]))  # fmt: skip


@settings(max_examples=30, deadline=None)
@given(
    rest_axis=unit,
    rest_deg=st.floats(0, 170),
    hinge=unit,
    angles=st.lists(st.floats(-150, 150), min_size=2, max_size=8).filter(
        lambda a: max(a) - min(a) > 5
    ),
)
@example(rest_axis=(1, 0, 0), rest_deg=0.0, hinge=(0, 0, 1), angles=[7.0, 160.0, 7.0])
def test_main_axis_and_range_are_the_hinge(rest_axis, rest_deg, hinge, angles) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "chain.glb"
        path.write_bytes(rig_glb(_rig(rest_axis, rest_deg, hinge, angles)))
        doc = load(path)
        skeleton = read_skeleton(doc)
        node = skeleton.names.index("b")
        motion = joint_motions(skeleton, read_skin(doc, 0).joints, read_clips(doc))[node].main
    assert motion is not None
    a = np.asarray(hinge) / np.linalg.norm(hinge)
    sign = 1.0 if np.mean(angles) >= 0 else -1.0  # signed so that the mean bend is positive
    # float32 keys: the axis to 1e-4, the angles to 0.01 degrees
    np.testing.assert_allclose(motion.axis, sign * a, atol=1e-4)
    low, high = sorted([sign * min(angles), sign * max(angles)])
    assert abs(motion.low_deg - low) < 0.01 and abs(motion.high_deg - high) < 0.01
    assert motion.hinge > 0.9999

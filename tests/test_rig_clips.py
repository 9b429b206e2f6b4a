"""Clip reading and sampling against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_rig_support import DocBuilder

from psdbake.errors import GltfError
from psdbake.rig.clips import Channel, find_clip, read_clips, sample_channel, sample_clip
from psdbake.rig.skeleton import read_skeleton


def _chan(path, interp, times, values) -> Channel:
    return Channel(0, path, interp, np.asarray(times, float), np.asarray(values, float))


def test_step() -> None:
    ch = _chan("translation", "STEP", [0, 1, 2], [[0, 0, 0], [1, 1, 1], [5, 5, 5]])
    out = sample_channel(ch, [-1, 0, 0.99, 1.0, 1.5, 2.0, 7.0])
    np.testing.assert_array_equal(out[:, 0], [0, 0, 0, 1, 1, 5, 5])


def test_linear_and_clamping() -> None:
    ch = _chan("scale", "LINEAR", [1, 3], [[1, 1, 1], [3, 5, 7]])
    out = sample_channel(ch, [0.0, 1.0, 1.5, 3.0, 4.0])
    np.testing.assert_allclose(out, [[1, 1, 1], [1, 1, 1], [1.5, 2, 2.5], [3, 5, 7], [3, 5, 7]])


def test_single_key_is_constant() -> None:
    ch = _chan("translation", "LINEAR", [2.0], [[1, 2, 3]])
    np.testing.assert_array_equal(sample_channel(ch, [0, 2, 9]), [[1, 2, 3]] * 3)


def test_slerp_takes_the_short_arc() -> None:
    q0 = Rotation.from_euler("z", 10, degrees=True).as_quat()
    q1 = -Rotation.from_euler("z", 50, degrees=True).as_quat()  # same rotation, far sign
    ch = _chan("rotation", "LINEAR", [0, 1], [q0, q1])
    out = sample_channel(ch, [0.0, 0.25, 0.5, 1.0])
    angles = Rotation.from_quat(out).as_euler("xyz", degrees=True)[:, 2]
    np.testing.assert_allclose(angles, [10, 20, 30, 50], atol=1e-9)
    np.testing.assert_allclose(out[0], q0)  # keys come back as stored at s = 0
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0)


def test_cubicspline_hand_computed() -> None:
    # Keys t = 0, 2 with values 1, 3; out-tangent b_0 = 4, in-tangent a_1 = -2 (per second).
    # At t = 0.5: s = 0.25, td = 2:
    #   h00 = 2s^3 - 3s^2 + 1 = 0.84375, h10 = s^3 - 2s^2 + s = 0.140625,
    #   h01 = 0.15625, h11 = s^3 - s^2 = -0.046875
    #   p = 0.84375*1 + 2*0.140625*4 + 0.15625*3 + 2*(-0.046875)*(-2) = 2.625
    out = np.array([[9, 9, 9], [1, 1, 1], [4, 4, 4], [-2, -2, -2], [3, 3, 3], [9, 9, 9]], float)
    ch = _chan("translation", "CUBICSPLINE", [0, 2], out)
    v = sample_channel(ch, [-1.0, 0.0, 0.5, 2.0, 3.0])[:, 0]
    np.testing.assert_allclose(v, [1, 1, 2.625, 3, 3])
    np.testing.assert_array_equal(ch.values()[:, 0], [1, 3])


def test_cubicspline_rotation_is_normalized() -> None:
    q0 = np.array([0, 0, 0, 1.0])
    q1 = Rotation.from_euler("x", 90, degrees=True).as_quat()
    tangent = np.array([0.3, 0.0, 0.0, 0.0])
    out = np.stack([tangent, q0, tangent, tangent, q1, tangent])
    ch = _chan("rotation", "CUBICSPLINE", [0, 1], out)
    v = sample_channel(ch, np.linspace(0, 1, 7))
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
    # Hand value at s = 0.5, td = 1: 0.5 q0 + 0.125 b0 + 0.5 q1 - 0.125 a1 = 0.5 (q0 + q1).
    mid = 0.5 * (q0 + q1)
    np.testing.assert_allclose(sample_channel(ch, [0.5])[0], mid / np.linalg.norm(mid))


def _animated_doc(interp="LINEAR"):
    b = DocBuilder()
    b.add(
        "meshes",
        {
            "name": "M",
            "weights": [0.1, 0.2],
            "primitives": [{"attributes": {}, "targets": [{}, {}]}],
        },
    )
    b.add("nodes", {"name": "a", "children": [1], "translation": [0, 1, 0]})
    b.add("nodes", {"name": "b", "mesh": 0, "weights": [0.3, 0.4]})
    b.add("nodes", {"name": "c", "matrix": np.eye(4).reshape(-1).tolist()})
    t = b.accessor(np.array([0.0, 1.0, 2.0]))
    tr = b.accessor(np.array([[0.0, 0, 0], [2, 0, 0], [4, 0, 0]]))
    w = b.accessor(np.array([0.0, 1.0, 1.0, 0.0, 0.5, 0.5]))
    b.add(
        "animations",
        {
            "name": "go",
            "samplers": [
                {"input": t, "output": tr, "interpolation": interp},
                {"input": t, "output": w},
            ],
            "channels": [
                {"sampler": 0, "target": {"node": 0, "path": "translation"}},
                {"sampler": 1, "target": {"node": 1, "path": "weights"}},
                {"sampler": 0, "target": {"path": "translation"}},  # no node: skipped
            ],
        },
    )
    b.add("animations", {"samplers": [], "channels": []})
    return b.build()


def test_read_and_sample_clip() -> None:
    doc = _animated_doc()
    clips = read_clips(doc)
    assert [c.name for c in clips] == ["go", "animation_1"]
    clip = find_clip(clips, "go")
    assert len(clip.channels) == 2 and clip.notes
    assert clip.channels[1].output.shape == (3, 2)  # width = the mesh's target count
    np.testing.assert_array_equal(clip.keyframe_times(), [0, 1, 2])
    assert clip.duration == 2.0 and clip.nodes == [0, 1]
    sk = read_skeleton(doc)
    pose = sample_clip(sk, clip, [0.5, 1.5])
    np.testing.assert_allclose(pose.translation[:, 0], [[1, 0, 0], [3, 0, 0]])
    np.testing.assert_allclose(pose.weights[1], [[0.5, 0.5], [0.75, 0.25]])
    np.testing.assert_allclose(pose.translation[:, 1], 0.0)  # untouched node at rest
    assert pose.use_rest_matrix.tolist() == [False, False, True]
    rest = sample_clip(sk, clips[1], [0.0])
    np.testing.assert_allclose(rest.weights[1], [[0.3, 0.4]])  # node.weights over mesh.weights
    with pytest.raises(GltfError, match=r"animation 'walk' not found \(animations: go"):
        find_clip(clips, "walk")


def test_bad_output_count_is_an_error() -> None:
    doc = _animated_doc("CUBICSPLINE")  # 3 outputs cannot be 3 keys x 3 triplets
    with pytest.raises(GltfError, match="output values for 3 keys"):
        read_clips(doc)


def _random_channels(seed: int) -> list[Channel]:
    rng = np.random.default_rng(seed)
    shared = [np.sort(rng.uniform(0, 2, n)) for n in (2, 5, 9)]
    channels = []
    for i in range(30):
        path = ["rotation", "rotation", "translation", "scale"][i % 4]
        keys = shared[i % 3] if i % 5 else np.sort(rng.uniform(-0.5, 2.5, 1 + i % 7))
        width = 4 if path == "rotation" else 3
        out = rng.normal(size=(keys.size, width))
        if path == "rotation":
            out /= np.linalg.norm(out, axis=1, keepdims=True)
        interpolation = "STEP" if i == 7 else "LINEAR"
        channels.append(Channel(i, path, interpolation, keys, out))
    return channels


@pytest.mark.parametrize("seed", range(4))
def test_batched_linear_sampling_holds_each_channels_bits(seed: int) -> None:
    """The clip's LINEAR channels sampled through its plan (made once, used for every
    batch of times) are sample_channel's bits, channel by channel, for any times."""
    from psdbake.rig.clips import LinearPlan, _linear_channels

    channels = _random_channels(seed)
    plan = LinearPlan.of(channels)
    rng = np.random.default_rng(100 + seed)
    for times in (rng.uniform(-1, 3, 40), np.array([0.5]), np.sort(rng.uniform(0, 2, 7))):
        batched = _linear_channels(plan, times)
        for i, ch in enumerate(channels):
            if ch.interpolation != "LINEAR" or ch.input.size < 2:
                assert i not in batched
                continue
            want = sample_channel(ch, times)
            assert batched[i].shape == want.shape
            assert batched[i].tobytes() == want.tobytes(), (i, ch.path)


def test_a_replaced_clip_samples_its_own_channels() -> None:
    """Clip keeps its LINEAR sampling plan once made; a ``dataclasses.replace`` copy with
    other channels must make its own, not play the original's (review finding)."""
    import dataclasses

    doc = _animated_doc()
    clip = find_clip(read_clips(doc), "go")
    sk = read_skeleton(doc)
    before = sample_clip(sk, clip, [0.5]).translation[0, 0].copy()
    moved = [
        dataclasses.replace(c, output=c.output + 2.0) if c.path == "translation" else c
        for c in clip.channels
    ]
    other = dataclasses.replace(clip, channels=moved)
    np.testing.assert_array_equal(sample_clip(sk, other, [0.5]).translation[0, 0], before + 2.0)
    np.testing.assert_array_equal(sample_clip(sk, clip, [0.5]).translation[0, 0], before)

"""LBS, skinned normals and the per-vertex LBS inverse (pre-skinning correctives)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.rig.skinning import blend_matrices, invert_lbs, lbs, lbs_normals


def _affine(rot: Rotation, t=(0.0, 0.0, 0.0), s=(1.0, 1.0, 1.0)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rot.as_matrix() * np.asarray(s)[None, :]
    m[:3, 3] = t
    return m


def _random_rig(seed: int, v: int, j: int, k: int, scale: bool):
    rng = np.random.default_rng(seed)
    rots = Rotation.random(j, random_state=seed)
    mats = np.stack(
        [
            _affine(rots[i], rng.normal(0, 2, 3), rng.uniform(0.5, 2.0, 3) if scale else (1, 1, 1))
            for i in range(j)
        ]
    )
    joints = rng.integers(0, j, (v, k))
    weights = rng.uniform(0, 1, (v, k))
    weights[rng.uniform(size=(v, k)) < 0.3] = 0.0
    weights[:, 0] += 0.05  # every vertex keeps some weight
    weights /= weights.sum(axis=1, keepdims=True)
    positions = rng.normal(0, 1, (v, 3))
    return positions, joints, weights, mats, rng


def test_identity_joints_give_bind_positions() -> None:
    p, joints, weights, _, _ = _random_rig(1, 50, 5, 4, False)
    mats = np.tile(np.eye(4), (5, 1, 1))
    np.testing.assert_allclose(lbs(p, joints, weights, mats), p, atol=1e-14)


def test_lbs_known_answer() -> None:
    # Joint 0 translates by (1, 0, 0); joint 1 rotates 90 deg about z. A 50/50 vertex at
    # (1, 0, 0) goes to the mean of (2, 0, 0) and (0, 1, 0).
    mats = np.stack(
        [
            _affine(Rotation.identity(), (1, 0, 0)),
            _affine(Rotation.from_euler("z", 90, degrees=True)),
        ]
    )
    out = lbs(np.array([[1.0, 0, 0]]), np.array([[0, 1]]), np.array([[0.5, 0.5]]), mats)
    np.testing.assert_allclose(out, [[1.0, 0.5, 0.0]], atol=1e-15)


def test_weights_are_not_renormalized() -> None:
    mats = np.tile(np.eye(4), (2, 1, 1))
    blend = blend_matrices(np.array([[0, 1]]), np.array([[0.25, 0.25]]), mats)
    np.testing.assert_allclose(blend[0], 0.5 * np.eye(4)[:3])


def test_unused_influences_may_hold_any_joint_index() -> None:
    mats = np.tile(np.eye(4), (2, 1, 1))
    out = lbs(np.ones((1, 3)), np.array([[1, 99]]), np.array([[1.0, 0.0]]), mats)
    np.testing.assert_allclose(out, np.ones((1, 3)))
    with pytest.raises(ValueError, match="out of range"):
        lbs(np.ones((1, 3)), np.array([[1, 99]]), np.array([[0.5, 0.5]]), mats)


def test_chunking_does_not_change_results() -> None:
    p, joints, weights, mats, _ = _random_rig(2, 101, 6, 4, True)
    np.testing.assert_array_equal(
        lbs(p, joints, weights, mats, chunk=7), lbs(p, joints, weights, mats)
    )


def test_normals_use_inverse_transpose() -> None:
    p, joints, weights, mats, rng = _random_rig(3, 40, 4, 4, True)
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    blend = blend_matrices(joints, weights, mats)[:, :, :3]
    expect = np.einsum("vba,vb->va", np.linalg.inv(blend), n)  # L^-T n
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    np.testing.assert_allclose(lbs_normals(n, joints, weights, mats), expect, atol=1e-12)
    # Mirror joint: the normal follows the inverse transpose, not the cofactor's sign flip.
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])[None]
    out = lbs_normals(np.array([[1.0, 0, 0]]), np.array([[0]]), np.array([[1.0]]), mirror)
    np.testing.assert_allclose(out, [[-1.0, 0, 0]])


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    v=st.integers(1, 200),
    j=st.integers(1, 8),
    k=st.sampled_from([1, 2, 4, 8]),
    scale=st.booleans(),
)
def test_inverse_reproduces_sculpt(seed: int, v: int, j: int, k: int, scale: bool) -> None:
    p, joints, weights, mats, rng = _random_rig(seed, v, j, k, scale)
    sculpt = lbs(p, joints, weights, mats) + rng.normal(0, 0.3, (v, 3))
    deltas, report = invert_lbs(sculpt, p, joints, weights, mats)
    back = lbs(p + deltas, joints, weights, mats)
    ok = np.ones(v, dtype=bool)
    ok[report.regularized] = False
    # Exact (to rounding amplified by the conditioning) wherever nothing was regularized.
    tol = 1e-9 * np.maximum(1.0, report.condition[ok] / 100)
    err = np.linalg.norm(back[ok] - sculpt[ok], axis=1)
    assert np.all(err <= tol), err.max()
    assert np.all(report.condition[report.regularized] > report.cond_limit)
    assert np.all(np.isfinite(deltas))


def test_zero_correctives_when_sculpt_is_lbs() -> None:
    p, joints, weights, mats, _ = _random_rig(4, 300, 6, 4, True)
    deltas, report = invert_lbs(lbs(p, joints, weights, mats), p, joints, weights, mats)
    np.testing.assert_allclose(deltas, 0.0, atol=1e-12)
    assert report.max_residual == 0.0 or report.count > 0


def test_unnormalized_weights_are_inverted_as_given() -> None:
    p, joints, weights, mats, rng = _random_rig(5, 30, 4, 4, False)
    weights = weights * 0.5
    sculpt = rng.normal(size=(30, 3))
    deltas, report = invert_lbs(sculpt, p, joints, weights, mats)
    ok = np.setdiff1d(np.arange(30), report.regularized)
    np.testing.assert_allclose(lbs(p + deltas, joints, weights, mats)[ok], sculpt[ok], atol=1e-9)


def test_candy_wrapper_twist_is_detected_and_regularized() -> None:
    # A forearm along x: joint 1 twists 180 degrees about x. Vertices on a ring around the
    # axis, blended 50/50 in the middle, fully on one joint at the ends.
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = np.stack([np.zeros(8), np.cos(angles), np.sin(angles)], axis=1)
    p = np.concatenate([ring + [x, 0, 0] for x in (0.0, 1.0, 2.0)])
    w1 = np.repeat([0.0, 0.5, 1.0], 8)
    weights = np.stack([1 - w1, w1], axis=1)
    joints = np.tile([0, 1], (24, 1))
    mats = np.stack([np.eye(4), _affine(Rotation.from_euler("x", 180, degrees=True))])
    posed = lbs(p, joints, weights, mats)
    np.testing.assert_allclose(posed[8:16, 1:], 0.0, atol=1e-12)  # the collapse itself
    sculpt = posed.copy()
    sculpt[8:16] += ring * 0.8  # the artist re-inflates the wrist
    deltas, report = invert_lbs(sculpt, p, joints, weights, mats)
    assert report.regularized.tolist() == list(range(8, 16))
    assert report.count == 8
    assert report.worst_condition > 1e12
    assert report.worst_vertex in range(8, 16)
    # Collapsed directions cannot be reached: no delta is spent on them, and the miss is
    # reported.
    np.testing.assert_allclose(deltas[8:16], 0.0, atol=1e-9)
    assert report.max_residual == pytest.approx(0.8, rel=1e-9)
    # Vertices on a single joint are exact.
    np.testing.assert_allclose(deltas[:8], 0.0, atol=1e-12)
    np.testing.assert_allclose(deltas[16:], 0.0, atol=1e-12)


def test_near_singular_damping_is_bounded_and_continuous() -> None:
    # 50/50 blend twisted by theta: the perpendicular singular values are |cos(theta / 2)|.
    cond_limit = 100.0
    residual = np.array([[0.0, 1.0, 0.0]])
    out = []
    for theta in (170.0, 178.8, 178.9, 179.0, 179.999):
        mats = np.stack([np.eye(4), _affine(Rotation.from_euler("x", theta, degrees=True))])
        p = np.zeros((1, 3))
        j, w = np.array([[0, 1]]), np.array([[0.5, 0.5]])
        e, report = invert_lbs(lbs(p, j, w, mats) + residual, p, j, w, mats, cond_limit=cond_limit)
        cond = 1 / abs(np.cos(np.radians(theta) / 2))
        assert report.condition[0] == pytest.approx(cond, rel=1e-6)
        assert (report.count == 1) == (cond > cond_limit)
        out.append(np.linalg.norm(e))
    assert max(out) <= cond_limit * (1 + 1e-9)  # amplification bounded by cond_limit / s_max
    assert abs(out[1] - out[2]) < 0.02 * out[1]  # no jump across the threshold (~178.85 deg)
    assert out[-1] < 1.0  # fully collapsed: damped towards zero


def test_zero_weight_vertex() -> None:
    mats = np.tile(np.eye(4), (1, 1, 1))
    e, report = invert_lbs(
        np.ones((1, 3)), np.zeros((1, 3)), np.array([[0]]), np.array([[0.0]]), mats
    )
    np.testing.assert_array_equal(e, 0.0)
    assert report.count == 1 and np.isinf(report.worst_condition)


def test_floor_skips_vertices_that_cannot_reach_it() -> None:
    """With a floor, vertices whose residual is too small to give a delta of that length
    are not inverted (condition NaN) and every delta below the floor is exactly zero; the
    rest equals the unfloored inversion."""
    rng = np.random.default_rng(11)
    mats = np.stack([np.eye(4), _affine(Rotation.from_euler("z", 70, degrees=True))])
    v = 400
    p = rng.normal(size=(v, 3))
    j = np.tile([0, 1], (v, 1))
    w = np.stack([np.linspace(0, 1, v), 1 - np.linspace(0, 1, v)], axis=1)
    e0 = np.zeros((v, 3))
    e0[:50] = rng.normal(size=(50, 3)) * 0.1
    e0[50:60] = 1e-9  # below the floor
    sculpt = lbs(p + e0, j, w, mats)
    full, _ = invert_lbs(sculpt, p, j, w, mats)
    floored, report = invert_lbs(sculpt, p, j, w, mats, floor=1e-6)
    np.testing.assert_allclose(floored[:50], full[:50], atol=1e-12)
    assert np.all(floored[50:] == 0.0)
    assert np.isnan(report.condition[60:]).all() and np.isfinite(report.condition[:50]).all()
    assert report.worst_condition == pytest.approx(np.nanmax(report.condition))

"""The posed-space bound (psdbake.psd.bound, rig.skinning.posed_lengths): what it promises.

- identity wherever |L delta| <= the limit (so at every example), bit for bit;
- |L delta| <= BOUND_FACTOR * limit after it, whatever came in;
- continuous (C1) in the length it normalizes;
- posed_lengths equals |blend @ delta| computed the long way, and its cheap upper bound
  never hides an entry that exceeds the limit.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FIXTURES
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

from psdbake.psd.bound import BOUND_FACTOR, apply_bound, bound_scale
from psdbake.rig.skeleton import joint_matrices
from psdbake.rig.skinning import blend_matrices, posed_lengths


def test_identity_within_the_limit_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    d = rng.normal(size=(5, 40, 3))
    moved = np.linalg.norm(d, axis=2)
    limit = moved.max(axis=0)  # every entry within: the field an example reproduces
    before = d.copy()
    assert apply_bound(d, moved, limit) == 0
    assert np.array_equal(d, before)


@settings(max_examples=60, deadline=None)
@given(
    u=hnp.arrays(np.float64, 50, elements=st.floats(0.0, 1e6)),
    limit=st.floats(1e-9, 1e3),
)
def test_after_the_bound_no_length_exceeds_the_factor(u: np.ndarray, limit: float) -> None:
    moved = u * limit
    scaled = moved * bound_scale(moved[None], np.full(50, limit))[0]
    assert np.all(scaled <= BOUND_FACTOR * limit * (1 + 1e-12))
    # and nothing within the limit is touched
    inside = moved <= limit
    assert np.array_equal(scaled[inside], moved[inside])


def test_scale_is_c1_in_the_length() -> None:
    u = np.linspace(0.0, 4.0, 400_001)
    s = bound_scale(u[None], np.ones(u.size))[0] * u  # the length after the bound
    slope = np.diff(s) / np.diff(u)
    # no jump in the slope anywhere (a C0 kink would jump by O(1) in one step of 1e-5)
    assert np.max(np.abs(np.diff(slope))) < 1e-3
    assert s.max() <= BOUND_FACTOR + 1e-12


def test_zero_limit_means_no_corrective_and_scale_one() -> None:
    s = bound_scale(np.array([[0.0, 1.0]]), np.array([0.0, 0.0]))
    assert np.array_equal(s, np.ones((1, 2)))


def _rig(rng: np.random.Generator, v: int, j: int, p: int, scale: float = 1.0):
    joints = rng.integers(0, j, size=(v, 4))
    weights = rng.dirichlet(np.ones(4), size=v)
    weights[rng.random(v) < 0.3, 3] = 0.0  # unused slots
    mats = np.zeros((p, j, 4, 4))
    mats[..., :3, :3] = Rotation.random(p * j, random_state=1).as_matrix().reshape(p, j, 3, 3)
    mats[..., :3, :3] *= scale
    mats[..., :3, 3] = rng.normal(size=(p, j, 3))
    mats[..., 3, 3] = 1.0
    return joints, weights, mats


def _brute(d, joints, weights, mats) -> np.ndarray:
    out = np.empty(d.shape[:2])
    for t in range(d.shape[0]):
        lin = blend_matrices(joints, weights, mats[t])[:, :, :3]
        out[t] = np.linalg.norm(np.einsum("vab,vb->va", lin, d[t]), axis=1)
    return out


def test_posed_lengths_match_the_blend_computed_the_long_way() -> None:
    rng = np.random.default_rng(11)
    joints, weights, mats = _rig(rng, 300, 5, 7, scale=1.3)  # scaled joints: ||L|| > 1
    d = rng.normal(size=(7, 300, 3))
    exact = _brute(d, joints, weights, mats)
    got = posed_lengths(d, joints, weights, mats[..., :3, :3])
    np.testing.assert_allclose(got, exact, rtol=1e-12, atol=1e-14)
    # with a limit: entries that exceed it are exact, the others are an upper bound <= it
    below = np.quantile(exact, 0.7, axis=0)
    cheap = posed_lengths(d, joints, weights, mats[..., :3, :3], below=below)
    over = exact > below[None]
    np.testing.assert_allclose(cheap[over], exact[over], rtol=1e-12)
    assert np.all(cheap >= exact * (1 - 1e-12))
    assert np.all(cheap[~over & (cheap > below[None])] == exact[~over & (cheap > below[None])])


def test_joint_matrices_of_a_real_skeleton_feed_posed_lengths() -> None:
    """The bake's path: joint matrices from a skeleton (fixtures' elbow), linear parts."""
    from fixtures.truth import load_rig

    rig = load_rig(FIXTURES / "elbow" / "elbow.glb")
    pose = rig.skeleton.rest_pose(2)
    mats = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))
    d = np.random.default_rng(0).normal(size=(2, rig.mesh.vertex_count, 3))
    got = posed_lengths(d, rig.mesh.joints, rig.mesh.weights, mats[..., :3, :3])
    np.testing.assert_allclose(got, _brute(d, rig.mesh.joints, rig.mesh.weights, mats), rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    spread=st.floats(0.1, 100.0),
    scale=st.floats(0.5, 2.0),
)
def test_bound_holds_on_random_rigs_at_far_poses(seed: int, spread: float, scale: float) -> None:
    """The bake's sequence (posed lengths with the cheap filter, then apply_bound) on a
    random rig: afterwards no vertex moves further than BOUND_FACTOR x its limit, measured
    the long way, whatever the deltas (up to 100x the examples' size) and joint scales."""
    rng = np.random.default_rng(seed)
    joints, weights, mats = _rig(rng, 120, 4, 6, scale=scale)
    examples = rng.normal(size=(3, 120, 3)) * 0.01
    limit = posed_lengths(examples, joints, weights, mats[:3, :, :3, :3]).max(axis=0)
    d = rng.normal(size=(6, 120, 3)) * 0.01 * spread
    moved = posed_lengths(d, joints, weights, mats[..., :3, :3], below=limit)
    apply_bound(d, moved, limit)
    after = _brute(d, joints, weights, mats)
    assert np.all(after <= BOUND_FACTOR * limit[None] * (1 + 1e-9))


# -------------------------------------------------- issue 26: looser between the examples
def _ball_case() -> tuple[np.ndarray, np.ndarray]:
    """Two sculpted examples (own radius 1) and the rest column (-inf: covers nothing)."""
    return np.array([1.0, 1.0, -np.inf]), np.array([0.0, 0.0, 2.0])


def test_between_share_is_one_near_an_example_and_zero_beyond_its_ball() -> None:
    from psdbake.psd.bound import BETWEEN_SHARE, between_share

    radii, _ = _ball_case()
    d = np.linspace(0.0, 2.0, 2001)  # distance to example 0; example 1 and rest far away
    r = np.stack([d, np.full_like(d, 5.0), np.full_like(d, 5.0)], axis=1)
    n = between_share(r, radii[None])
    assert np.all(n[d <= BETWEEN_SHARE] == 1.0)
    assert np.all(n[d >= 1.0] == 0.0)
    assert np.all((n >= 0.0) & (n <= 1.0))
    assert np.all(np.diff(n) <= 0.0)  # fades monotonically with the distance
    slope = np.diff(n) / np.diff(d)
    # C1: the slope (at most 3 here) changes by 6 / w^2 x 1e-3 = 0.024 a step, no jump
    assert np.max(np.abs(np.diff(slope))) < 0.03


def test_between_limit_is_never_below_the_plain_limit() -> None:
    from psdbake.psd.bound import BETWEEN_FACTOR, between_limit

    b = np.array([0.0, 1.0, 2.0])
    share = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 1.0]])
    got = between_limit(b, share)
    assert np.array_equal(got[0], b)  # outside every ball: the plain limit, bit for bit
    half = 1 + (BETWEEN_FACTOR - 1) / 2
    assert np.allclose(got[1], b * np.array([BETWEEN_FACTOR, half, BETWEEN_FACTOR]))
    assert np.array_equal(between_limit(b, None), b)


def test_apply_bound_takes_a_limit_per_pose() -> None:
    rng = np.random.default_rng(5)
    d = rng.normal(size=(4, 30, 3))
    moved = np.linalg.norm(d, axis=2)
    limit = np.tile(moved.max(axis=0) / 3.0, (4, 1))
    limit[1] *= 100.0  # pose 1 within its limit everywhere: untouched
    before = d.copy()
    apply_bound(d, moved, limit)
    assert np.array_equal(d[1], before[1])
    after = np.linalg.norm(d, axis=2)
    assert np.all(after <= BOUND_FACTOR * limit * (1 + 1e-12))
    assert not np.array_equal(d[0], before[0])


def test_wpsd_between_share_is_one_at_the_examples_and_gaussian_only() -> None:
    from psdbake.psd import wpsd

    rng = np.random.default_rng(2)
    x = rng.uniform(-1.0, 1.0, size=(6, 2))
    w = np.round(rng.uniform(0.2, 1.0, size=(30, 2)) * 4) / 4
    names = [f"e{k}" for k in range(6)]
    far = np.full((1, 2), 50.0)
    share = {}
    for kernel in ("gaussian", "wendland"):
        for falloff in ("auto", "none"):
            system = wpsd.build(x, names, w, kernel=kernel, falloff=falloff, sigma_scale=1.0)
            share[kernel, falloff] = wpsd.solve(system, warn=False).between(
                np.concatenate([x, far])
            )
    got = share["gaussian", "auto"]
    assert got is not None and got.shape == (7, 30)
    assert np.all(got[:6] == 1.0)  # at every example: deep between
    assert np.all(got[6] == 0.0)  # far from every example: the plain limit
    assert share["gaussian", "none"] is None  # no falloff, no balls
    assert share["wendland", "auto"] is None  # the plain limit for other kernels


def test_between_limit_follows_the_interpolated_lengths_deep_between_only() -> None:
    """Issue 26 (the forearm): with the interpolated posed lengths l the limit is
    (1 - n) B + n min(B, max(F l, s b)): B (the looser limit) outside every ball, never
    above B, never below s b deep between the examples, F l where that is in between."""
    from psdbake.psd.bound import LENGTH_FACTOR, LENGTH_FLOOR, between_limit

    b = np.array([1.0, 1.0, 1.0, 1.0, 2.0])
    share = np.array([[0.0] * 5, [1.0] * 5, [0.5] * 5])
    lengths = np.tile([0.8, 0.2, -0.5, 5.0, 1.0], (3, 1))
    loose = between_limit(b, share)
    got = between_limit(b, share, lengths)
    assert np.array_equal(got[0], loose[0])  # outside every ball: as without the lengths
    assert np.all(got <= loose)
    follow = np.maximum(LENGTH_FACTOR * lengths[1], LENGTH_FLOOR * b)
    assert np.allclose(got[1], np.minimum(loose[1], follow))
    assert got[1, 0] == pytest.approx(LENGTH_FACTOR * 0.8)  # F l binds
    assert got[1, 1] == got[1, 2] == pytest.approx(LENGTH_FLOOR)  # a dip, a negative l
    assert got[1, 3] == loose[1, 3]  # l above the looser limit: that limit
    assert np.allclose(got[2], 0.5 * loose[2] + 0.5 * np.minimum(loose[2], follow))
    # at an example l_i = b_ik >= the corrective's own posed length: never below it
    assert np.all(between_limit(b, np.ones((1, 5)), b[None]) >= b)


def test_wpsd_interpolate_lengths_is_the_weights_times_the_lengths() -> None:
    from psdbake.psd import wpsd

    rng = np.random.default_rng(7)
    x = rng.uniform(-1.0, 1.0, size=(5, 2))
    w = np.round(rng.uniform(0.2, 1.0, size=(40, 2)) * 4) / 4
    system = wpsd.build(x, [f"e{k}" for k in range(5)], w, sigma_scale=1.0, falloff="auto")
    solver = wpsd.solve(system, warn=False)
    lengths = rng.uniform(0.0, 2.0, size=(solver.n_examples, 40))
    lengths[solver.rest_index] = 0.0  # the rest example's corrective is zero (the bake's)
    q = rng.uniform(-1.5, 1.5, size=(9, 2))
    got = solver.interpolate_lengths(q, lengths)
    c = solver.evaluate_weights(q)[:, solver.row_index]  # (P, V, N)
    assert got.shape == (9, 40)
    assert np.allclose(got, np.einsum("pvn,nv->pv", c, lengths), rtol=1e-12, atol=1e-12)
    at = solver.interpolate_lengths(solver.features, lengths)
    assert np.allclose(at, lengths, atol=1e-6)  # exact at the examples

"""The rotvec controls computed together: per element the per-control bits (issue 26).

:class:`~psdbake.psd.pose_batch.RotvecGroup` stacks a pose space's rotvec controls (67 on
a production character) and computes their features and geodesic distances in one pass,
component by component; the bake's bytes depend on every bit, so both are held here to
:class:`~psdbake.psd.pose_space.Control`'s own arithmetic, one control at a time, on poses
that reach the sign choice's edges: equal and opposite quaternions, half turns (``qa . qb
= 0``), tiny and large turns, and scales other than 1, in blocks of any size.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from psdbake.psd import pose_batch
from psdbake.psd.pose_space import Control, PoseSpace


def _quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q[: n // 6, :3] *= 1e-7  # near rest
    q[n // 6 : n // 3, 3] = 0.0  # half turns
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, 3:] < 0, -q, q) if n > 4 else q


def _poses(seed: int, p: int, g: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [_quats(rng, p) for _ in range(g)]


@given(st.integers(0, 2**32 - 1), st.integers(1, 9), st.sampled_from([1, 7, 1 << 16]))
@example(0, 67, 1 << 16)
@example(1, 3, 7)
@example(2, 4, 1 << 16)  # the translation between rotvec controls (pos 2 of 5)
def test_group_is_each_controls_bits(seed: int, g: int, block: int) -> None:
    rng = np.random.default_rng(seed)
    g = max(g, 2)  # the group needs two rotvec controls
    controls = [Control(f"j{i}", scale=float(rng.choice([1.0, 0.37, 2.5]))) for i in range(g)]
    pos = seed % (g + 1)  # the translation among the rotvec controls: their columns split
    controls.insert(pos, Control("t", kind="translation"))
    space = PoseSpace(controls)
    a_vals, b_vals = _poses(seed, 40, g), _poses(seed + 1, 6, g)
    b_vals = [np.concatenate([b, a[:3], -a[3:5]]) for a, b in zip(a_vals, b_vals, strict=True)]
    b_vals[0][-1] = np.array([1.0, 0.0, 0.0, 0.0])  # qa . qb = 0 against the rest rows
    t = rng.normal(size=(40, 3)), rng.normal(size=(len(b_vals[0]), 3))
    a_all = [*a_vals[:pos], t[0], *a_vals[pos:]]
    fa = space.features(a_all)
    fb = space.features([*b_vals[:pos], t[1], *b_vals[pos:]])
    saved = pose_batch.BLOCK_ELEMENTS
    pose_batch.BLOCK_ELEMENTS = block
    try:
        got = space.control_sq_distances(fa, fb)
    finally:
        pose_batch.BLOCK_ELEMENTS = saved
    for i, c in enumerate(controls):
        sl, raw = space.slices[i], a_all[i]
        if c.kind == "rotation":  # as the space validates them
            raw = raw / np.linalg.norm(raw, axis=1)[:, None]
        assert np.array_equal(fa[:, sl], c.features(raw))
        assert np.array_equal(got[:, :, i], c.sq_distances(fa[:, sl], fb[:, sl])), c.name


@given(st.integers(0, 2**32 - 1), st.sampled_from([0, 1 << 21]))
@example(0, 1 << 21)
@example(2, 0)
def test_kept_rows_are_the_computed_bits(seed: int, keep: int) -> None:
    """The rows a group keeps between calls (a bake evaluates the same poses again) give
    the bits of a fresh space's computation, whatever the rows' order, repeats and other
    side, per control and summed over the controls (``sq_distance_matrix``); each distinct
    row is computed once per other side and kind while the cache has room."""
    rng = np.random.default_rng(seed)
    g = 5
    space = PoseSpace([Control(f"j{i}", scale=float(rng.choice([1.0, 0.37]))) for i in range(g)])
    fa = space.features(_poses(seed, 30, g))
    sides = [space.features(_poses(seed + k, 4 + k, g)) for k in (1, 2)]
    calls = [np.arange(10), np.arange(5, 30), rng.integers(0, 30, 40), np.arange(30)[::-1]]
    fresh = [
        [PoseSpace(space.controls).control_sq_distances(fa[r], fb) for r in calls] for fb in sides
    ]
    computed: list[int] = []
    real = pose_batch.rotvec_sq_distances

    def counting(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
        computed.append(a.shape[0])
        return real(a, b, s)

    saved = pose_batch.CACHE_ELEMENTS, pose_batch.rotvec_sq_distances
    pose_batch.CACHE_ELEMENTS, pose_batch.rotvec_sq_distances = keep, counting
    try:
        for fb, want in zip(sides, fresh, strict=True):
            for rows, expected in zip(calls, want, strict=True):
                got = space.control_sq_distances(fa[rows], fb)
                assert np.array_equal(got.view(np.uint64), expected.view(np.uint64))
                # every control rotvec: the kept sums are the per-control rows' sums
                sums = space.sq_distance_matrix(fa[rows], fb)
                assert np.array_equal(sums.view(np.uint64), expected.sum(-1).view(np.uint64))
    finally:
        pose_batch.CACHE_ELEMENTS, pose_batch.rotvec_sq_distances = saved
    if keep:  # every distinct row once against each side, per-control and summed
        assert sum(computed) == 2 * 2 * 30
    else:
        assert sum(computed) == 2 * 2 * sum(len(set(r.tolist())) for r in calls)

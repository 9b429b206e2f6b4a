"""The buffered row kernel of the skin inversion (``rig/inversion_rows.py``, issue 11 part
E) gives the bits of the one-row-per-entry code it replaced (kept as
``tests/reference_inversion.py``), on 1-3 threads and any chunk size, and its per-vertex
largest move is the ``numpy.linalg.norm`` maximum the pose checks computed."""

from __future__ import annotations

import numpy as np
import pytest

from psdbake.rig.inversion import _invert_rows, invert_lbs_many
from tests import reference_inversion as ref
from tests.test_bake_speed import _rig


def _same(a, b) -> None:
    for (d1, r1), (d2, r2) in zip(a, b, strict=True):
        assert np.array_equal(d1.view(np.uint64), d2.view(np.uint64))  # -0.0 too
        if r1.condition is not None or r2.condition is not None:
            assert np.array_equal(r1.condition, r2.condition, equal_nan=True)
        assert np.array_equal(r1.regularized, r2.regularized)
        assert (r1.max_residual, r1.zero_residual) == (r2.max_residual, r2.zero_residual)
        assert (r1.worst_condition, r1.worst_vertex, r1.finite_condition) == (
            r2.worst_condition,
            r2.worst_vertex,
            r2.finite_condition,
        )


@pytest.mark.parametrize("seed", [0, 5])
@pytest.mark.parametrize("floor", [0.0, 1e-4, 3e-3])
@pytest.mark.parametrize("shared_base", [True, False])
def test_kernel_keeps_the_bits_on_any_thread_count(
    seed: int, floor: float, shared_base: bool
) -> None:
    p, joints, weights, mats, sculpts = _rig(seed, v=2500)
    bases = [p] * len(sculpts) if shared_base else [p + 1e-3 * e for e in range(len(sculpts))]
    expected = ref.invert_lbs_many(sculpts, bases, joints, weights, mats, floor=floor)
    assert any(r.count for _, r in expected)  # the damped path ran
    for workers, chunk, keep in ((1, None, True), (2, 97, False), (3, 1000, True)):
        moves = np.full(len(p), np.nan)
        got = invert_lbs_many(
            sculpts,
            bases,
            joints,
            weights,
            mats,
            floor=floor,
            workers=workers,
            chunk=chunk,
            keep_condition=keep,
            moves=moves,
        )
        if not keep:
            expected_lean = ref.invert_lbs_many(
                sculpts, bases, joints, weights, mats, floor=floor, keep_condition=False
            )
            _same(expected_lean, got)
        else:
            _same(expected, got)
        norms = np.max([np.linalg.norm(d, axis=1) for d, _ in expected], axis=0)
        assert np.array_equal(moves, norms)


def test_sparse_active_set_and_singular_rows() -> None:
    """Mostly-below-floor chunks (the gathered condition path), rows with no weight
    (det 0) and exactly singular blends keep the reference's bits."""
    p, joints, weights, mats, sculpts = _rig(7, v=1500, examples=3)
    weights[100:140] = 0.0
    for floor in (1e-3, 5e-2, 10.0):
        expected = ref.invert_lbs_many(sculpts, [p] * 3, joints, weights, mats, floor=floor)
        got = invert_lbs_many(sculpts, [p] * 3, joints, weights, mats, floor=floor, workers=2)
        _same(expected, got)


def test_row_function_keeps_its_signature_and_bits() -> None:
    rng = np.random.default_rng(3)
    n = 3000
    m = rng.normal(size=(12, n))
    m[[0, 5, 10]] += 1.0
    m[:, :7] = 0.0  # no weight: singular
    m[:, 7:9] = np.outer(np.r_[1.0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0], [1, 1]) * 1e-9
    sculpt, pos = rng.normal(size=(3, n)), rng.normal(size=(3, n))
    for floor in (0.0, 0.5):
        a = ref._invert_rows(m, sculpt, pos, 1e3, floor)
        b = _invert_rows(m, sculpt, pos, 1e3, floor)
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y, equal_nan=True)

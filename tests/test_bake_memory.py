"""Issue 11, part D: the leaner paths of the PSD bake give the results of the ones they
replace (bit for bit), whatever the thread count."""

from __future__ import annotations

import numpy as np
import pytest

from psdbake.rig.inversion import invert_lbs_many
from tests.test_bake_speed import _rig


@pytest.mark.parametrize("floor", [0.0, 2e-4])
def test_condition_summaries_are_those_of_the_condition_numbers(floor: float) -> None:
    p, joints, weights, mats, sculpts = _rig(0)
    full = invert_lbs_many(sculpts, [p] * len(sculpts), joints, weights, mats, floor=floor)
    assert any(r.count for _, r in full)  # the damped path ran
    for workers, chunk in ((1, None), (2, 129), (3, 1000)):
        lean = invert_lbs_many(
            sculpts,
            [p] * len(sculpts),
            joints,
            weights,
            mats,
            floor=floor,
            workers=workers,
            chunk=chunk,
            keep_condition=False,
        )
        for (d1, r1), (d2, r2) in zip(full, lean, strict=True):
            c = r1.condition
            assert c is not None and r2.condition is None
            assert np.array_equal(d1, d2)
            # the formulas the bake and the reports used on the (V,) array
            assert r2.finite_condition == float(np.max(c[np.isfinite(c)], initial=1.0))
            assert r2.worst_condition == float(np.nanmax(c, initial=0.0))
            assert r2.worst_vertex == (None if np.isnan(c).all() else int(np.nanargmax(c)))
            assert np.array_equal(r2.regularized, np.flatnonzero(c > r1.cond_limit))
            assert (r1.worst_condition, r1.worst_vertex) == (r2.worst_condition, r2.worst_vertex)


def test_condition_summaries_when_nothing_is_computed() -> None:
    p, joints, weights, mats, sculpts = _rig(4, v=300, examples=2)
    ((_, r),) = invert_lbs_many(
        [p.astype(np.float32)],
        [p],
        joints,
        weights,
        mats[:1] * 0 + np.eye(4),
        floor=1.0,
        keep_condition=False,
    )
    assert (r.worst_condition, r.worst_vertex, r.finite_condition, r.count) == (0.0, None, 1.0, 0)

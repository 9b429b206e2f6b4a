"""scipy's ``Rotation`` arithmetic on whole arrays, bit for bit (issue 26, item 6).

The sample stage's slerp and the rotation controls' values were scipy's; they are now
:mod:`psdbake.rig.rotation_math`'s vectorized replicas (scipy's compiled loop paid about a
microsecond per quaternion product). The bake's bytes depend on every bit, so each
replica is held to scipy itself: random and edge-case quaternions (tiny angles on both
sides of the 1e-3 Taylor switch, w = 0 with every sign case of the canonical form, signed
zeros, scales far from 1), and the slerp of the clips against scipy's formula.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.rig.clips import _slerp
from psdbake.rig.rotation_math import (
    scipy_as_rotvec,
    scipy_from_rotvec,
    scipy_inverse,
    scipy_normalized,
    scipy_product,
)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bits: the values and the signs of zeros."""
    return np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))


def _quats(seed: int, n: int = 4000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4)) * rng.choice([1e-3, 1.0, 1e3], size=(n, 1))
    q[: n // 8, :3] *= rng.choice([1e-7, 1e-4, 4e-4, 6e-4], size=(n // 8, 1))  # near identity
    q[n // 8 : n // 4, 3] = 0.0  # half turns: the canonical sign from x, y, z
    q[n // 4 : n // 4 + 50, :2] = 0.0
    q[n // 4 + 50 : n // 4 + 60, 0] = -0.0
    q[n // 4 : n // 4 + 60, 3] = 0.0
    return q


@given(st.integers(0, 2**32 - 1))
@example(0)
def test_normalize_inverse_product_are_scipys_bits(seed: int) -> None:
    q, p = _quats(seed), _quats(seed + 1)
    assert _same(scipy_normalized(q), Rotation.from_quat(q).as_quat())
    pn, qn = scipy_normalized(p), scipy_normalized(q)
    assert _same(scipy_inverse(pn), Rotation.from_quat(p).inv().as_quat())
    product = (Rotation.from_quat(p) * Rotation.from_quat(q)).as_quat()
    assert _same(scipy_product(pn, qn), product)
    # broadcast: one rotation against many, as the controls' rest against every frame
    assert _same(
        scipy_product(pn[:1], qn), (Rotation.from_quat(p[0]) * Rotation.from_quat(q)).as_quat()
    )


@given(st.integers(0, 2**32 - 1))
@example(0)
def test_rotation_vectors_are_scipys_bits(seed: int) -> None:
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(4000, 3)) * rng.choice([1e-6, 5e-4, 9.9e-4, 1e-3, 1.0, 3.0], (4000, 1))
    v[:10] = 0.0
    assert _same(scipy_from_rotvec(v), Rotation.from_rotvec(v).as_quat())
    q = _quats(seed)
    assert _same(scipy_as_rotvec(scipy_normalized(q)), Rotation.from_quat(q).as_rotvec())


def _scipy_slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The clips' slerp as it was written with scipy."""
    r0 = Rotation.from_quat(q0)
    rel = (r0.inv() * Rotation.from_quat(q1)).as_rotvec()
    out = (r0 * Rotation.from_rotvec(rel * s[:, None])).as_quat()
    flip = np.sum(out * q0, axis=1) < 0
    out[flip] = -out[flip]
    return out


@given(st.integers(0, 2**32 - 1))
@example(0)
def test_slerp_is_scipys_bits(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q0 = _quats(seed, 2000)
    near = q0 + rng.normal(scale=1e-4, size=q0.shape)  # consecutive keys: a small turn
    q1 = np.where(rng.random((2000, 1)) < 0.5, near, _quats(seed + 7, 2000))
    s = rng.random(2000)
    s[:100] = 0.0
    s[100:200] = 1.0
    assert _same(_slerp(q0, q1, s), _scipy_slerp(q0, q1, s))

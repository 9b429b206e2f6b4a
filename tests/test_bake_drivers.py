"""Tests for psdbake.bake.curves.drivers.

Reference samplers here are independent of the module: ``np.interp`` for LINEAR, a
searchsorted lookup for STEP, and ``scipy.interpolate.CubicHermiteSpline`` built segment by
segment for CUBICSPLINE.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicHermiteSpline

from psdbake.bake.curves.drivers import reduce_keys, sample_times
from psdbake.bake.write.channels import (
    ExistingChannel,
    MergedChannel,
    merge_weights,
    narrow,
    sample_existing,
    sample_existing_derivative,
)

F32 = np.float32

# ------------------------------------------------------------------------------ references


def ref_linear(times, values, t):
    times = np.asarray(times, float)
    out = np.zeros((len(t), values.shape[1]))
    for m in range(values.shape[1]):
        out[:, m] = np.interp(t, times, values[:, m])
    return out


def ref_step(times, values, t):
    k = np.clip(np.searchsorted(np.asarray(times, float), t, side="right") - 1, 0, None)
    return np.asarray(values, float)[k]


def ref_cubic(times, values, t, *, nu=0):
    """glTF CUBICSPLINE via scipy, one Hermite spline per segment (tangents per second)."""
    times = np.asarray(times, float)
    values = np.asarray(values, float)
    out = np.zeros((len(t), values.shape[2]))
    out[:] = 0.0 if nu else values[0, 1]
    after = t >= times[-1]
    out[after] = 0.0 if nu else values[-1, 1]
    for k in range(len(times) - 1):
        sel = (t >= times[k]) & (t < times[k + 1])
        if sel.any():
            spline = CubicHermiteSpline(
                times[k : k + 2], values[k : k + 2, 1], np.stack([values[k, 2], values[k + 1, 0]])
            )
            out[sel] = spline(t[sel], nu)
    return out


def ref_sample(ch: ExistingChannel, t):
    return {"LINEAR": ref_linear, "STEP": ref_step, "CUBICSPLINE": ref_cubic}[ch.interpolation](
        ch.times, ch.values, t
    )


def bits(a):
    return np.asarray(a, dtype=F32).view(np.uint32)


def strictly_increasing_f32(t):
    return bool(np.all(np.diff(np.asarray(t).astype(F32)) > 0))


# ------------------------------------------------------------------------------ sample_times


def test_sample_times_union_of_keys_and_grid():
    keys = np.array([0.0, 0.5, 0.51, 0.7000031, 1.0])
    t = sample_times(keys, 0.0, 1.0, 10)
    grid = (np.arange(11) / 10).astype(F32).astype(float)
    assert strictly_increasing_f32(t)
    assert np.isin(keys.astype(F32).astype(float), t).all()
    # 0.7 is 3.1e-6 from a keyframe: the keyframe time wins; every other grid point is there.
    assert not np.isin(grid[7], t)
    assert np.isin(np.delete(grid, 7), t).all()
    assert len(t) == 11 - 1 + 2  # 0.51 and 0.7000031 added, grid 0.7 dropped
    assert np.array_equal(t, t.astype(F32).astype(float))  # float32-representable


def test_sample_times_keeps_keys_one_ulp_apart():
    k = F32(0.25)
    keys = np.array([0.0, np.nextafter(k, F32(-1)), k, 1.0], dtype=F32)
    t = sample_times(keys, 0.0, 1.0, 4)
    assert np.isin(keys.astype(float), t).all()
    assert strictly_increasing_f32(t)


def test_sample_times_end_not_on_grid():
    t = sample_times([], 0.0, 1.05, 10)
    assert t[-1] == float(F32(1.05)) and t[-2] == float(F32(1.0))
    # A grid point closer than min_gap to the end is dropped.
    t = sample_times([], 0.0, 1.0 + 2e-6, 10)
    assert t[-1] == float(F32(1.0 + 2e-6)) and abs(t[-2] - 0.9) < 1e-6


@settings(max_examples=200, deadline=None)
@given(
    keys=st.lists(st.floats(0, 5, allow_nan=False), max_size=30),
    near=st.lists(st.tuples(st.integers(0, 150), st.floats(-2e-5, 2e-5)), max_size=10),
    start=st.floats(0, 1),
    span=st.floats(0, 4),
    rate=st.sampled_from([1.0, 24.0, 30.0, 29.97, 60.0, 7.3]),
)
def test_sample_times_properties(keys, near, start, span, rate):
    end = start + span
    # Keys close to grid points exercise the merge rule.
    keys = np.array(keys + [start + i / rate + e for i, e in near if start + i / rate <= end])
    keys = np.clip(keys, start, end) if len(keys) else keys
    t = sample_times(keys, start, end, rate)
    t32 = t.astype(F32)
    assert strictly_increasing_f32(t) and np.array_equal(t32.astype(float), t)
    k32 = np.unique(np.asarray(keys, float).astype(F32))
    k32 = k32[(k32 >= F32(start)) & (k32 <= F32(end))]
    assert np.isin(k32, t32).all()  # every keyframe time, exactly
    n = int(np.ceil(span * rate - 1e-9))
    grid = np.append(start + np.arange(n) / rate, end).astype(F32).astype(float)
    for g in grid:  # every grid time is there, or something within 1e-5 s of it is
        assert np.min(np.abs(t - g)) < 1e-5 + 1e-6
    close = np.diff(t) < 1e-5
    is_key = np.isin(t32, k32)
    # Samples closer than min_gap are only ever two keyframe times.
    assert np.all(is_key[:-1][close] & is_key[1:][close])


def test_sample_times_rejects_bad_input():
    with pytest.raises(ValueError):
        sample_times([0.0], 1.0, 0.0, 30)
    with pytest.raises(ValueError):
        sample_times([0.0], 0.0, 1.0, 0)
    with pytest.raises(ValueError):
        sample_times([np.nan], 0.0, 1.0, 30)


# ------------------------------------------------------------------------------ reduce_keys


def _reduced_error(times, values, scale, kept, stored=F32):
    """Vertex-error bound of the reduced curve at every original sample (independent eval)."""
    kt = np.asarray(times)[kept].astype(stored).astype(float)
    kv = np.asarray(values)[kept].astype(stored).astype(float)
    return np.abs(values - ref_linear(kt, kv, times)) @ scale


def test_piecewise_linear_reduces_to_its_corners():
    times = np.arange(61) / 30.0
    corners = [12, 30, 47]
    tc = times[[0, *corners, 60]]
    col0 = np.interp(times, tc, [0.0, 1.0, 0.2, 0.9, 0.0])
    col1 = np.interp(times, tc, [0.5, 0.0, 1.0, 1.0, 0.3])
    values = np.stack([col0, col1], 1)
    kept = reduce_keys(times, values, [0.2, 0.05], 1e-6)
    assert kept.tolist() == [0, *corners, 60]
    assert _reduced_error(times, values, np.array([0.2, 0.05]), kept).max() <= 1e-6


def test_one_column_corner_is_enough_to_keep_a_key():
    times = np.arange(21, dtype=float)
    values = np.stack([np.arange(21.0), np.abs(np.arange(21.0) - 8)], 1)  # corner at 8 in col 1
    assert reduce_keys(times, values, [1.0, 1.0], 0.0).tolist() == [0, 8, 20]
    # A target that moves no vertex cannot force keys.
    assert reduce_keys(times, values, [1.0, 0.0], 0.0).tolist() == [0, 20]


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 200),
    m=st.integers(1, 5),
    tol=st.floats(0.0, 0.5),
)
def test_random_curves_respect_the_bound_at_every_sample(seed, n, m, tol):
    rng = np.random.default_rng(seed)
    # float32 times, as sample_times gives: the kept keys then sit exactly at their samples.
    times = (np.sort(rng.choice(10_000, size=n, replace=False)) / 300.0).astype(F32).astype(float)
    values = np.cumsum(rng.standard_normal((n, m)) * rng.random(m) * 0.2, axis=0)
    scale = rng.random(m) * 0.1
    keep = rng.random(n) < 0.05
    kept = reduce_keys(times, values, scale, tol, keep=keep)
    assert kept[0] == 0 and kept[-1] == n - 1
    assert np.all(np.diff(kept) > 0)
    assert np.isin(np.flatnonzero(keep), kept).all()
    err = _reduced_error(times, values, scale, kept)
    dropped = np.setdiff1d(np.arange(n), kept)
    if len(dropped):
        assert err[dropped].max() <= tol + 1e-12
    # The kept keys themselves are off only by their float32 rounding.
    assert np.all(err[kept] <= 2.0**-24 * np.abs(values[kept]) @ scale + 1e-300)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 80), m=st.integers(1, 3))
def test_tolerance_zero_keeps_exactly_the_non_collinear_keys(seed, n, m):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.integers(1, 4, size=n)).astype(float)
    # Integer slopes held over random runs: exactly representable, exactly collinear runs.
    slopes = rng.integers(-3, 4, size=(n - 1, m))
    hold = rng.random(n - 1) < 0.7
    for i in range(1, n - 1):
        if hold[i]:
            slopes[i] = slopes[i - 1]
    values = np.vstack([np.zeros((1, m)), np.cumsum(slopes * np.diff(times)[:, None], axis=0)])
    kept = reduce_keys(times, values, np.ones(m), 0.0)
    corner = np.any(slopes[1:] != slopes[:-1], axis=1)
    want = np.concatenate([[0], np.flatnonzero(corner) + 1, [n - 1]])
    assert kept.tolist() == want.tolist()


def test_long_flat_curve_is_minimal():
    # 200k keys: the quadratic greedy would take minutes here (speed lives in make bench).
    n = 200_000
    times = np.arange(n) / 30.0
    values = np.zeros((n, 8))
    kept = reduce_keys(times, values, np.ones(8), 1e-6)
    assert kept.tolist() == [0, n - 1]


def test_reduce_keys_edge_cases():
    assert reduce_keys([0.0], [[1.0]], [1.0], 0.1).tolist() == [0]
    assert reduce_keys([0.0, 1.0], [[1.0], [2.0]], [1.0], 0.1).tolist() == [0, 1]
    with pytest.raises(ValueError):
        reduce_keys([0.0, 1.0, 1.0], np.zeros((3, 1)), [1.0], 0.1)
    with pytest.raises(ValueError):
        reduce_keys([0.0, 1.0, 2.0], np.zeros((3, 2)), [1.0], 0.1)
    with pytest.raises(ValueError):
        reduce_keys([0.0, 1.0, 2.0], np.zeros((3, 1)), [1.0], -1.0)


# ------------------------------------------------------------------------------ sampling


def _random_channel(rng, interp, k0, m0, *, t0=0.2):
    times = (t0 + np.cumsum(rng.uniform(0.02, 0.5, size=k0)) - 0.02).astype(F32)
    if interp == "CUBICSPLINE":
        values = rng.uniform(-1, 1, size=(k0, 3, m0))
        values[:, [0, 2]] *= 2.0
    else:
        values = rng.uniform(-1, 1, size=(k0, m0))
        if interp == "STEP" and k0 > 2:
            values[1] = values[0]  # a key that does not change anything
    return ExistingChannel(times, values.astype(F32), interp)


@pytest.mark.parametrize("interp", ["LINEAR", "STEP", "CUBICSPLINE"])
def test_sample_existing_matches_reference(interp):
    rng = np.random.default_rng(11)
    ch = _random_channel(rng, interp, 7, 3)
    t = np.concatenate([np.linspace(-0.5, 4.5, 3001), ch.times.astype(float)])
    np.testing.assert_allclose(sample_existing(ch, t), ref_sample(ch, t), atol=1e-12, rtol=0)
    # At key times the stored value comes back exactly.
    key_vals = ch.values[:, 1] if interp == "CUBICSPLINE" else ch.values
    assert np.array_equal(sample_existing(ch, ch.times), key_vals.astype(float))


def test_cubic_derivative_matches_scipy():
    rng = np.random.default_rng(12)
    ch = _random_channel(rng, "CUBICSPLINE", 6, 2)
    t = np.linspace(0.0, 3.0, 2001)
    got = sample_existing_derivative(ch, t)
    np.testing.assert_allclose(got, ref_cubic(ch.times, ch.values, t, nu=1), atol=1e-9, rtol=0)
    # Right-hand derivative at a key is its out-tangent.
    inner = ch.times[:-1].astype(float)
    assert np.allclose(sample_existing_derivative(ch, inner), ch.values[:-1, 2], atol=1e-12)


def test_linear_and_step_derivatives():
    ch = ExistingChannel(np.array([0.0, 1.0, 3.0]), np.array([[0.0], [2.0], [1.0]]), "LINEAR")
    d = sample_existing_derivative(ch, [-1.0, 0.5, 1.0, 2.0, 4.0])
    assert d[:, 0].tolist() == [0.0, 2.0, -0.5, -0.5, 0.0]
    st_ch = ExistingChannel(ch.times, ch.values, "STEP")
    assert np.array_equal(sample_existing_derivative(st_ch, [0.5, 2.0]), np.zeros((2, 1)))


def test_channel_validation():
    with pytest.raises(ValueError):
        ExistingChannel(np.array([0.0, 1.0]), np.zeros((2, 2)), "CUBICSPLINE")
    with pytest.raises(ValueError):
        ExistingChannel(np.array([0.0, 0.0]), np.zeros((2, 2)), "LINEAR")
    with pytest.raises(ValueError):
        ExistingChannel(np.array([0.0, 1.0]), np.zeros((2, 2)), "SLERP")  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ merge


def _new_curve(rng, lo, hi, k, m1, share=None):
    t = rng.uniform(lo, hi, size=k)
    if share is not None:  # some new keys exactly on existing keys
        n_share = min(2, len(share), k)
        t[:n_share] = rng.choice(share, size=n_share, replace=False)
    t = np.unique(t.astype(F32)).astype(float)
    return t, rng.uniform(0, 1, size=(len(t), m1))


def _check_merge(existing, nt, nv, m0, default, merged: MergedChannel):
    m1 = nv.shape[1]
    assert merged.times.dtype == F32 and merged.values.dtype == F32
    assert strictly_increasing_f32(merged.times)
    assert merged.values.shape[-1] == m0 + m1
    # Dense times, plus every key time of all three curves.
    lo = min(nt[0], merged.times[0]) - 0.3
    hi = max(nt[-1], merged.times[-1]) + 0.3
    t = np.concatenate([np.linspace(lo, hi, 4001), merged.times.astype(float), nt])
    # The channel's promise is for float32 times, as glTF stores them: a float64 time strictly
    # between a STEP key and the one-float32-step guard before it would see the guard's ramp.
    t = t.astype(F32).astype(float)
    got = ref_sample(merged.as_channel(), t)  # independent sampler of the merged channel
    nt32, nv32 = nt.astype(F32).astype(float), nv.astype(F32).astype(float)
    np.testing.assert_allclose(got[:, m0:], ref_linear(nt32, nv32, t), atol=1e-6, rtol=0)
    if existing is None:
        assert merged.interpolation == "LINEAR" and len(merged.original_keys) == 0
        want = np.broadcast_to(default.astype(F32), (len(t), m0))
        np.testing.assert_array_equal(got[:, :m0], want)
        assert narrow(merged) is None
        return
    np.testing.assert_allclose(got[:, :m0], ref_sample(existing, t), atol=1e-6, rtol=0)
    # The original keys' stored floats, bit for bit.
    ok = merged.original_keys
    assert np.array_equal(bits(merged.times[ok]), bits(existing.times))
    assert np.array_equal(bits(merged.values[ok, ..., :m0]), bits(existing.values))
    back = narrow(merged)
    assert back is not None and back.interpolation == existing.interpolation
    assert np.array_equal(bits(back.times), bits(existing.times))
    assert np.array_equal(bits(back.values), bits(existing.values))


@settings(max_examples=120, deadline=None)
@example(seed=365, interp="STEP", k0=8, m0=2, m1=1, k=12, before=True, after=True)
@given(
    seed=st.integers(0, 2**32 - 1),
    interp=st.sampled_from(["LINEAR", "STEP", "CUBICSPLINE"]),
    k0=st.integers(2, 8),
    m0=st.integers(1, 4),
    m1=st.integers(0, 3),
    k=st.integers(1, 12),
    before=st.booleans(),
    after=st.booleans(),
)
def test_merge_plays_both_curves(seed, interp, k0, m0, m1, k, before, after):
    rng = np.random.default_rng(seed)
    existing = _random_channel(rng, interp, k0, m0)
    lo = 0.0 if before else float(existing.times[0])
    hi = float(existing.times[-1]) + (0.7 if after else 0.0)
    nt, nv = _new_curve(rng, lo, hi, k, m1, share=existing.times.astype(float))
    default = rng.uniform(0, 1, m0)
    merged = merge_weights(existing, nt, nv, m0, default)
    assert merged.interpolation == ("CUBICSPLINE" if interp == "CUBICSPLINE" else "LINEAR")
    _check_merge(existing, nt, nv, m0, default, merged)


def test_merge_without_existing_channel_holds_defaults():
    rng = np.random.default_rng(5)
    nt, nv = _new_curve(rng, 0.0, 2.0, 9, 3)
    default = np.array([0.25, 1.0])
    merged = merge_weights(None, nt, nv, 2, default)
    assert np.array_equal(merged.values[:, :2], np.tile(default.astype(F32), (len(nt), 1)))
    _check_merge(None, nt, nv, 2, default, merged)


def test_step_becomes_linear_with_one_ulp_guards():
    times = np.array([0.0, 1.0, 2.0, 3.0], dtype=F32)
    values = np.array([[0.0], [1.0], [1.0], [0.5]], dtype=F32)  # key 2 changes nothing
    ch = ExistingChannel(times, values, "STEP")
    merged = merge_weights(ch, [0.5, 2.5], [[0.0], [1.0]], 1, [0.0])
    guards = [np.nextafter(F32(1.0), F32(-1)), np.nextafter(F32(3.0), F32(-1))]
    want_times = np.sort(np.concatenate([times, [0.5, 2.5], guards]).astype(F32))
    assert np.array_equal(bits(merged.times), bits(want_times))
    # The merged LINEAR channel holds the old value up to the float32 before each step.
    played = ref_linear(
        merged.times, merged.values[:, :1], np.array([0.999, float(guards[0]), 1.0, 2.999, 3.0])
    )
    assert played[:, 0].tolist() == [0.0, 0.0, 1.0, 1.0, 0.5]


def test_cubic_guards_keep_clamping_when_end_tangents_are_nonzero():
    times = np.array([1.0, 2.0], dtype=F32)
    values = np.zeros((2, 3, 1), dtype=F32)
    values[:, 1, 0] = [0.3, 0.8]
    values[0, 0, 0] = 5.0  # first in-tangent: inert in the original
    values[1, 2, 0] = -7.0  # last out-tangent: inert in the original
    ch = ExistingChannel(times, values, "CUBICSPLINE")
    merged = merge_weights(ch, [0.0, 3.0], [[0.0], [1.0]], 1, [0.0])
    g0, g1 = np.nextafter(F32(1.0), F32(-1)), np.nextafter(F32(2.0), F32(3))
    assert np.isin([g0, g1], merged.times).all()
    t = np.linspace(0.0, 3.0, 3001)
    got = ref_cubic(merged.times, merged.values, t)
    np.testing.assert_allclose(got[:, 0], ref_cubic(times, values, t)[:, 0], atol=1e-6, rtol=0)
    # Without the guards the inert tangents would bend the clamped ends visibly.
    no_guard = np.delete(np.arange(len(merged.times)), np.searchsorted(merged.times, [g0, g1]))
    bent = ref_cubic(merged.times[no_guard], merged.values[no_guard], t)[:, 0]
    assert np.max(np.abs(bent - ref_cubic(times, values, t)[:, 0])) > 0.1


def test_cubic_new_columns_are_straight_lines():
    ch = ExistingChannel(np.array([0.0, 1.0], F32), np.zeros((2, 3, 1), F32), "CUBICSPLINE")
    merged = merge_weights(ch, [0.0, 0.25, 1.5], [[0.0], [1.0], [0.5]], 1, [0.0])
    # Tangents of the new column: slope in (4) at 0.25, out (-0.4); inserted 1.0 gets -0.4 both.
    v = merged.values[:, :, 1]
    assert merged.times.tolist() == [0.0, 0.25, 1.0, 1.5]
    np.testing.assert_allclose(v[:, 0], [0.0, 4.0, -0.4, -0.4], rtol=1e-7)
    np.testing.assert_allclose(v[:, 2], [4.0, -0.4, -0.4, 0.0], rtol=1e-7)


def test_merge_validation():
    ch = ExistingChannel(np.array([0.0, 1.0]), np.zeros((2, 2)), "LINEAR")
    with pytest.raises(ValueError):
        merge_weights(ch, [0.0, 1.0], np.zeros((2, 1)), 3, np.zeros(3))  # width mismatch
    with pytest.raises(ValueError):
        merge_weights(ch, [1.0, 0.0], np.zeros((2, 1)), 2, np.zeros(2))  # unsorted
    with pytest.raises(ValueError):
        merge_weights(ch, [0.0, 1.0], np.zeros((2, 1)), 2, np.zeros(1))  # default width

"""Falloff (coverage) and the bounded normalization: exactness, smoothness, the bound."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.errors import InputError
from psdbake.psd import Control, PoseSpace, build, solve, wpsd
from psdbake.psd.falloff import Falloff, coverage, own_radii, parse_falloff
from psdbake.psd.solve import BOUND_FACTOR, postprocess, soft_max_one

KERNELS = ["gaussian", "wendland", "inverse_multiquadric"]


def _space(controls: int = 3) -> PoseSpace:
    return PoseSpace([Control(f"j{c}") for c in range(controls)])


def _rotations(n: int, controls: int, seed: int, scale: float = 0.8) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [
        Rotation.from_rotvec(rng.normal(scale=scale, size=(n, 3))).as_quat()
        for _ in range(controls)
    ]


def _features(n: int, controls: int, seed: int, scale: float = 0.8) -> np.ndarray:
    return _space(controls).features(_rotations(n, controls, seed, scale))


def _skin(v: int, controls: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = np.round(rng.dirichlet(np.ones(controls) * 0.5, size=v) * 8) / 8
    return w / np.maximum(w.sum(1, keepdims=True), 1e-12)


def test_parse_falloff() -> None:
    assert not parse_falloff("none").active
    assert parse_falloff("auto").ratio == 1.0
    assert parse_falloff(0.25).width == 0.25
    for bad in ("wide", -1.0, 0.0, float("inf")):
        with pytest.raises(InputError):
            parse_falloff(bad)


def test_own_radii_second_nearest_ignores_indistinguishable() -> None:
    d = np.array([[0.0, 1.0, 3.0, 0.0], [1.0, 0.0, 2.0, 1.0], [3.0, 2.0, 0.0, 3.0], [0, 1, 3, 0]])
    # example 0 and 3 coincide (distance 0: not neighbours); 0's others are at 1 and 3
    np.testing.assert_array_equal(own_radii(d), [3.0, 1.0, 3.0, 3.0])


def test_coverage_one_on_plateau_zero_beyond_and_c1() -> None:
    h, w = np.array([1.0, 2.0]), np.array([1.0, 0.5])
    r = np.stack([np.linspace(0, 4, 4001), np.full(4001, 10.0)], axis=1)
    f = coverage(r, h, w)
    assert np.all(f[r[:, 0] <= 1.0] == 1.0)
    assert np.all(f[r[:, 0] >= 2.0] == 0.0)
    slope = np.diff(f) / np.diff(r[:, 0])
    # C1: the slope changes by O(step) between neighbouring steps (no kink anywhere)
    assert np.max(np.abs(np.diff(slope))) < 0.01
    assert abs(slope.min() + 1.5) < 1e-2  # smoothstep's steepest slope is 1.5 / w


@pytest.mark.parametrize("kernel", KERNELS)
def test_psd_falloff_exact_at_examples_and_zero_far(kernel: str) -> None:
    fx = _features(8, 3, 1, scale=0.25)
    names = [f"e{k}" for k in range(8)]
    s = solve(build(fx, names, space=_space(), kernel=kernel, falloff="auto"))
    c = s.evaluate(fx)
    np.testing.assert_allclose(c[:, 1:], np.eye(8), atol=1e-6)
    far = _features(20, 3, 2, scale=3.0)
    r = _space().distance_matrix(far, s.features)
    assert s.falloff is not None
    gone = np.all(r[:, 1:] >= s.falloff.radii[1:] + s.falloff.widths[1:], axis=1)
    assert gone.any()
    np.testing.assert_array_equal(s.evaluate(far[gone]), 0.0)


def test_driver_evaluator_applies_the_same_falloff() -> None:
    fx = _features(6, 3, 3)
    s = solve(build(fx, [f"e{k}" for k in range(6)], space=_space(), falloff="auto"))
    block = s.describe()
    block["target_weights"] = np.eye(7)[:, 1:].tolist()
    for c in block["controls"]:
        c["twist_axis"] = None
    ev = DriverEvaluator.from_block(block)
    x = _rotations(40, 3, 4, scale=1.5)
    np.testing.assert_allclose(ev.cardinal(x), s.evaluate(_space().features(x)), atol=1e-12)
    assert Falloff.from_block(block["falloff"]) is not None


@pytest.mark.parametrize("kernel", KERNELS)
def test_wpsd_falloff_exact_at_examples(kernel: str) -> None:
    fx = _features(7, 3, 5)
    skin = _skin(200, 3, 6)
    names = [f"e{k}" for k in range(7)]
    sol = wpsd.solve(wpsd.build(fx, names, skin, space=_space(), kernel=kernel, falloff="auto"))
    ref = wpsd.solve(wpsd.build(fx, names, skin, space=_space(), kernel=kernel))
    d = np.random.default_rng(7).normal(size=(8, 200, 3))
    d[0] = 0.0
    np.testing.assert_allclose(
        sol.evaluate_deltas(fx, d), ref.evaluate_deltas(fx, d), rtol=0, atol=1e-9
    )


def test_wpsd_falloff_per_row_metric() -> None:
    """A vertex bound only to j0 keeps its corrective when only j1 moves far away."""
    rots = _rotations(6, 2, 8, scale=0.5)
    space = _space(2)
    fx = space.features(rots)
    skin = np.array([[1.0, 0.0], [0.5, 0.5]])
    sol = wpsd.solve(wpsd.build(fx, list("abcdef"), skin, space=space, falloff="auto"))
    q = [rots[0][:1], Rotation.from_rotvec([[0.0, 2.8, 0.0]]).as_quat()]  # j1 far out
    w = sol.evaluate_vertex_weights(space.features(q), [0, 1])[0]
    np.testing.assert_allclose(w[0, 1], 1.0, atol=1e-9)  # j0-only vertex: example a exactly
    assert w[1].sum() < 0.5  # the shared vertex fades


def test_soft_max_one_is_c1_and_bounds_the_ratio() -> None:
    s = np.linspace(0.0, 3.0, 300001)
    m = soft_max_one(s)
    assert np.all(m[s <= 1.0] == 1.0)
    assert np.max(s / m) <= BOUND_FACTOR + 1e-12
    assert BOUND_FACTOR <= 1.05
    slope = np.diff(m) / np.diff(s)
    assert np.max(np.abs(np.diff(slope))) < 1e-3


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(3, 14),
    controls=st.integers(1, 3),
    kernel=st.sampled_from(KERNELS),
    spread=st.floats(0.2, 1.5),
    sigma_scale=st.floats(0.3, 3.0),
)
def test_bounded_normalization_bounds_every_vertex_at_far_poses(
    seed: int, n: int, controls: int, kernel: str, spread: float, sigma_scale: float
) -> None:
    """|delta_i(x)| <= BOUND_FACTOR max_k |d_ik| at any pose, for PSD and WPSD, whatever
    the kernel, sigma or conditioning (random rigs; far poses up to 3x the spread)."""
    space = _space(controls)
    fx = _features(n, controls, seed, spread)
    names = [f"e{k}" for k in range(n)]
    rng = np.random.default_rng(seed + 1)
    v = 60
    d = rng.normal(size=(n + 1, v, 3)) * rng.uniform(0.0, 2.0, size=(1, v, 1))
    d[0] = 0.0
    bound = BOUND_FACTOR * np.linalg.norm(d, axis=2).max(axis=0) + 1e-12
    x = np.concatenate([_features(30, controls, seed + 2, 3.0 * spread), fx])
    try:
        psd = solve(build(fx, names, space=space, kernel=kernel, normalize="bounded"))
        psd = solve(
            build(fx, names, space=space, kernel=kernel, normalize="bounded",
                  sigma=psd.sigma * sigma_scale, falloff="auto")
        )  # fmt: skip
        w = wpsd.solve(
            wpsd.build(fx, names, _skin(v, controls, seed), space=space, kernel=kernel,
                       normalize="bounded", falloff="auto")
        )  # fmt: skip
    except Exception as exc:  # noqa: BLE001 - duplicates / singular systems are not the point
        if type(exc).__name__ in ("SolveError", "InputError"):
            return
        raise
    assert np.all(np.abs(psd.evaluate(x)).sum(axis=1) <= BOUND_FACTOR + 1e-9)
    for solver in (psd, w):
        moved = np.linalg.norm(solver.evaluate_deltas(x, d), axis=2)
        assert np.all(moved <= bound[None])


def test_postprocess_bounded_leaves_partitions_of_unity() -> None:
    c = np.array([[0.2, 0.3, 0.5], [1.0, 0.0, 0.0], [2.0, -1.0, 0.5]])
    out = postprocess(c, False, "bounded")
    np.testing.assert_array_equal(out[:2], c[:2])
    assert np.abs(out[2]).sum() <= BOUND_FACTOR


def test_spec_falloff_field() -> None:
    from pydantic import ValidationError

    from psdbake.bake.spec.model import SolverSpec

    assert SolverSpec().falloff == "auto"
    assert SolverSpec(falloff="none").falloff == "none"
    assert SolverSpec(falloff=0.3).falloff == 0.3
    for bad in ("wide", -1.0, 0):
        with pytest.raises(ValidationError):
            SolverSpec(falloff=bad)


# ---------------------------------------------------------------------- the rest share
def _share(r0: np.ndarray, near: np.ndarray) -> np.ndarray:
    """rest_share_fade of a two-column problem: rest at r0, one sculpted example at near."""
    from psdbake.psd.falloff import DEFAULT_REST_SHARE, rest_share_fade

    r = np.stack([r0, near], axis=-1)
    rest = np.zeros_like(r, dtype=bool)
    rest[..., 0] = True
    return rest_share_fade(r, rest, *DEFAULT_REST_SHARE)


def test_rest_share_is_one_at_examples_zero_near_rest_and_c1() -> None:
    from psdbake.psd.falloff import REST_SHARE

    # on the segment rest -> example (length 1): rho is the fraction of the way
    s = np.linspace(0.0, 1.0, 200_001)
    f = _share(s, 1.0 - s)
    assert f[-1] == 1.0 and f[0] == 0.0
    assert np.all(f[s >= REST_SHARE[1]] == 1.0) and np.all(f[s <= REST_SHARE[0]] == 0.0)
    slope = np.diff(f) / np.diff(s)
    assert np.max(np.abs(np.diff(slope))) < 1e-2  # no jump in the slope (C1)
    assert np.all(np.diff(f) >= 0.0)  # monotone along the way out of rest
    # nothing sees either (a WPSD row at rest that tells nothing apart): no fade
    assert _share(np.array([0.0]), np.array([0.0]))[0] == 1.0


def test_rest_share_smooth_minimum_of_many_examples_stays_near_the_nearest() -> None:
    from psdbake.psd.falloff import DEFAULT_REST_SHARE, rest_share_fade

    # 21 examples equally near (the Fox gait count): the smooth min is within 0.91 of it
    r = np.concatenate([[1.0], np.full(21, 1.0)])[None]
    rest = np.zeros_like(r, dtype=bool)
    rest[0, 0] = True
    f = rest_share_fade(r, rest, *DEFAULT_REST_SHARE)
    rho = 1.0 / (1.0 + 21 ** (-1 / DEFAULT_REST_SHARE[2]))
    t = (rho - DEFAULT_REST_SHARE[0]) / (DEFAULT_REST_SHARE[1] - DEFAULT_REST_SHARE[0])
    assert f[0] == pytest.approx(min(1.0, t * t * (3 - 2 * t)), rel=1e-12)


def test_psd_corrective_fades_where_the_pose_is_nearer_rest_than_any_example() -> None:
    """A pose off every example's direction, nearer rest: PSD's weights are exactly zero
    there (the Fox Survey failure), while a pose on the way to an example keeps them."""
    space = _space(2)
    quats = [np.array([[0.0, 0.0, np.sin(0.6), np.cos(0.6)]]), np.array([[0.0, 0.0, 0.0, 1.0]])]
    solver = solve(build(space.features(quats), ["ex"], space=space, falloff="auto"))
    off = [np.array([[0.0, 0.0, 0.0, 1.0]]), np.array([[np.sin(0.25), 0.0, 0.0, np.cos(0.25)]])]
    on = [np.array([[0.0, 0.0, np.sin(0.5), np.cos(0.5)]]), np.array([[0.0, 0.0, 0.0, 1.0]])]
    assert np.all(solver.evaluate(space.features(off)) == 0.0)
    nofade = solve(build(space.features(quats), ["ex"], space=space, falloff="none"))
    np.testing.assert_array_equal(
        solver.evaluate(space.features(on)), nofade.evaluate(space.features(on))
    )


def test_falloff_blocks_round_trip_and_old_blocks_have_no_rest_share() -> None:
    h, w = np.array([-np.inf, 1.0]), np.array([1.0, 1.0])
    fade = Falloff(h, w)
    again = Falloff.from_block(fade.describe())
    assert again is not None and again.rest_share == fade.rest_share
    r = np.array([[0.3, 0.9]])  # nearer rest than the example: the rest share is 0
    assert fade(r)[0] == 0.0 and again(r)[0] == 0.0
    old = {k: v for k, v in fade.describe().items() if not k.startswith("rest_")}
    before = Falloff.from_block(old)  # a file baked before the rest share existed
    assert before is not None and before.rest_share is None
    assert before(r)[0] == coverage(r, h, w, None)[0] == 1.0

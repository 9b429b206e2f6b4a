"""PSD cardinal solver: exact interpolation, scipy equivalence, errors, options."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import RBFInterpolator
from scipy.spatial.transform import Rotation

from psdbake.errors import InputError, SolveError
from psdbake.psd import Control, PoseSpace, build, solve
from psdbake.psd.kernels import KERNELS, auto_sigma, scipy_epsilon
from psdbake.psd.solve import IllConditionedWarning


def _names(n: int) -> list[str]:
    return [f"pose{i}" for i in range(n)]


def _rig_space() -> PoseSpace:
    return PoseSpace(
        [
            Control("shoulder"),
            Control("elbow", parameterization="swing_twist", twist_axis="y"),
            Control("carry", kind="scalar", scale=2.0),
        ]
    )


def _rig_poses(n: int, seed: int) -> tuple[PoseSpace, np.ndarray]:
    space = _rig_space()
    rng = np.random.default_rng(seed)
    sh = Rotation.from_rotvec(rng.normal(scale=0.8, size=(n, 3))).as_quat()
    el = Rotation.from_rotvec(rng.normal(scale=0.8, size=(n, 3))).as_quat()
    return space, space.features([sh, el, rng.random(n)])


@pytest.mark.parametrize("kernel", sorted(KERNELS))
def test_exact_interpolation_every_kernel(kernel: str) -> None:
    # a degree-2 tail in 7 feature dims has 36 terms: quintic needs more examples
    n = 44 if KERNELS[kernel].min_degree >= 2 else 9
    space, f = _rig_poses(n, seed=1)
    solver = solve(build(f, _names(n), space=space, kernel=kernel))
    assert solver.rest_index == 0 and solver.names[0] == "rest"
    c = solver.evaluate(solver.features)
    np.testing.assert_allclose(c, np.eye(n + 1), atol=1e-9)


@pytest.mark.parametrize(
    "kernel", sorted(k for k, info in KERNELS.items() if info.scipy_name is not None)
)
@pytest.mark.parametrize("ridge", [0.0, 1e-3])
def test_matches_scipy_rbfinterpolator(kernel: str, ridge: float) -> None:
    rng = np.random.default_rng(7)
    x = rng.normal(size=(14, 3))
    d = rng.normal(size=(14, 6))  # 2 vertices x 3
    sigma = 1.7
    solver = solve(
        build(x, _names(14), kernel=kernel, sigma=sigma, ridge=ridge, include_rest=False)
    )
    q = rng.normal(size=(25, 3))
    ours = solver.evaluate(q) @ d
    ref = RBFInterpolator(
        x,
        d,
        kernel=KERNELS[kernel].scipy_name,
        smoothing=ridge,
        epsilon=scipy_epsilon(kernel, sigma),
        degree=solver.degree,
    )(q)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-8 * np.abs(ref).max())


def test_evaluate_deltas_is_weights_times_correctives() -> None:
    space, f = _rig_poses(5, seed=2)
    solver = solve(build(f, _names(5), space=space))
    rng = np.random.default_rng(0)
    corr = rng.normal(size=(6, 11, 3))
    corr[solver.rest_index] = 0.0
    q = f[:3] * 0.9
    expect = np.einsum("pn,nvj->pvj", solver.evaluate(q), corr)
    np.testing.assert_allclose(solver.evaluate_deltas(q, corr), expect, atol=1e-12)
    at_examples = solver.evaluate_deltas(solver.features, corr)
    np.testing.assert_allclose(at_examples, corr, atol=1e-9)


@pytest.mark.parametrize(("kernel", "scale"), [("gaussian", 0.5), ("wendland", 1.0)])
def test_auto_sigma_is_the_kernels_multiple_of_the_mean_distance_with_rest(
    kernel: str, scale: float
) -> None:
    """sigma auto = KERNELS[kernel].auto_scale x the mean pairwise distance, rest included."""
    space, f = _rig_poses(6, seed=3)
    system = build(f, _names(6), space=space, kernel=kernel)
    allf = np.concatenate([space.rest_features()[None], f])
    mean = auto_sigma(space.distance_matrix(allf, allf))
    assert system.sigma == pytest.approx(scale * mean, rel=1e-12)


def test_duplicate_poses_name_both_examples() -> None:
    space, f = _rig_poses(4, seed=4)
    f = np.concatenate([f, f[1:2] + 1e-13])
    names = ["arm_up", "arm_fwd", "arm_back", "bend", "arm_fwd2"]
    with pytest.raises(SolveError, match="'arm_fwd' and 'arm_fwd2' have the same pose"):
        build(f, names, space=space)
    f[-1] = space.rest_features()
    with pytest.raises(SolveError, match="'rest' and 'arm_fwd2'"):
        build(f, names, space=space)


def test_ill_conditioning_is_reported() -> None:
    x = np.array([[0.0], [1.0], [1.0 + 1e-4]])
    with pytest.raises(SolveError, match="condition number"):
        solve(build(x, ["a", "b", "c"], kernel="gaussian", sigma=50.0, include_rest=False))
    # ridge 1e-10: condition number 3.0e10, between the warning (1e10) and the error (1e13)
    system = build(
        x, ["a", "b", "c"], kernel="gaussian", sigma=50.0, ridge=1e-10, include_rest=False
    )
    with pytest.warns(IllConditionedWarning, match=r"condition number 3e\+10") as caught:
        solver = solve(system)
    assert len(caught) == 1
    assert 1e10 < solver.condition < 1e13
    # ridge 1e-4: condition number 3.0e4, no warning at all
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solver = solve(
            build(x, ["a", "b", "c"], kernel="gaussian", sigma=50.0, ridge=1e-4, include_rest=False)
        )
    assert solver.condition == pytest.approx(3.0e4, rel=1e-3)


def test_bad_options() -> None:
    x = np.eye(3)
    with pytest.raises(InputError, match="normalize"):
        build(x, _names(3), normalize="sometimes")
    with pytest.raises(InputError, match="ridge"):
        build(x, _names(3), ridge=-1)
    with pytest.raises(InputError, match="degree >= 1"):
        build(x, _names(3), kernel="thin_plate", degree=0)
    with pytest.raises(InputError, match="3 example poses but 2"):
        build(x, _names(2))
    with pytest.raises(InputError, match="more than once"):
        build(x, ["a", "b", "a"])
    with pytest.raises(SolveError, match="terms"):
        build(np.eye(2), _names(2), kernel="quintic", include_rest=False)


def test_clamp_and_normalize() -> None:
    x = np.array([[0.0], [1.0], [2.0]])
    GAUSS = dict(include_rest=False, kernel="gaussian", sigma=0.8)  # overshoots both ways
    q = np.linspace(-3, 5, 81)[:, None]
    raw = solve(build(x, _names(3), **GAUSS)).evaluate(q)
    assert raw.min() < 0 and raw.sum(1).max() > 1  # the data must exercise both options
    clamped = solve(build(x, _names(3), **GAUSS, clamp=True)).evaluate(q)
    np.testing.assert_allclose(clamped, np.clip(raw, 0, 1))
    always = solve(build(x, _names(3), **GAUSS, normalize="always")).evaluate(q)
    np.testing.assert_allclose(always.sum(1), 1.0)
    above = solve(build(x, _names(3), **GAUSS, normalize="above_one")).evaluate(q)
    total = raw.sum(1)
    np.testing.assert_allclose(above[total <= 1], raw[total <= 1])
    np.testing.assert_allclose(above.sum(1)[total > 1], 1.0)
    for solver_opts in [dict(clamp=True), dict(normalize="always"), dict(normalize="above_one")]:
        s = solve(build(x, _names(3), **GAUSS, **solver_opts))
        np.testing.assert_allclose(s.evaluate(x), np.eye(3), atol=1e-12)


def test_polynomial_tail_gives_partition_of_unity() -> None:
    space, f = _rig_poses(8, seed=5)
    solver = solve(build(f, _names(8), space=space, kernel="linear"))
    q = f * 0.7 + 0.01
    np.testing.assert_allclose(solver.evaluate(q).sum(1), 1.0, atol=1e-10)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.integers(2, 12),
    st.sampled_from(["gaussian", "inverse_multiquadric", "linear", "thin_plate"]),
)
def test_cardinal_property_random_poses(seed: int, n: int, kernel: str) -> None:
    space, f = _rig_poses(n, seed)
    try:
        solver = solve(build(f, _names(n), space=space, kernel=kernel))
    except SolveError:
        return  # random poses may collide or be too ill-conditioned: reported, fine
    c = solver.evaluate(solver.features)
    tol = max(1e-9, solver.condition * 1e-14)
    np.testing.assert_allclose(c, np.eye(n + 1), atol=tol)

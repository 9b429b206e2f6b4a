"""The WPSD factorization for the GPU (psd/wpsd/live.py) equals psdbake's exact WPSD.

delta_i(x) = sum_k c_{u(i),k}(x) d_ik with c (U, N) from the per-control distances, for
every normalize mode, clamp, every kernel WPSD takes, with and without the falloff, with
the posed bound on top; against :meth:`WPSDSolver.evaluate_deltas` (the bake's exact
field) at random poses. Tolerance: 1e-12 of the largest corrective times the largest
intermediate term sum_j |phi_j| |A_jk| + |b_k| (the float64 rounding of phi A, which an
ill-conditioned row inflates: 2.9e5 on a row of condition 5e6; 1 on a well-conditioned
system).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.errors import SolveError
from psdbake.psd import Control, PoseSpace, wpsd
from psdbake.psd.bound import apply_bound
from psdbake.psd.kernels import kernel_info
from psdbake.psd.wpsd.live import apply_rows, bounded, live_tables, row_weights

KERNELS = ("gaussian", "inverse_multiquadric", "wendland", "linear", "multiquadric")
MODES = ("none", "always", "above_one", "bounded")
#: |factored - exact| / (max |d| * term scale) (float64 reassociation only)
TOLERANCE = 1e-12


def _space() -> PoseSpace:
    return PoseSpace(
        [
            Control("shoulder"),
            Control("elbow", parameterization="swing_twist", twist_axis="y"),
            Control("wrist", parameterization="twist", twist_axis="y"),
        ]
    )


def _rotations(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    qs = [Rotation.from_rotvec(rng.normal(scale=scale, size=(n, 3))).as_quat() for _ in range(3)]
    return _space().features(qs)


def _case(seed: int, n: int, kernel: str, mode: str, falloff: str, clamp: bool):
    rng = np.random.default_rng(seed)
    v = 300
    w = np.round(rng.dirichlet(np.ones(3) * 0.5, size=v) * 8) / 8  # painted: few rows
    w[: v // 10] = 0.0  # some vertices see no control at all
    w[v // 10 : v // 5, 1:] = 0.0  # some see the shoulder only
    system = wpsd.build(
        _rotations(rng, n, 0.8),
        [f"e{k}" for k in range(n)],
        w,
        space=_space(),
        kernel=kernel,
        normalize=mode,
        falloff=falloff,
        clamp=clamp,
        sigma_scale=0.6,  # conditioned systems: the default 1.5 gives 1e9-1e12 here
    )
    try:
        solver = wpsd.solve(system, warn=False)
    except SolveError:  # random near-duplicate examples for some row
        assume(False)
        raise
    d = rng.normal(size=(n + 1, v, 3))
    d[0] = 0.0  # rest
    x = np.concatenate([_rotations(rng, 6, 0.8), _rotations(rng, 3, 2.5), solver.features[:2]])
    return solver, d, x


def _term_scale(solver: wpsd.WPSDSolver, x: np.ndarray) -> float:
    """max over poses, rows, examples of sum_j |phi_j| |A_jk| + |b_k| (at least 1), over
    over |sum_k c_k| with normalize: always (its divisor amplifies the rounding; poses where
    that sum is near 0 are left out)."""
    t = live_tables(solver)
    dq = solver.space.control_sq_distances(x, solver.features)
    r = np.sqrt(np.maximum(np.einsum("pnc,uc->pun", dq, t.rows), 0.0))
    phi = np.abs(kernel_info(t.kernel).function(r / t.sigma[None, :, None]))
    terms = np.einsum("pun,unk->puk", phi, np.abs(t.a)) + np.abs(t.b)[None]
    total = np.abs((np.einsum("pun,unk->puk", phi, t.a) + t.b[None]).sum(axis=-1))
    if t.normalize == "always":
        # a sum near 0 is an ill-posed normalization (weights of 1e5 at such poses; the
        # exact field is itself rounding noise there): not a case of the factorization
        assume(total.min() >= 0.05)
        return max(1.0, float((terms.max(axis=-1) / np.minimum(total, 1.0)).max()))
    return max(1.0, float(terms.max()))


def _factored(solver: wpsd.WPSDSolver, d: np.ndarray, x: np.ndarray) -> np.ndarray:
    tables = live_tables(solver)
    dq = solver.space.control_sq_distances(x, solver.features)  # (P, N, C): per frame
    c = row_weights(tables, dq)
    assert c.shape == (x.shape[0], solver.rows.shape[0], solver.n_examples)
    return apply_rows(c, tables.row_index, d)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.integers(2, 9),
    st.sampled_from(KERNELS),
    st.sampled_from(MODES),
    st.sampled_from(("none", "auto", "0.7")),
    st.booleans(),
)
@example(seed=0, n=5, kernel="gaussian", mode="above_one", falloff="auto", clamp=False)
def test_factored_equals_exact(
    seed: int, n: int, kernel: str, mode: str, falloff: str, clamp: bool
) -> None:
    solver, d, x = _case(
        seed, n, kernel, mode, float(falloff) if falloff[0] == "0" else falloff, clamp
    )
    exact = solver.evaluate_deltas(x, d)
    got = _factored(solver, d, x)
    err = np.abs(got - exact).max() / (np.abs(d).max() * _term_scale(solver, x))
    assert err <= TOLERANCE, err
    assert np.abs(exact).max() > 1e-3  # the poses do move vertices


def test_uncached_tables_equal_cached() -> None:
    solver, d, x = _case(3, 6, "gaussian", "bounded", "auto", False)
    uncached = wpsd.solve(solver.system, cache_bytes=0, warn=False)
    assert not uncached.cached
    np.testing.assert_array_equal(live_tables(uncached).a, live_tables(solver).a)


def test_chunk_systems_equal_one_system() -> None:
    """The bake builds one system per vertex chunk (bake/encode/wpsd.py); one system over
    every vertex gives the same rows: the tables may be written once for the mesh."""
    solver, d, x = _case(1, 7, "gaussian", "above_one", "auto", False)
    whole = _factored(solver, d, x)
    weights = solver.rows[solver.row_index]
    for verts in (np.arange(0, 90), np.arange(90, 300)):
        part = wpsd.solve(
            wpsd.build(
                solver.features[1:],
                list(solver.names[1:]),
                weights[verts],
                space=_space(),
                kernel=solver.kernel,
                falloff="auto",
                sigma_scale=0.6,
            ),
            warn=False,
        )
        exact = part.evaluate_deltas(x, d[:, verts])
        scale = np.abs(d).max() * _term_scale(solver, x)
        assert np.abs(whole[:, verts] - exact).max() / scale <= TOLERANCE


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bound_per_vertex_equals_apply_bound(seed: int) -> None:
    """The bound as the vertex stage applies it (every vertex, its own L_i) equals the
    bake's (psd/bound.apply_bound, which touches only the entries over their limit)."""
    rng = np.random.default_rng(seed)
    solver, d, x = _case(seed, 6, "gaussian", "none", "none", False)
    deltas = _factored(solver, d, x)
    p, v = deltas.shape[:2]
    linear = np.eye(3) + 0.4 * rng.normal(size=(p, v, 3, 3))
    limit = 0.6 * np.linalg.norm(d, axis=-1).max(axis=0)  # tight: many entries shortened
    moved = np.linalg.norm(np.einsum("pvab,pvb->pva", linear, deltas), axis=-1)
    want = deltas.copy()
    assert apply_bound(want, moved, limit) > 0
    got = bounded(deltas, linear, limit)
    assert np.abs(got - want).max() <= TOLERANCE * np.abs(d).max() * _term_scale(solver, x)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_row_limit_scale_equals_the_solver_between_share(seed: int) -> None:
    """Issue 26: the per-row limit multiple the runtime evaluates, 1 + (F - 1) n_u from the
    tables, is the bake's (WPSDSolver.between, per vertex) at every pose; with it the
    bound per vertex equals apply_bound with between_limit. Kernels outside
    BETWEEN_KERNELS and systems without a falloff have none (the plain b_i)."""
    from psdbake.psd.bound import BETWEEN_FACTOR, BETWEEN_SHARE, between_limit
    from psdbake.psd.wpsd.live import row_limit_scale, vertex_limits

    rng = np.random.default_rng(seed)
    solver, d, x = _case(seed, 6, "gaussian", "none", "auto", False)
    x = np.concatenate([x, solver.features[1:] + 0.05 * rng.normal(size=solver.features[1:].shape)])
    tables = live_tables(solver)
    assert tables.between == (BETWEEN_FACTOR, BETWEEN_SHARE)
    dq = solver.space.control_sq_distances(x, solver.features)
    scale = row_limit_scale(tables, dq)
    share = solver.between(x)
    assert scale is not None and share is not None
    want = 1.0 + (BETWEEN_FACTOR - 1.0) * share
    np.testing.assert_allclose(scale[:, tables.row_index], want, rtol=0, atol=1e-14)
    assert np.any((want > 1.0) & (want < BETWEEN_FACTOR)) and np.any(want == BETWEEN_FACTOR)
    deltas = _factored(solver, d, x)
    p, v = deltas.shape[:2]
    linear = np.eye(3) + 0.4 * rng.normal(size=(p, v, 3, 3))
    limit = 0.6 * np.linalg.norm(d, axis=-1).max(axis=0)
    moved = np.linalg.norm(np.einsum("pvab,pvb->pva", linear, deltas), axis=-1)
    ref = deltas.copy()
    apply_bound(ref, moved, between_limit(limit, share))
    got = bounded(deltas, linear, vertex_limits(tables, dq, limit))
    assert np.abs(got - ref).max() <= TOLERANCE * np.abs(d).max() * _term_scale(solver, x)
    plain = bounded(deltas, linear, limit)
    assert np.abs(plain - ref).max() > 1e-3 * np.abs(d).max()  # the between limit matters
    for kernel, falloff in (("wendland", "auto"), ("gaussian", "none")):
        other, _, _ = _case(seed, 6, kernel, "none", falloff, False)
        t = live_tables(other)
        assert t.between is None and other.between(x) is None
        assert row_limit_scale(t, other.space.control_sq_distances(x, other.features)) is None

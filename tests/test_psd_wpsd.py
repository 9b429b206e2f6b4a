"""WPSD: exact interpolation, reduction to PSD, sharing vs naive per-vertex solves."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.errors import InputError
from psdbake.psd import Control, PoseSpace, build, solve, wpsd
from psdbake.psd.kernels import evaluate_kernel, kernel_info


def _space() -> PoseSpace:
    return PoseSpace(
        [
            Control("shoulder"),
            Control("elbow", parameterization="swing_twist", twist_axis="y"),
            Control("wrist", parameterization="twist", twist_axis="y"),
        ]
    )


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    qs = [Rotation.from_rotvec(rng.normal(scale=1.0, size=(n, 3))).as_quat() for _ in range(3)]
    return _space().features(qs)


def _weights(v: int, seed: int, full_support: bool = True) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = np.round(rng.dirichlet(np.ones(3), size=v) * 8) / 8
    if full_support:
        w = np.clip(w, 0.125, None)
    return w / w.sum(1, keepdims=True)


def _naive(solver: wpsd.WPSDSolver, x: np.ndarray, normalize: bool = True) -> np.ndarray:
    """Lewis-style per-vertex solve (the reference): (P, V, N)."""
    space, f = solver.space, solver.features
    d2 = space.control_sq_distances(f, f)
    dq = space.control_sq_distances(x, f)
    weights = solver.rows[solver.row_index]
    iu = np.triu_indices(f.shape[0], k=1)
    out = []
    for w in weights:
        sigma = wpsd.AUTO_SIGMA_SCALE * np.sqrt(d2 @ w)[iu].mean()  # per-vertex automatic scale
        phi = evaluate_kernel(solver.kernel, np.sqrt(d2 @ w), sigma)
        rhs = evaluate_kernel(solver.kernel, np.sqrt(dq @ w), sigma)
        c = np.linalg.solve(phi, rhs.T).T
        out.append(c / c.sum(1, keepdims=True) if normalize else c)
    return np.stack(out, axis=1)


def test_exact_interpolation() -> None:
    f = _poses(7, seed=1)
    w = _weights(200, seed=2)
    solver = wpsd.solve(wpsd.build(f, [f"e{i}" for i in range(7)], w, space=_space()))
    assert solver.merged_rows == 0
    c = solver.evaluate_weights(solver.features)
    np.testing.assert_allclose(c, np.broadcast_to(np.eye(8)[:, None, :], c.shape), atol=1e-9)
    corr = np.random.default_rng(3).normal(size=(8, 200, 3))
    corr[0] = 0
    np.testing.assert_allclose(solver.evaluate_deltas(solver.features, corr), corr, atol=1e-9)


def test_equal_rows_reduce_to_normalized_psd() -> None:
    f = _poses(6, seed=4)
    names = [f"e{i}" for i in range(6)]
    n_controls = 3
    w = np.full((50, n_controls), 1.0 / n_controls)
    sigma_w = 0.6
    ws = wpsd.solve(wpsd.build(f, names, w, space=_space(), sigma=sigma_w, normalize="always"))
    # r_wpsd^2 = (1/C) r_psd^2, so sigma_psd = sigma_wpsd * sqrt(C)
    ps = solve(
        build(
            f,
            names,
            space=_space(),
            kernel=wpsd.DEFAULT_KERNELS["wpsd"],  # the same kernel on both sides
            sigma=sigma_w * np.sqrt(n_controls),
            normalize="always",
        )
    )
    q = _poses(9, seed=5)
    np.testing.assert_allclose(ws.evaluate_weights(q)[:, 0, :], ps.evaluate(q), atol=1e-10)
    assert ws.rows.shape[0] == 1
    # and with the automatic scales on both sides
    ws = wpsd.solve(wpsd.build(f, names, w, space=_space(), normalize="always"))
    kernel = wpsd.DEFAULT_KERNELS["wpsd"]
    # PSD's auto is the kernel's own multiple of the mean distance, WPSD's AUTO_SIGMA_SCALE
    mean = (
        solve(build(f, names, space=_space(), kernel=kernel)).sigma / kernel_info(kernel).auto_scale
    )
    ps = solve(
        build(
            f,
            names,
            space=_space(),
            kernel=kernel,
            sigma=wpsd.AUTO_SIGMA_SCALE * mean,
            normalize="always",
        )
    )
    assert ws.row_sigma[0] * np.sqrt(n_controls) == pytest.approx(ps.sigma)
    np.testing.assert_allclose(ws.evaluate_weights(q)[:, 0, :], ps.evaluate(q), atol=1e-10)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(2, 7), st.booleans())
def test_sharing_equals_naive_and_partition_of_unity(seed: int, n: int, ridge: bool) -> None:
    """Gaussian (never exactly zero), normalize always: weights sum to one at any pose."""
    f = _poses(n, seed)
    w = _weights(40, seed + 1)
    try:
        solver = wpsd.solve(
            wpsd.build(
                f,
                [f"e{i}" for i in range(n)],
                w,
                space=_space(),
                ridge=1e-3 if ridge else 0.0,
                kernel="gaussian",
                normalize="always",  # K&M: a partition of unity everywhere
            )
        )
    except Exception as exc:  # colliding random poses are reported, not silently solved
        assert "pose" in str(exc) or "condition" in str(exc)
        return
    q = _poses(4, seed + 2)
    ours = solver.evaluate_vertex_weights(q, np.arange(40))
    if not ridge:
        np.testing.assert_allclose(ours, _naive(solver, q), atol=1e-8)
    np.testing.assert_allclose(ours.sum(-1), 1.0, atol=1e-12)


def test_chunked_uncached_matches_cached() -> None:
    f = _poses(6, seed=6)
    w = _weights(500, seed=7, full_support=False)
    w[:20] = [1, 0, 0]
    w[20:25] = 0
    # wendland: the Gaussian at the library's fixed 1.5 x row mean is ill-conditioned here
    # (a warning); the bake's sigma: auto would take a narrower width
    system = wpsd.build(f, [f"e{i}" for i in range(6)], w, space=_space(), kernel="wendland")
    a = wpsd.solve(system)
    b = wpsd.solve(system, chunk_bytes=4000, cache_bytes=0)
    assert a.cached and not b.cached
    corr = np.random.default_rng(8).normal(size=(7, 500, 3))
    q = _poses(5, seed=9)
    np.testing.assert_allclose(a.evaluate_deltas(q, corr), b.evaluate_deltas(q, corr), atol=1e-12)
    np.testing.assert_allclose(
        a.evaluate_weights(q, rows=[3, 1]), b.evaluate_weights(q, rows=[3, 1]), atol=1e-12
    )


def test_indistinguishable_examples_merge_onto_rest() -> None:
    space = PoseSpace([Control("a", kind="scalar"), Control("b", kind="scalar")])
    f = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # 'only_b' equals rest in a's metric
    w = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 0.0]])
    solver = wpsd.solve(wpsd.build(f, ["only_a", "only_b", "both"], w, space=space))
    assert solver.merged_rows == 2
    c = solver.evaluate_vertex_weights(solver.features, [0, 1, 2])
    # vertex 0 sees only control a: rest and only_b coincide, rest takes their weight
    np.testing.assert_allclose(c[2, 0], [1, 0, 0, 0], atol=1e-12)  # at 'only_b'
    np.testing.assert_allclose(c[3, 0], [0, 0.5, 0, 0.5], atol=1e-12)  # 'both' ~ 'only_a'
    np.testing.assert_allclose(c[:, 1], np.eye(4), atol=1e-12)  # vertex 1 sees everything
    np.testing.assert_allclose(c[:, 2], np.tile([1.0, 0, 0, 0], (4, 1)))  # not driven


def test_unique_rows_matches_numpy() -> None:
    w = _weights(3000, seed=10, full_support=False)
    rows, inv = wpsd.unique_rows(w)
    ref, ref_inv = np.unique(np.round(w, 9), axis=0, return_inverse=True)
    assert rows.shape == ref.shape
    np.testing.assert_allclose(rows[inv], w, atol=1e-9)
    assert len(set(zip(inv.tolist(), ref_inv.ravel().tolist(), strict=True))) == rows.shape[0]


def test_bad_inputs() -> None:
    f = _poses(3, seed=11)
    with pytest.raises(InputError, match=r"\(V, 3\)"):
        wpsd.build(f, ["a", "b", "c"], np.ones((4, 2)), space=_space())
    with pytest.raises(InputError, match=">= 0"):
        wpsd.build(f, ["a", "b", "c"], -np.ones((4, 3)), space=_space())
    with pytest.raises(InputError, match="degree"):
        wpsd.build(f, ["a", "b", "c"], np.ones((4, 3)), space=_space(), kernel="cubic")


def test_default_normalization_fades_to_zero_continuously() -> None:
    """wendland (the default until issue 26) + the default above_one: exact at the
    examples, all weights exactly zero beyond every support, and no jump at a support's
    edge (with "always" the last example in reach would be fully on just inside its edge
    and off just outside)."""
    f = np.array([[0.0], [1.0]])
    w = np.ones((1, 1))
    solver = wpsd.solve(
        wpsd.build(f, ["a", "b"], w, include_rest=False, sigma=1.0, kernel="wendland")
    )
    assert solver.system.normalize == "above_one"
    np.testing.assert_allclose(solver.evaluate_weights(f)[:, 0, :], np.eye(2), atol=1e-12)
    x = np.linspace(1.9, 2.1, 401)[:, None]
    c = solver.evaluate_weights(x)[:, 0, :]
    assert np.all(c[x[:, 0] >= 2.0] == 0.0)
    assert np.abs(np.diff(c, axis=0)).max() < 1e-4  # steps of 5e-4 in x: continuous
    always = wpsd.solve(
        wpsd.build(
            f, ["a", "b"], w, include_rest=False, sigma=1.0, normalize="always", kernel="wendland"
        )
    ).evaluate_weights(x)[:, 0, :]
    assert np.abs(np.diff(always, axis=0)).max() > 0.5  # the jump "above_one" avoids

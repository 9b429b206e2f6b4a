"""WPSD's ``sigma: auto`` (psd.wpsd.loo): Rippa's closed form is the leave-one-out error of
explicit refits, the choice follows the data, and the bake reports what it chose."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from psdbake.psd import wpsd
from psdbake.psd.wpsd.loo import (
    KERNEL_SIGMA_SCALES,
    SIGMA_SCALES,
    choose_scale,
    loo_error,
    score_vertices,
)

GAUSSIAN = KERNEL_SIGMA_SCALES["gaussian"]

ROOT = Path(__file__).resolve().parent.parent


def _case(n: int, v: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Examples (n, 2) in a Euclidean space, full-support weights (v, 2), data (n, v, 3)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(n, 2))
    w = np.round(rng.uniform(0.2, 1.0, size=(v, 2)) * 4) / 4  # few unique rows, shared
    d = rng.normal(size=(n, v, 3))
    return x, w, d


def _refit_error(x, w, d, kernel: str, sigma: float, ridge: float) -> float:
    """sum over vertices and examples of |interpolant without example k, at x_k - d_k|^2."""
    n = x.shape[0]
    total = 0.0
    for k in range(n):
        keep = np.delete(np.arange(n), k)
        solver = wpsd.solve(
            wpsd.build(
                x[keep], [f"e{j}" for j in keep], w, kernel=kernel, sigma=sigma, ridge=ridge,
                include_rest=False, normalize="none",
            )
        )  # fmt: skip
        got = solver.evaluate_deltas(x[k : k + 1], d[keep])[0]
        total += float(np.sum((got - d[k]) ** 2))
    return total


KERNELS = ["gaussian", "wendland", "inverse_multiquadric", "linear", "multiquadric"]


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(3, 7),
    seed=st.integers(0, 2**16),
    kernel=st.sampled_from(KERNELS),  # the last two have a constant tail (bordered system)
    sigma=st.floats(0.5, 3.0),
    rest=st.booleans(),
)
@example(n=3, seed=0, kernel="wendland", sigma=0.5, rest=False)
@example(n=3, seed=1, kernel="linear", sigma=1.0, rest=True)
def test_closed_form_is_the_error_of_explicit_refits(n, seed, kernel, sigma, rest) -> None:
    x, w, d = _case(n, 12, seed)
    ridge = 1e-6
    names = [f"e{j}" for j in range(n)]
    if rest:  # the rest example is scored like the others: its own refit predicts 0
        d = np.concatenate([np.zeros((1, *d.shape[1:])), d])
    system = wpsd.build(
        x, names, w, kernel=kernel, sigma=sigma, ridge=ridge, include_rest=rest,
        normalize="none",
    )  # fmt: skip
    got, offset = loo_error(system, d)
    xs = np.concatenate([np.zeros((1, 2)), x]) if rest else x  # rest at the origin
    want = _refit_error(xs, w, d, kernel, sigma, ridge)
    # relative 1e-6: both solve the same (n-1) systems, the closed form by one inverse
    assert got == pytest.approx(want, rel=1e-6, abs=1e-12)
    # R is how far the full interpolant misses its own examples (the ridge's doing)
    fitted = wpsd.solve(system).evaluate_deltas(xs, d)
    miss = float(np.linalg.norm(fitted - d, axis=2).max())
    assert offset == pytest.approx(miss, rel=1e-4, abs=1e-12)


@pytest.mark.parametrize("kernel", ["wendland", "linear"])
def test_rows_whose_examples_all_merge_are_skipped(kernel) -> None:
    """A vertex weighted only on a control no example moves sees every example as rest
    (one group, K = 1): it says nothing about the width. With a constant tail its A_gg
    is 0, which must not turn every score into NaN."""
    x, w, d = _case(5, 12, 3)
    x = np.concatenate([x, np.zeros((5, 1))], axis=1)  # a third control, never moved
    w = np.concatenate([w, np.zeros((12, 1))], axis=1)
    lone = np.zeros((4, 3))
    lone[:, 2] = 1.0  # four vertices on that control only
    d = np.concatenate([np.zeros((1, 12, 3)), d], axis=0)  # rest first
    d_all = np.concatenate([d, np.ones((6, 4, 3))], axis=1)
    opts = dict(kernel=kernel, sigma=1.0, ridge=1e-8, normalize="none")
    names = [f"e{j}" for j in range(5)]
    with_lone = wpsd.build(x, names, np.concatenate([w, lone]), **opts)
    without = wpsd.build(x, names, w, **opts)
    assert loo_error(with_lone, d_all)[0] == pytest.approx(loo_error(without, d)[0], rel=1e-9)
    choice = choose_scale(x, names, np.concatenate([w, lone]), d_all, kernel=kernel)
    assert np.all(np.isfinite(choice.scores))
    if kernel == "linear":  # scale invariant: every width ties, the fixed 1.5 is kept
        assert choice.scale == 1.5


def _twist_case(flip: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control, examples 0, +-0.75, +-1.5 (rest first) and a smooth even corrective;
    ``flip``: the two extremes' correctives point opposite ways (as a candy-wrapper twist's
    tangential corrective does across 180 degrees)."""
    x = np.array([[0.75], [-0.75], [1.5], [-1.5]])
    v = 8
    base = np.linspace(0.5, 1.0, v)[:, None] * np.array([1.0, 0.3, 0.0])
    mag = (np.concatenate([[0.0], x[:, 0]]) ** 2)[:, None, None]
    d = mag * base[None]
    if flip:
        d[4] *= -1.0  # the -1.5 example
    return x, np.ones((v, 1)), d


def test_the_choice_widens_for_smooth_data_and_narrows_for_a_flip() -> None:
    opts = dict(kernel="wendland", ridge=1e-8, normalize="above_one", falloff="auto")
    names = ["a", "b", "c", "d"]
    x, w, d = _twist_case(False)
    smooth = choose_scale(x, names, w, d, **opts)
    x, w, d = _twist_case(True)
    flip = choose_scale(x, names, w, d, **opts)
    assert smooth.scale == max(SIGMA_SCALES), smooth
    assert flip.scale < smooth.scale, flip
    assert flip.scores[SIGMA_SCALES.index(flip.scale)] == min(flip.scores)


def test_scales_whose_ridge_moves_the_examples_are_not_chosen() -> None:
    opts = dict(kernel="gaussian", ridge=1e-6, normalize="above_one", falloff="auto")
    x, w, d = _twist_case(False)
    free = choose_scale(x, ["a", "b", "c", "d"], w, d, **opts)
    assert free.scales == GAUSSIAN  # the Gaussian's own grid
    assert free.scale == GAUSSIAN[-1]
    assert np.all(np.diff(free.offsets) > 0)  # a wider Gaussian leans more on the ridge
    limit = free.offsets[1] * 1.0001
    held = choose_scale(x, ["a", "b", "c", "d"], w, d, max_offset=limit, **opts)
    assert held.scale == GAUSSIAN[1]  # the best score among the scales within it
    none = choose_scale(x, ["a", "b", "c", "d"], w, d, max_offset=0.0, **opts)
    assert none.scale == GAUSSIAN[0]  # none within: the smallest offset


def test_the_score_sample_is_a_fixed_stride_over_moved_vertices() -> None:
    corr = np.zeros((3, 100, 3))
    corr[1, 10:90, 0] = 1.0
    assert score_vertices(corr, limit=1000).tolist() == list(range(10, 90))
    picked = score_vertices(corr, limit=20)
    assert picked.size <= 20 and picked[0] == 10 and np.all(np.diff(picked) == 4)


def _bake(tmp_path: Path, edit: str = "") -> dict:
    spec = tmp_path / "spec.yaml"
    text = (ROOT / "fixtures" / "elbow" / "elbow.wpsd.yaml").read_text()
    spec.write_text(text.replace("  sigma: auto\n", edit) if edit else text)
    for f in (ROOT / "fixtures" / "elbow").iterdir():  # sculpts resolve next to the spec
        if f.is_dir():
            (tmp_path / f.name).symlink_to(f)
    out, report = tmp_path / "out.glb", tmp_path / "report.json"
    run = subprocess.run(
        [sys.executable, "-m", "psdbake", "bake", str(ROOT / "fixtures" / "elbow" / "elbow.glb"),
         str(spec), "-o", str(out), "--report", str(report), "--quiet"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    return json.loads(report.read_text())


@pytest.mark.slow
def test_the_bake_reports_the_scale_it_chose(tmp_path: Path) -> None:
    (tmp_path / "auto").mkdir()
    (tmp_path / "fixed").mkdir()
    # the fixture elbow's wendland WPSD scores 3 x best (measured: E = 1.153, 0.910,
    # 0.711, 0.535 for 1, 1.5, 2, 3); the value is the report's, not a default
    assert _bake(tmp_path / "auto")["sigma_scale"] == 3.0
    assert _bake(tmp_path / "fixed", "  sigma: 0.8\n")["sigma_scale"] is None


def test_a_gaussian_score_on_a_cliff_takes_the_next_narrower_scale() -> None:
    """Issue 26: a minimum whose next wider candidate scores 10x worse is the onset of
    ringing (Fox: 83.5 at 1.5 x, 1,610 at 2 x), so the bake takes one step narrower; a
    flat minimum (CesiumMan), the widest candidate and other kernels keep the least."""
    from psdbake.psd.wpsd.loo import KERNEL_CLIFF, _narrower

    s = GAUSSIAN  # (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
    ok = np.ones(len(s), dtype=bool)
    fox = np.array([637.0, 262.0, 148.0, 83.5, 1610.0, 6.18e6])
    assert _narrower("gaussian", s, fox, ok, 3) == 2  # 1.5 x -> 1 x
    flat = np.array([7.5e-3, 3.3e-3, 2.58e-3, 2.49e-3, 2.62e-3, 4.5e-3])
    assert _narrower("gaussian", s, flat, ok, 3) == 3
    assert _narrower("gaussian", s, fox, ok, len(s) - 1) == len(s) - 1  # nothing wider
    assert _narrower("wendland", s, fox, ok, 3) == 3
    edge = fox.copy()
    edge[4] = KERNEL_CLIFF["gaussian"] * edge[3]  # exactly at the factor: not over it
    assert _narrower("gaussian", s, edge, ok, 3) == 3
    skip = ok.copy()
    skip[2] = False  # 1 x moves an example too far: the next qualifying narrower one
    assert _narrower("gaussian", s, fox, skip, 3) == 1
    failed = fox.copy()
    failed[4] = np.inf  # 2 x did not solve: no sign of ringing (review finding)
    assert _narrower("gaussian", s, failed, ok, 3) == 3
    perfect = fox.copy()
    perfect[3] = 0.0  # a perfect least: nothing to step back from
    assert _narrower("gaussian", s, perfect, ok, 3) == 3


def test_select_scale_refuses_scales_out_of_order() -> None:
    """The cliff rule reads the next wider candidate as the next one: the scales must be
    ascending, or a caller's (2, 1) would step the wrong way."""
    from psdbake.psd.wpsd.loo import select_scale

    with pytest.raises(ValueError, match="strictly ascending"):
        select_scale(None, np.zeros((1, 1, 3)), np.ones(1), (2.0, 1.0))  # type: ignore[arg-type]

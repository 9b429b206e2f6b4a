"""Contracts of the solver core found by issue 28's read: ``evaluate_deltas(out=)`` fills
any (P, V, 3) array it is given, PSD and WPSD validate their options alike, and a WPSD
bake's report gives the row sigmas and conditions WPSD used."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from psdbake.errors import InputError
from psdbake.psd import build, solve, wpsd
from psdbake.psd.solve import NORMALIZE_MODES

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow"


def _psd(n: int = 6, d: int = 2, seed: int = 3):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(n, d))
    return solve(build(features, [f"e{i}" for i in range(n)])), rng


@pytest.mark.parametrize("layout", ["transposed", "strided", "fortran"])
def test_evaluate_deltas_fills_a_non_contiguous_out(layout: str) -> None:
    solver, rng = _psd()
    poses, vertices = 5, 7
    x = rng.normal(size=(poses, 2))
    correctives = rng.normal(size=(solver.n_examples, vertices, 3))
    expected = solver.evaluate_deltas(x, correctives)
    assert np.abs(expected).max() > 0  # the check below could fail
    if layout == "transposed":
        out = np.zeros((3, vertices, poses)).transpose(2, 1, 0)
    elif layout == "strided":
        out = np.zeros((poses, 2 * vertices, 3))[:, ::2]
    else:
        out = np.asfortranarray(np.zeros((poses, vertices, 3)))
    assert not out.flags.c_contiguous
    got = solver.evaluate_deltas(x, correctives, out=out)
    assert got is out
    # the same product, written through: equal to a few ulps (BLAS may block differently)
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-14)


def test_evaluate_deltas_contiguous_out_is_the_same_bits() -> None:
    solver, rng = _psd(seed=5)
    x = rng.normal(size=(4, 2))
    correctives = rng.normal(size=(solver.n_examples, 9, 3))
    out = np.empty((4, 9, 3))
    assert solver.evaluate_deltas(x, correctives, out=out) is out
    assert np.array_equal(out, solver.evaluate_deltas(x, correctives))


@pytest.mark.parametrize("normalize", [True, False, 1, "sometimes"])
def test_psd_and_wpsd_refuse_the_same_normalize(normalize: object) -> None:
    rng = np.random.default_rng(0)
    features = rng.normal(size=(4, 2))
    names = [f"e{i}" for i in range(4)]
    weights = np.ones((3, 2))
    messages = []
    for make in (
        lambda: build(features, names, normalize=normalize),  # type: ignore[arg-type]
        lambda: wpsd.build(features, names, weights, normalize=normalize),  # type: ignore[arg-type]
    ):
        with pytest.raises(InputError) as caught:
            make()
        messages.append(str(caught.value))
    assert messages[0] == messages[1]
    assert "normalize must be one of" in messages[0]


@pytest.mark.parametrize("normalize", NORMALIZE_MODES)
def test_psd_and_wpsd_accept_every_normalize_mode(normalize: str) -> None:
    rng = np.random.default_rng(1)
    features = rng.normal(size=(4, 2))
    names = [f"e{i}" for i in range(4)]
    assert build(features, names, normalize=normalize).normalize == normalize
    system = wpsd.build(features, names, np.ones((3, 2)), normalize=normalize)
    assert system.normalize == normalize


def test_wpsd_solver_measures_its_rows() -> None:
    rng = np.random.default_rng(2)
    features = rng.normal(size=(5, 2))
    weights = rng.random((40, 2)) + 0.05
    solver = wpsd.solve(wpsd.build(features, [f"e{i}" for i in range(5)], weights))
    lo, hi = solver.sigma_range
    assert lo == solver.system.row_sigma.min() and hi == solver.system.row_sigma.max()
    assert 0 < lo < hi  # rows with different weights get different scales
    c_lo, c_hi = solver.condition_range
    assert 1.0 <= c_lo <= c_hi == solver.worst_condition


def test_wpsd_report_gives_the_row_sigma_and_condition(tmp_path: Path) -> None:
    """The elbow WPSD bake reports what its rows used, not the PSD system's values."""
    from psdbake.bake.pipeline import bake_file, check_file

    prep = check_file(ELBOW / "elbow.glb", ELBOW / "elbow.wpsd.yaml")
    report = bake_file(ELBOW / "elbow.glb", ELBOW / "elbow.wpsd.yaml", tmp_path / "w.glb")
    assert report.method == "wpsd"
    assert report.sigma_range is not None and report.condition_range is not None
    assert report.sigma == report.sigma_range[1] >= report.sigma_range[0] > 0
    assert report.condition == report.condition_range[1] >= report.condition_range[0] >= 1
    assert report.sigma != prep.solver.sigma  # not the PSD fallback's
    data = report.to_json()
    assert data["sigma_range"] == list(report.sigma_range)
    assert data["condition_range"] == list(report.condition_range)


def test_psd_report_has_no_row_ranges(tmp_path: Path) -> None:
    from psdbake.bake.pipeline import bake_file, check_file

    prep = check_file(ELBOW / "elbow.glb", ELBOW / "elbow.psd.yaml")
    report = bake_file(ELBOW / "elbow.glb", ELBOW / "elbow.psd.yaml", tmp_path / "p.glb")
    assert report.sigma_range is None and report.condition_range is None
    assert (report.sigma, report.condition) == (prep.solver.sigma, prep.solver.condition)

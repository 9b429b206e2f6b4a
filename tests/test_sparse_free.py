"""The numpy sums that stand in for scipy.sparse on a character-sized bake (issue 26 item 6):
the same bits as scipy's CSR products, and a PSD bake of that size imports no scipy.

- :class:`psdbake.rig.skinning.Influence` against the CSR matrix of
  :func:`~psdbake.rig.skinning.influence_matrix` (zero weights, repeated joints, -0.0 and
  rows picked by slices and index arrays);
- :class:`psdbake.bake.targets.area.RowSums` against scipy's CSR product of the same
  entries, and the region normals of both paths.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
from tube_mesh import tube

from psdbake.bake.targets import area, normals
from psdbake.rig import skinning

ROOT = Path(__file__).resolve().parent.parent


def _influences(seed: int, v: int = 500, k: int = 4, j: int = 9):
    rng = np.random.default_rng(seed)
    joints = rng.integers(0, j, (v, k))
    joints[:, 1] = joints[:, 0]  # repeated joints: repeated entries
    weights = rng.random((v, k))
    weights[rng.random((v, k)) < 0.3] = 0.0
    weights[::7, 2] = -0.0
    mats = rng.normal(size=(j, 12)) * 10.0 ** rng.integers(-8, 8, (j, 12))
    mats[0] = -0.0  # the joint that zero weights point at: products -0.0 and +0.0
    return joints, weights, mats


@pytest.mark.parametrize("block_rows", [None, 37, 1])  # None: the default (one block here)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_influence_products_are_the_csr_bits(seed: int, block_rows, monkeypatch) -> None:
    joints, weights, mats = _influences(seed)
    if block_rows is not None:  # row blocks that do not divide the rows
        monkeypatch.setattr(skinning, "BLOCK_BYTES", 8 * mats.shape[1] * block_rows)
    mine = skinning.influence_matrix(joints, weights, len(mats))
    monkeypatch.setattr(skinning, "NUMPY_VERTICES", 0)
    csr = skinning.influence_matrix(joints, weights, len(mats))
    assert isinstance(mine, skinning.Influence) and scipy.sparse.issparse(csr)
    rows = np.random.default_rng(seed).permutation(len(joints))[:77]
    for a, b in ((mine, csr), (mine[10:300], csr[10:300]), (mine[rows], csr[rows])):
        x, y = a @ mats, b @ mats
        assert x.dtype == np.float64 and x.shape == y.shape
        assert np.array_equal(x.view(np.int64), np.asarray(y).view(np.int64))  # sign of 0


def test_influence_above_the_size_goes_through_scipy() -> None:
    joints, weights, _ = _influences(0, v=skinning.NUMPY_VERTICES + 1)
    assert scipy.sparse.issparse(skinning.influence_matrix(joints, weights, 9))
    small = skinning.influence_matrix(joints[:-1], weights[:-1], 9)
    assert isinstance(small, skinning.Influence)


@pytest.mark.parametrize("seed", [0, 1])
def test_row_sums_are_the_csr_bits(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = 200, 300
    ids = rng.integers(0, n - 5, 1200)  # the last rows empty
    order = np.argsort(ids, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(ids, minlength=n))])
    cols = rng.integers(0, m, len(ids))[order]
    x = rng.normal(size=(m, 3)) * 10.0 ** rng.integers(-12, 12, (m, 3))
    x[::5] = -0.0
    mine = area.incidence(indptr, cols, (n, m))
    csr = scipy.sparse.csr_matrix((np.ones(len(cols)), cols, indptr), shape=(n, m))
    assert isinstance(mine, area.RowSums)
    assert scipy.sparse.issparse(area.incidence(indptr, cols, (n, m), area.NUMPY_ENTRIES + 1))
    for col in (x[:, 0], x):
        a, b = mine @ col, np.asarray(csr @ col)
        assert np.array_equal(a.view(np.int64), b.view(np.int64))


@pytest.mark.parametrize("weighting", ["area", "angle", "uniform"])
def test_region_normals_the_same_on_both_paths(weighting: str, monkeypatch) -> None:
    rng = np.random.default_rng(3)
    p, tri = tube(20)
    deltas = rng.normal(0, 0.05, (3, len(p), 3))
    scheme = normals.NormalScheme(weighting, True, 0.0, 0.0, True)
    numpy_path = normals.normal_deltas_shared(p, tri, deltas, scheme)
    monkeypatch.setattr(area, "NUMPY_ENTRIES", 0)
    assert scipy.sparse.issparse(area.Scatter(tri, len(p), weighting).matrix)
    scipy_path = normals.normal_deltas_shared(p, tri, deltas, scheme)
    assert np.any(numpy_path != 0)
    assert np.array_equal(
        np.asarray(numpy_path).view(np.int64), np.asarray(scipy_path).view(np.int64)
    )


@pytest.mark.slow
def test_the_characters_psd_bake_imports_no_scipy(tmp_path: Path) -> None:
    """The 67-joint character of issue 26 (``bench/make_character.py``, 16k vertices, all
    rotvec controls), through the installed command's entry in a fresh process."""
    from bench import make_character

    paths = make_character.write_case(tmp_path / "character")
    probe = (
        "import json, sys\n"
        "from psdbake.cli import main\n"
        "sys.argv = ['psdbake', *sys.argv[1:]]\n"
        "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print(json.dumps(sorted(sys.modules)), file=sys.stderr)\n"
    )
    out = tmp_path / "baked.glb"
    args = ["bake", str(paths["glb"]), str(paths["psd"]), "-o", str(out), "--quiet"]
    run = subprocess.run(
        [sys.executable, "-c", probe, *args], capture_output=True, text=True, check=True, cwd=ROOT
    )
    loaded = json.loads(run.stderr.strip().splitlines()[-1])
    assert out.stat().st_size > 0
    assert not [m for m in loaded if m == "scipy" or m.startswith("scipy.")]

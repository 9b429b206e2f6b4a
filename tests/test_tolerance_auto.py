"""``tolerance: auto`` keeps every sculpt, however small (issue 26, item 1).

The rule (docs/defaults.md, "Tolerance"): min(1e-4 of the diagonal, SCULPT_SHARE of the
smallest example's largest corrective), never below 1e-6 of the diagonal. An explicit
tolerance keeps its meaning.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from psdbake.bake.examples.correctives import SCULPT_SHARE, skinning_at
from psdbake.bake.pipeline import bake_file, check_file
from psdbake.rig.skinning import lbs

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow"


@pytest.fixture
def small_elbow(tmp_path: Path) -> Path:
    """The elbow fixture with every sculpt's correction scaled by 1e-3 (toward LBS): the
    largest corrective of each example is then 7e-6 to 7.5e-5 of the diagonal, below the
    mesh's 1e-4 (a production character's case)."""
    folder = tmp_path / "elbow"
    shutil.copytree(ELBOW, folder)
    prep = check_file(folder / "elbow.glb", folder / "elbow.psd.yaml")
    mesh = prep.rig.mesh
    for example in prep.examples:
        mats, base = skinning_at(prep.rig, example.pose)
        skinned = lbs(base, mesh.joints, mesh.weights, mats)
        sculpt = np.asarray(example.sculpt, dtype=np.float64)
        np.save(example.source, (skinned + 1e-3 * (sculpt - skinned)).astype(np.float32))
    return folder


def largest(examples) -> np.ndarray:
    return np.array([np.sqrt((e.corrective**2).sum(1).max()) for e in examples])


def test_auto_tolerance_is_the_meshs_on_the_fixture() -> None:
    prep = check_file(ELBOW / "elbow.glb", ELBOW / "elbow.psd.yaml")
    diag = prep.rig.bbox_diagonal()
    assert prep.tolerance == pytest.approx(1e-4 * diag, rel=1e-12)
    assert SCULPT_SHARE * largest(prep.examples).min() > prep.tolerance  # the rule's margin


@pytest.mark.parametrize("method", ["psd", "wpsd"])
def test_small_sculpts_set_the_tolerance_and_are_kept(
    small_elbow: Path, tmp_path: Path, method: str
) -> None:
    spec = small_elbow / f"elbow.{method}.yaml"
    prep = check_file(small_elbow / "elbow.glb", spec)
    diag = prep.rig.bbox_diagonal()
    sizes = largest(prep.examples)
    assert sizes.max() < 1e-4 * diag  # every correction below the mesh tolerance
    expected = max(1e-6 * diag, SCULPT_SHARE * sizes.min())
    assert prep.tolerance == pytest.approx(expected, rel=1e-12)
    report = bake_file(small_elbow / "elbow.glb", spec, tmp_path / f"{method}.glb")
    assert report.tolerance == pytest.approx(expected, rel=1e-12)
    for example, size in zip(report.examples, sizes, strict=True):
        # each sculpt is reproduced within the tolerance: a tenth of the smallest one
        assert example.residual <= report.tolerance, (example.name, example.residual)
        assert example.residual <= SCULPT_SHARE * size * 1.0001


def test_explicit_tolerance_keeps_its_meaning(small_elbow: Path, tmp_path: Path) -> None:
    spec = small_elbow / "elbow.psd.yaml"
    spec.write_text(spec.read_text().replace("tolerance: auto", "tolerance: 0.0005"))
    assert check_file(small_elbow / "elbow.glb", spec).tolerance == 0.0005
    report = bake_file(small_elbow / "elbow.glb", spec, tmp_path / "o.glb")
    assert report.tolerance == 0.0005

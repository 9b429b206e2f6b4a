"""Regression suite: every fixture bake against its golden output in tests/goldens/.

tests/goldens/manifest.yaml lists the bakes (one per fixture spec); ``make goldens`` runs it
(``psdbake bake --manifest``) to regenerate the goldens. Each test re-bakes one job into a
temporary folder and compares it with the golden through :func:`psdbake.app.diff.diff_files`.

Tolerance :data:`GOLDEN_TOL` = 1e-6, absolute, on every number: at least 2 float32 ulps
for every value stored in the goldens' accessors (|v| <= 4), so another CPU's BLAS kernels
(different last float64 bits, at most an ulp after float32 rounding) pass, and 12x below
the smallest fixture bake tolerance (finger: 1.28e-5 model units; the others 1.0e-4 to
2.0e-4), so a change of the math or the encoding that a user could see fails. The float64
driver metadata (|v| <= 154) has far more headroom. On the machine that made the goldens
the re-bake is byte-identical (tests/test_determinism.py); that is recorded here as the
``byte_identical`` property, not required. The generator string (``psdbake <version>``)
is ignored so a version bump alone needs no new goldens.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from psdbake.app.buildtools import load_manifest
from psdbake.app.diff import diff_files
from psdbake.bake.pipeline import bake_file

ROOT = Path(__file__).resolve().parent.parent
GOLDENS = ROOT / "tests" / "goldens"
MANIFEST = GOLDENS / "manifest.yaml"
GOLDEN_TOL = 1e-6
IGNORE = ("/meshes/*/extras/psdbake/generator",)
#: goldens stay small (the fixtures are small rigs)
MAX_GOLDEN_BYTES = 256 * 1024

JOBS = load_manifest(MANIFEST)


def test_every_fixture_spec_has_a_golden() -> None:
    specs = {p.resolve() for p in (ROOT / "fixtures").glob("*/*.yaml")}
    assert specs, "no fixture specs"
    assert {j.spec.resolve() for j in JOBS} == specs, "add the new spec to " + str(MANIFEST)
    for job in JOBS:
        assert job.output.exists(), f"{job.output} missing: run make goldens"
        assert job.output.stat().st_size <= MAX_GOLDEN_BYTES


@pytest.mark.parametrize("job", JOBS, ids=[j.output.stem for j in JOBS])
def test_bake_matches_golden(job, tmp_path: Path, record_property) -> None:
    fresh = tmp_path / job.output.name
    bake_file(job.input, job.spec, fresh)
    result = diff_files(job.output, fresh, tol=GOLDEN_TOL, ignore=IGNORE)
    assert result.equal, (
        f"{fresh.name} differs from its golden (tolerance {GOLDEN_TOL:g}); if the change "
        "is intended, run make goldens (docs/build-systems.md):\n"
        + "\n".join(result.summary_lines())
    )
    assert result.compared["arrays"] > 0 and result.compared["channels"] > 0
    record_property("byte_identical", fresh.read_bytes() == job.output.read_bytes())

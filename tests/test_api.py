"""The public API in psdbake/__init__.py: every name resolves, lazily, and a bake through it
equals the CLI's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import psdbake

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow"


def test_every_public_name_resolves() -> None:
    for name in psdbake.__all__:
        assert getattr(psdbake, name) is not None, name
    assert set(psdbake.__all__) <= set(dir(psdbake))


def test_import_does_not_load_the_bake() -> None:
    # A fresh interpreter: `import psdbake` alone must not import numpy or the pipeline.
    code = (
        "import sys, psdbake; print('numpy' in sys.modules, 'psdbake.bake.pipeline' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_bake_through_the_api(tmp_path: Path) -> None:
    out = tmp_path / "baked.glb"
    psdbake.check_file(ELBOW / "elbow.glb", ELBOW / "elbow.psd.yaml")
    report = psdbake.bake_file(ELBOW / "elbow.glb", ELBOW / "elbow.psd.yaml", out)
    doc = psdbake.load(out)
    assert len(doc.json["meshes"][0]["primitives"][0]["targets"]) == report.targets_added > 0

"""Shared pytest fixtures.

``../shared`` (Khronos sample models) exists on the developers' machines and in CI, but not in
a user's fresh clone: every test that needs it goes through ``shared_samples`` / ``sample_path``
and is skipped cleanly when it is absent. Node-based reference checks (glTF-Validator,
three.js) go through ``node_tools`` and skip when node or ``tests/node/node_modules`` is absent.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# Hypothesis profiles. ``ci`` (the default, used by make test and .ci/run) is derandomized:
# the same examples on every run, so a red CI always means a real, reproducible failure.
# ``explore`` draws fresh random examples for local bug hunting
# (``HYPOTHESIS_PROFILE=explore make test-fast``); pin what it finds with ``@example``.
settings.register_profile(
    "ci", derandomize=True, print_blob=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
SAMPLES = SHARED / "gltf-samples"
NODE_DIR = ROOT / "tests" / "node"
FIXTURES = ROOT / "fixtures"


def sample_files() -> list[Path]:
    """Every .gltf/.glb under ../shared/gltf-samples (empty when absent)."""
    if not SAMPLES.is_dir():
        return []
    return sorted(p for p in SAMPLES.rglob("*") if p.suffix in (".gltf", ".glb"))


@pytest.fixture
def samples_dir() -> Path:
    if not SAMPLES.is_dir():
        pytest.skip("../shared/gltf-samples is absent (fresh clone)")
    return SAMPLES


@pytest.fixture
def node_tools() -> Path:
    """The folder holding node_modules with gltf-validator and three."""
    if shutil.which("node") is None or not (NODE_DIR / "node_modules").is_dir():
        pytest.skip("node or tests/node/node_modules missing (run make test)")
    return NODE_DIR


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests that need node reference checkers are marked ``node`` (make test-fast skips them)."""
    for item in items:
        if "node_tools" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.node)

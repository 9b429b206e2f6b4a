"""Shared pytest fixtures.

``../shared`` (Khronos sample models) exists on the developers' machines and in CI, but not in
a user's fresh clone: every test that needs it goes through ``shared_samples`` / ``sample_path``
and is skipped cleanly when it is absent. Node-based reference checks (glTF-Validator,
three.js) go through ``node_tools`` and skip when node or ``tests/node/node_modules`` is absent.

Groups that need an outside resource (:data:`GROUPS`: the sample rigs, Node, Chromium) carry
a marker, set here from the fixture they use or by :func:`sample_params`. Without the
resource they skip with the group's reason. With ``PSDBAKE_REQUIRE_ALL=1`` (``.ci/run``, where
every resource is installed) the session fails when a group had no passing test, or when any
test skipped for a missing resource: a CI that lost ``../shared`` or Node cannot go green.
"""

from __future__ import annotations

import os
import shutil
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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


MISSING_SAMPLES = "../shared/gltf-samples is absent (fresh clone)"
MISSING_NODE = "node or tests/node/node_modules missing (run make test)"
MISSING_CHROMIUM = "no chromium (make test installs Debian's chromium where apt-get can)"
MISSING_BLENDER = (
    "bpy (Blender 5.0 as a Python module) not installed in .venv-blender (make blender)"
)
#: the Python of the Blender venv (bpy 5.0.1 requires numpy<2: a venv of its own)
BLENDER_PYTHON = Path(os.environ.get("PSDBAKE_BLENDER_PYTHON", ROOT / ".venv-blender/bin/python"))
#: ``PSDBAKE_REQUIRE_ALL=1``: every group of GROUPS must run (CI sets it in .ci/run)
REQUIRE_ALL = os.environ.get("PSDBAKE_REQUIRE_ALL") == "1"


@dataclass(frozen=True)
class Group:
    """Tests that need one outside resource.

    ``marker``: the pytest marker the group's tests carry (registered in pyproject.toml);
    ``fixtures``: a test using one of these is given the marker at collection; ``missing``:
    the skip reason (its start) when the resource is absent.
    """

    marker: str
    fixtures: tuple[str, ...]
    missing: str


#: The groups CI must run. A new one (say Blender's ``bpy``): a row here, its marker in
#: pyproject.toml, and its fixture skipping with ``missing`` when the resource is absent.
GROUPS: tuple[Group, ...] = (
    Group("samples", ("samples_dir",), MISSING_SAMPLES),
    Group("node", ("node_tools",), MISSING_NODE),
    Group("browser", ("chromium",), MISSING_CHROMIUM),
    Group("blender", ("blender_python",), MISSING_BLENDER),
)


def sample_files() -> list[Path]:
    """Every .gltf/.glb under ../shared/gltf-samples (empty when absent)."""
    if not SAMPLES.is_dir():
        return []
    return sorted(p for p in SAMPLES.rglob("*") if p.suffix in (".gltf", ".glb"))


def sample_params(
    paths: Iterable[Path], ids: Callable[[Path], str] = lambda p: p.name
) -> list[Any]:
    """``paths`` as parameters marked ``samples``. Without ../shared (or when none of the
    sample files is of the kind asked for) one parameter that skips with the reason, so the
    tests show up as a skip instead of vanishing from the collection."""
    params = [pytest.param(p, id=ids(p), marks=pytest.mark.samples) for p in paths]
    if params:
        return params
    reason = MISSING_SAMPLES if not SAMPLES.is_dir() else f"{MISSING_SAMPLES}: no such sample"
    return [
        pytest.param(
            None, id="no-samples", marks=[pytest.mark.samples, pytest.mark.skip(reason=reason)]
        )
    ]


def require_samples() -> Path:
    """../shared/gltf-samples, or skip the calling test with the group's reason."""
    if not SAMPLES.is_dir():
        pytest.skip(MISSING_SAMPLES)
    return SAMPLES


@pytest.fixture
def samples_dir() -> Path:
    return require_samples()


@pytest.fixture
def node_tools() -> Path:
    """The folder holding node_modules with gltf-validator and three."""
    if shutil.which("node") is None or not (NODE_DIR / "node_modules").is_dir():
        pytest.skip(MISSING_NODE)
    return NODE_DIR


@pytest.fixture(scope="session")
def blender_python() -> Path:
    """The Python that imports ``bpy`` (tests/test_blender.py runs Blender in it)."""
    import subprocess

    if not BLENDER_PYTHON.exists():
        pytest.skip(MISSING_BLENDER)
    probe = subprocess.run(
        [str(BLENDER_PYTHON), "-c", "import bpy"], capture_output=True, timeout=120, check=False
    )
    if probe.returncode != 0:
        pytest.skip(f"{MISSING_BLENDER}: import bpy failed")
    return BLENDER_PYTHON


#: group markers per collected test id, and what the session saw of them
_GROUPS_OF: dict[str, set[str]] = {}
_PASSED: Counter[str] = Counter()
_MISSING: list[str] = []


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test using a group's fixture gets the group's marker (make test-fast skips ``node``)."""
    for item in items:
        used = getattr(item, "fixturenames", ())
        for group in GROUPS:
            if any(f in used for f in group.fixtures):
                item.add_marker(getattr(pytest.mark, group.marker))
        _GROUPS_OF[item.nodeid] = {g.marker for g in GROUPS if item.get_closest_marker(g.marker)}


def _skip_reason(report: pytest.TestReport) -> str:
    longrepr = report.longrepr
    text = longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)
    return text.removeprefix("Skipped: ")


def pytest_collection_finish(session: pytest.Session) -> None:
    """Freeze what collection made (every test module, fixture and item, and the libraries
    they import): it lives for the whole session, and the cyclic collector's full passes
    would otherwise rescan it after every few thousand allocations. What the command line
    does for a bake's imports (psdbake.app.option_defaults.frozen_imports); psdbake no
    longer does it for an in-process caller, so the suite does it for itself."""
    import gc

    gc.collect()
    gc.freeze()


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """Count the passes per group; note every skip for a missing resource."""
    if report.passed and report.when == "call":
        _PASSED.update(_GROUPS_OF.get(report.nodeid, ()))
    elif report.skipped and not hasattr(report, "wasxfail"):
        reason = _skip_reason(report)
        if any(reason.startswith(g.missing) for g in GROUPS):
            _MISSING.append(f"{report.nodeid} skipped: {reason}")


def require_all_problems() -> list[str]:
    """What ``PSDBAKE_REQUIRE_ALL=1`` fails the session for (empty: all groups ran)."""
    empty = [
        f"group {g.marker!r}: no test passed (resource: {g.missing})"
        for g in GROUPS
        if _PASSED[g.marker] == 0
    ]
    return empty + _MISSING


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if not REQUIRE_ALL or session.config.option.collectonly:
        return
    if exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.TESTS_FAILED) and require_all_problems():
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if not REQUIRE_ALL or terminalreporter.config.option.collectonly:
        return
    problems = require_all_problems()
    if problems:
        terminalreporter.write_sep("=", "PSDBAKE_REQUIRE_ALL=1: groups that did not run", red=True)
        for line in problems:
            terminalreporter.write_line(line)
    else:
        counts = ", ".join(f"{g.marker} {_PASSED[g.marker]}" for g in GROUPS)
        terminalreporter.write_line(f"PSDBAKE_REQUIRE_ALL=1: passed per group: {counts}")


@pytest.fixture(scope="session")
def three_chromium() -> str:
    """Chromium for the three.js pages (tests/browser.serve_three): skips without it or
    without three's npm package in tests/node."""
    from browser import find_chromium

    exe = find_chromium()
    if exe is None:
        pytest.skip(MISSING_CHROMIUM)
    if not (NODE_DIR / "node_modules/three").is_dir():
        pytest.skip(MISSING_NODE)
    return exe

"""``PSDBAKE_REQUIRE_ALL=1`` (conftest.py, set by .ci/run): a session where a resource group
(GROUPS: sample rigs, Node, Chromium) ran no test, or skipped for its missing resource,
fails. Checked on a throwaway suite that uses this conftest, in a pytest subprocess."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import GROUPS, MISSING_NODE

pytestmark = pytest.mark.slow  # pytest in subprocesses

HERE = Path(__file__).resolve().parent

PASSING = "\n".join(
    f"@pytest.mark.{g.marker}\ndef test_{g.marker}():\n    assert True\n" for g in GROUPS
)


def run_suite(tmp_path: Path, body: str, require: bool) -> subprocess.CompletedProcess[str]:
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    markers = "\n".join(f"    {g.marker}: group" for g in GROUPS)
    (tmp_path / "pytest.ini").write_text(f"[pytest]\nmarkers =\n{markers}\n")
    (tmp_path / "test_suite.py").write_text("import pytest\n\n" + body)
    env = {k: v for k, v in os.environ.items() if k != "PSDBAKE_REQUIRE_ALL"}
    if require:
        env["PSDBAKE_REQUIRE_ALL"] = "1"
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_every_group_passing_is_green(tmp_path: Path) -> None:
    run = run_suite(tmp_path, PASSING, require=True)
    assert run.returncode == 0, run.stdout
    assert "passed per group: samples 1, node 1, browser 1" in run.stdout


@pytest.mark.parametrize("require", [True, False], ids=["required", "not required"])
def test_a_group_skipped_for_its_resource_fails_only_when_required(
    tmp_path: Path, require: bool
) -> None:
    body = PASSING + (
        f"\n@pytest.mark.node\ndef test_node_missing():\n    pytest.skip({MISSING_NODE!r})\n"
    )
    run = run_suite(tmp_path, body, require=require)
    if require:
        assert run.returncode == 1, run.stdout
        assert f"test_node_missing skipped: {MISSING_NODE}" in run.stdout
    else:
        assert run.returncode == 0, run.stdout


def test_a_group_with_no_passing_test_fails(tmp_path: Path) -> None:
    body = PASSING.replace("def test_browser():\n    assert True", "def test_browser():\n    pass")
    body = body.replace("@pytest.mark.browser\n", "")  # the group now has no test at all
    run = run_suite(tmp_path, body, require=True)
    assert run.returncode == 1, run.stdout
    assert "group 'browser': no test passed" in run.stdout
    assert "group 'node'" not in run.stdout

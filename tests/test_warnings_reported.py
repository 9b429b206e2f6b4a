"""No raw Python warning escapes the installed ``psdbake`` command (issue 26, item 4).

Every run here has ``PYTHONWARNINGS=error`` in its environment: a ``warnings.warn`` that
reached the interpreter's machinery would become an exception (a traceback or a changed
exit code), and its text would carry a ``...Warning:`` and a source line. What the bake has
to say goes through psdbake's own reporting: one ``psdbake: warning:`` line each, none
with ``--quiet``, all of them kept in ``--json`` and ``--report``.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
ELBOW = FIXTURES / "elbow"
EXE = Path(sys.executable).parent / "psdbake"
#: a raw warning as Python prints it: "<path>.py:<line>: <Category>Warning: ..."
RAW = re.compile(r"\.py:\d+: \w*Warning|^\w*Warning: |Traceback")
SPECS = sorted(FIXTURES.glob("*/*.yaml"))


def run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONWARNINGS": "error"}
    return subprocess.run(
        [str(EXE), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
        check=False,
    )


def no_raw_warning(result: subprocess.CompletedProcess[str]) -> list[str]:
    """psdbake's own warning lines of ``result``; fails on anything raw on stderr."""
    lines = result.stderr.splitlines()
    raw = [ln for ln in lines if RAW.search(ln)]
    assert not raw, result.stderr
    others = [ln for ln in lines if ln and not ln.startswith("psdbake: ")]
    assert not others, result.stderr  # a warning's source line, a stray print
    return [ln.removeprefix("psdbake: warning: ") for ln in lines if "psdbake: warning:" in ln]


def elbow_spec(tmp_path: Path, method: str, solver: dict[str, str], name: str) -> Path:
    """The elbow fixture's spec with ``solver`` fields replaced and absolute sculpt paths;
    lost correctives warned (the ill-conditioned kernels here lose some on purpose)."""
    text = (ELBOW / f"elbow.{method}.yaml").read_text()
    text = text.replace("sculpt: sculpts/", f"sculpt: {ELBOW}/sculpts/")
    for key, value in solver.items():
        text, count = re.subn(rf"(?m)^  {key}: .*$", f"  {key}: {value}", text)
        if not count:
            text = text.replace("solver:\n", f"solver:\n  {key}: {value}\n", 1)
    text = text.replace("output:\n", "output:\n  lost_correctives: warn\n", 1)
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("spec", SPECS, ids=lambda p: p.name)
def test_fixture_bakes_print_no_raw_warning(spec: Path, tmp_path: Path) -> None:
    glb = next(spec.parent.glob("*.glb"))
    out = tmp_path / "out.glb"
    result = run("bake", glb, spec, "-o", out, "--json")
    assert result.returncode == 0, result.stderr
    printed = no_raw_warning(result)
    assert printed == json.loads(result.stdout)["warnings"]
    quiet = run("bake", glb, spec, "-o", out, "--quiet")
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == "", quiet.stderr
    checked = run("check", glb, spec)
    assert checked.returncode == 0, checked.stderr
    no_raw_warning(checked)


#: (method, solver fields, what the one conditioning warning starts with): the PSD matrix
#: at a wide Gaussian without ridge (condition ~1e11), and a WPSD row at sigma 10 with a
#: tiny ridge (~8e12: the issue's IllConditionedWarning, printed raw before)
ILL = [
    ("psd", {"kernel": "gaussian", "sigma": "30", "regularization": "0"}, "the PSD kernel matrix"),
    (
        "wpsd",
        {"kernel": "gaussian", "sigma": "10", "regularization": "1.0e-12"},
        "the WPSD system of vertex ",
    ),
]


@pytest.mark.parametrize(("method", "solver", "start"), ILL, ids=["psd", "wpsd"])
def test_ill_conditioned_kernel_is_reported_once(
    method: str, solver: dict[str, str], start: str, tmp_path: Path
) -> None:
    spec = elbow_spec(tmp_path, method, solver, "ill.yaml")
    out, report = tmp_path / "out.glb", tmp_path / "r.json"
    result = run("bake", ELBOW / "elbow.glb", spec, "-o", out, "--report", report)
    assert result.returncode == 0, result.stderr
    printed = no_raw_warning(result)
    (line,) = [w for w in printed if "condition number" in w]
    assert line.startswith(start), line
    assert "solver.sigma" in line and "solver.regularization" in line  # the fix
    assert line in json.loads(report.read_text())["warnings"]
    as_json = run("bake", ELBOW / "elbow.glb", spec, "-o", out, "--json", "--quiet")
    assert as_json.returncode == 0 and as_json.stderr == "", as_json.stderr
    assert line in json.loads(as_json.stdout)["warnings"]


def test_bad_inputs_fail_with_one_line_and_no_raw_warning(tmp_path: Path) -> None:
    # beyond the largest condition number accepted: an error naming the vertex, exit 2
    ill = elbow_spec(tmp_path, "wpsd", {"kernel": "gaussian", "sigma": "10"}, "worse.yaml")
    ill.write_text(ill.read_text().replace("regularization: 1.0e-08", "regularization: 0"))
    missing = elbow_spec(tmp_path, "psd", {}, "missing.yaml")
    missing.write_text(missing.read_text().replace("flex_90.npy", "nowhere.npy"))
    broken = tmp_path / "broken.yaml"
    broken.write_text("psdbake: 1\nmesh: Arm\nexamples: [\n")
    truncated = tmp_path / "truncated.glb"
    truncated.write_bytes((ELBOW / "elbow.glb").read_bytes()[:200])
    cases = [
        (ELBOW / "elbow.glb", ill, "is ill-conditioned"),
        (ELBOW / "elbow.glb", missing, "nowhere.npy"),
        (ELBOW / "elbow.glb", broken, "broken.yaml"),
        (truncated, ELBOW / "elbow.psd.yaml", "truncated.glb"),
    ]
    for glb, spec, needle in cases:
        result = run("bake", glb, spec, "-o", tmp_path / "o.glb")
        assert result.returncode == 2, (spec, result.stderr)
        no_raw_warning(result)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], result.stderr
        assert not (tmp_path / "o.glb").exists()

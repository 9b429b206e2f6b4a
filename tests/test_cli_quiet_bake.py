"""The quiet single bake without typer (psdbake.cli): exactly its argument form is taken,
anything else goes through typer; and what it does (output bytes, exit status, stdout,
stderr) is what the typer command does, on success and on each kind of error. The typer
path is forced with ``--max-decoded auto``, the global option's default."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from psdbake.cli import quiet_bake_args

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow"


@pytest.mark.parametrize(
    "argv",
    [
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet"],
        ["bake", "-q", "a.glb", "--out", "b.glb", "s.yaml"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "-q", "--report", "r.json", "--force"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "-q", "--depfile", "d", "--strict"],
    ],
)
def test_the_quiet_bake_form_is_taken(argv: list[str]) -> None:
    args = quiet_bake_args(argv)
    assert args is not None
    assert (args["in"], args["spec"], args["out"], args["quiet"]) == (
        "a.glb",
        "s.yaml",
        "b.glb",
        True,
    )


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["check", "a.glb", "s.yaml", "-q"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb"],  # not quiet: typer prints the summary
        ["bake", "a.glb", "s.yaml", "--quiet"],  # no -o: typer's usage error
        ["bake", "a.glb", "-o", "b.glb", "--quiet"],
        ["bake", "a.glb", "s.yaml", "x", "-o", "b.glb", "--quiet"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "-o", "c.glb", "--quiet"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet", "-q"],
        ["bake", "a.glb", "s.yaml", "-o", "-b.glb", "--quiet"],
        ["bake", "a.glb", "s.yaml", "--out=b.glb", "--quiet"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet", "--json"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet", "--debug"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet", "--max-decoded", "1G"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet", "--"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet", "-h"],
        ["bake", "--manifest", "m.yaml", "--quiet"],
        ["--debug", "bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet"],
        ["bake", "a.glb", "s.yaml", "-o", "b.glb", "--quiet", "--report"],
    ],
)
def test_every_other_form_goes_through_typer(argv: list[str]) -> None:
    assert quiet_bake_args(argv) is None


def test_a_completion_request_goes_through_typer(monkeypatch) -> None:
    monkeypatch.setenv("_PSDBAKE_COMPLETE", "bash_complete")
    assert quiet_bake_args(["bake", "a.glb", "s.yaml", "-o", "b.glb", "-q"]) is None


# the quiet bake, then the names of the modules it loaded, as JSON on the last stderr line
PROBE = (
    "import json, sys\n"
    "from psdbake.cli import main\n"
    "sys.argv = ['psdbake', *sys.argv[1:]]\n"
    "try:\n    main()\nexcept SystemExit as e:\n    code = e.code\n"
    "print(json.dumps(sorted(sys.modules)), file=sys.stderr)\n"
    "sys.exit(code)\n"
)


def _run(args: list[str], cwd: Path) -> tuple[int, str, str, list[str]]:
    done = subprocess.run(
        [sys.executable, "-c", PROBE, *args], capture_output=True, text=True, cwd=cwd
    )
    *err, modules = done.stderr.splitlines()
    return done.returncode, done.stdout, "\n".join(err), json.loads(modules)


def _both(args: list[str], typer_args: list[str], cwd: Path) -> tuple[tuple, tuple]:
    """(quiet path, typer path) of two command lines: status, stdout, stderr; the quiet
    path imports typer only to report an error."""
    fast = _run(args, cwd)
    typer = _run([*typer_args, "--max-decoded", "auto"], cwd)
    imported = any(m.split(".")[0] == "typer" for m in fast[3])
    assert imported == (fast[0] != 0), "the quiet bake imported typer"
    assert "typer" in {m.split(".")[0] for m in typer[3]}
    return fast[:3], typer[:3]


@pytest.fixture()
def case(tmp_path: Path) -> Path:
    shutil.copytree(ELBOW, tmp_path / "elbow")
    return tmp_path / "elbow"


@pytest.mark.slow
def test_the_quiet_bake_writes_what_typer_writes(case: Path) -> None:
    args = ["bake", "elbow.glb", "elbow.psd.yaml", "-q", "--report"]
    fast, typer = _both(
        [*args, "r1.json", "-o", "fast.glb", "--depfile", "d1"],
        [*args, "r2.json", "-o", "typer.glb", "--depfile", "d2"],
        case,
    )
    assert fast == typer == (0, "", "")
    assert (case / "fast.glb").read_bytes() == (case / "typer.glb").read_bytes()
    assert (case / "d1").read_text().split(":", 1)[1] == (case / "d2").read_text().split(":", 1)[1]
    r1, r2 = (json.loads((case / n).read_text()) for n in ("r1.json", "r2.json"))
    assert r1.keys() == r2.keys()


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ["bake", "missing.glb", "elbow.psd.yaml", "-o", "out.glb", "-q"],  # no input
        ["bake", "elbow.glb", "missing.yaml", "-o", "out.glb", "-q"],  # no spec
        ["bake", "elbow.glb", "elbow.glb", "-o", "out.glb", "-q"],  # not a spec
        ["bake", "elbow.glb", "elbow.psd.yaml", "-o", "elbow.glb", "-q"],  # OUT is IN
        ["bake", "elbow.glb", "elbow.psd.yaml", "-o", "out.txt", "-q"],  # bad suffix
        ["bake", "elbow.glb", "elbow.psd.yaml", "-o", "no/such/dir/out.glb", "-q"],
    ],
)
def test_the_quiet_bake_fails_as_typer_does(case: Path, args: list[str]) -> None:
    fast, typer = _both(args, args, case)
    assert fast == typer
    assert fast[0] != 0 and fast[2].startswith("psdbake: ") and "\n" not in fast[2]

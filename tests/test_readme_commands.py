"""Every command of the README's command table runs, through the installed command, in the
environment ``make demo`` makes (the runtime plus the plots extra), on the demo's own bake.

The table is read from README.md, so a command added there without a case here fails, and
the Makefile's demo install is checked to carry every extra these commands need.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ELBOW = ROOT / "fixtures" / "elbow"
pytestmark = pytest.mark.slow


def _table_commands() -> list[str]:
    """The first word after ``psdbake`` of each row of the README's command table."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Commands", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `psdbake ([^`]+)` \|", section, flags=re.MULTILINE)
    assert rows, "README.md has no command table under '## Commands'"
    return rows


def _cases(tmp: Path) -> dict[str, list[list[str]]]:
    baked = tmp / "elbow_baked.glb"
    manifest = tmp / "jobs.yaml"
    manifest.write_text(
        "jobs:\n"
        f"  - {{input: {ELBOW / 'elbow.glb'}, spec: {ELBOW / 'elbow.psd.yaml'}, "
        f"output: {tmp / 'm.glb'}}}\n",
        encoding="utf-8",
    )
    glb = str(ELBOW / "elbow.glb")
    return {
        "inspect": [["inspect", str(baked)], ["inspect", str(baked), "--json", "--curves"]],
        "init": [["init", glb, "-o", str(tmp / "spec.yaml")]],
        "pose": [["pose", glb, "-o", str(tmp / "p.obj"), "--joint", "lowerarm+=euler:0,0,90"]],
        "bake IN": [
            [
                "bake", glb, str(ELBOW / "elbow.psd.yaml"), "-o", str(baked),
                "--report", str(tmp / "r.json"), "--depfile", str(tmp / "d.d"), "--quiet",
            ]
        ],
        "bake --manifest": [["bake", "--manifest", str(manifest), "-j", "1", "--quiet"]],
        "check": [["check", glb, str(ELBOW / "elbow.psd.yaml")]],
        "schema": [["schema"]],
        "diff": [["diff", glb, glb]],
        "plot": [
            ["plot", str(baked), "-o", str(tmp / "curves.png"), "--report", str(tmp / "r.json")]
        ],
        "preview": [["preview", str(baked), "-o", str(tmp / "page.html"), "--original", glb]],
    }  # fmt: skip


def _key(row: str) -> str:
    words = row.split()
    if words[0] == "bake":
        return "bake --manifest" if "--manifest" in words else "bake IN"
    return words[0]


def test_every_readme_command_runs_after_make_demo(tmp_path: Path) -> None:
    exe = shutil.which("psdbake", path=str(Path(sys.executable).parent))
    assert exe, "psdbake is not installed in this environment"
    cases = _cases(tmp_path)
    rows = [_key(r) for r in _table_commands()]
    assert set(rows) == set(cases), f"README table {sorted(rows)} vs cases {sorted(cases)}"
    # The bake first: the later commands read its output.
    for key in ["bake IN", *[k for k in cases if k != "bake IN"]]:
        for argv in cases[key]:
            run = subprocess.run([exe, *argv], capture_output=True, text=True, check=False)
            assert run.returncode == 0, f"psdbake {' '.join(argv)}: {run.stderr.strip()}"
            assert "Traceback" not in run.stderr
    assert (tmp_path / "curves.png").stat().st_size > 0
    assert (tmp_path / "m.glb").is_file() and (tmp_path / "page.html").is_file()


def test_make_demo_installs_every_extra_the_commands_need() -> None:
    """``plot`` needs matplotlib (the plots extra): the demo environment must carry it."""
    make = (ROOT / "Makefile").read_text(encoding="utf-8")
    stamp = make.split("$(STAMP):", 1)[1].split("\n\n", 1)[0]
    assert "'.[plots]'" in stamp, "make demo does not install the plots extra"


def test_the_demo_bake_warns_only_what_the_readme_explains(tmp_path: Path) -> None:
    """The README and ``make demo`` say the demo's bake warns twice, about the two twist
    examples its bend-only clip never reaches; any other warning is a regression."""
    exe = shutil.which("psdbake", path=str(Path(sys.executable).parent))
    assert exe
    argv = [exe, "bake", str(ELBOW / "elbow.glb"), str(ELBOW / "elbow.psd.yaml")]
    run = subprocess.run([*argv, "-o", str(tmp_path / "o.glb")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    warnings = [line for line in run.stderr.splitlines() if line.startswith("psdbake: warning:")]
    assert len(warnings) == 2, warnings
    assert "'twist_90'" in warnings[0] and "'flex_90_twist_45'" in warnings[1]
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "two warnings on purpose" in readme and "`flex_90_twist_45`" in readme

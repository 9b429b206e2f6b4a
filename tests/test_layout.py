"""The shape of the code base: the tree ARCHITECTURE.md describes is the tree on disk, and
no module or function grows past one screen's worth of reading.

Limits (issue 15): a module in ``psdbake/`` is at most 450 lines, a function at most 80
(docstring included). ARCHITECTURE.md names every module of the package by its path
relative to ``psdbake/`` (``gltf/accessors.py``, ``bake/encode/wpsd.py``), and names no
module that does not exist. Its stage diagram (issue 28) lists the bake's stages in the
order the pipeline runs them, each with a package or module that exists, and names every
sub-package of ``bake/``.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "psdbake"
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 80


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_module_and_function_sizes(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= MAX_MODULE_LINES, f"{path.name} is over {MAX_MODULE_LINES}"
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(ast.parse(text))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_architecture_names_every_module() -> None:
    text = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    on_disk = {
        str(p.relative_to(PACKAGE))
        for p in modules()
        if p.name not in ("__init__.py", "__main__.py")
    }
    # Module paths relative to psdbake/ (`gltf/accessors.py`, `errors.py`); other files
    # the page mentions (tests/..., pyproject.toml) are not modules of the package.
    named = set(re.findall(r"`((?:(?:gltf|rig|psd|bake|app)/(?:[a-z_]+/)*)?[a-z_]+\.py)`", text))
    assert not on_disk - named, f"ARCHITECTURE.md does not describe {sorted(on_disk - named)}"
    assert not named - on_disk, f"ARCHITECTURE.md names missing modules {sorted(named - on_disk)}"


#: the bake's stages in the order the pipeline runs them (issue 28)
STAGES = ["spec", "examples", "solve", "sample", "encode", "targets", "curves", "verify", "write"]


def stage_rows() -> list[tuple[str, str]]:
    """(stage, path) for each row of ARCHITECTURE.md's stage diagram (the ```text block
    under "## bake/: the stages")."""
    text = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    section = text.split("## bake/: the stages", 1)[1]
    diagram = section.split("```text", 1)[1].split("```", 1)[0]
    return re.findall(r"^ ([a-z]+) +((?:bake|psd)/[a-z_/]*(?:\.py)?)\s", diagram, re.MULTILINE)


def test_stage_diagram_is_the_pipeline() -> None:
    rows = stage_rows()
    assert [stage for stage, _ in rows] == STAGES
    for stage, path in rows:
        assert (PACKAGE / path).exists(), f"stage {stage}: {path} does not exist"
    # the pipeline's timer names the same stages (solve, sample, ... in its own calls)
    pipeline = (PACKAGE / "bake" / "pipeline.py").read_text(encoding="utf-8")
    timed = set(re.findall(r'timer\("([a-z]+)"\)', pipeline))
    assert set(STAGES) - {"spec", "write"} <= timed


def test_stage_diagram_names_every_bake_package() -> None:
    text = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    diagram = text.split("## bake/: the stages", 1)[1].split("```text", 1)[1].split("```", 1)[0]
    packages = {
        f"bake/{p.name}/" for p in (PACKAGE / "bake").iterdir() if (p / "__init__.py").exists()
    }
    assert packages, "bake/ has no sub-packages"
    missing = {p for p in packages if p not in diagram}
    assert not missing, f"the stage diagram does not name {sorted(missing)}"


def test_bake_folders_are_small() -> None:
    """No folder of psdbake/ holds over 20% of its Python lines directly, or over 12
    modules (issue 28's goals)."""
    total = sum(len(p.read_text(encoding="utf-8").splitlines()) for p in modules())
    folders: dict[Path, list[Path]] = {}
    for p in modules():
        folders.setdefault(p.parent, []).append(p)
    for folder, files in folders.items():
        lines = sum(len(p.read_text(encoding="utf-8").splitlines()) for p in files)
        name = folder.relative_to(PACKAGE)
        assert lines <= 0.2 * total, f"{name}/ holds {lines} of {total} lines"
        count = sum(1 for p in files if p.name not in ("__init__.py", "__main__.py"))
        assert count <= 12, f"{name}/ holds {count} modules"

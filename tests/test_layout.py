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


BENCH = ROOT / "bench"


def bench_modules() -> list[Path]:
    return sorted(p for p in BENCH.glob("*.py"))


@pytest.mark.parametrize("path", bench_modules(), ids=lambda p: f"bench/{p.name}")
def test_bench_module_and_function_sizes(path: Path) -> None:
    """The same limits for the benchmarks in bench/ (issue 28)."""
    test_module_and_function_sizes(path)


#: calls that check on their own: pytest.raises / warns / fail, and every ``assert*`` helper
#: (``np.testing.assert_allclose``, ``assert_array_equal``, ...)
CHECKING_CALLS = {"raises", "warns", "fail", "deprecated_call"}


def _called(fn: ast.AST) -> set[str]:
    out = set()
    for node in ast.walk(fn):
        if isinstance(node, ast.Call):
            f = node.func
            out.add(
                f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            )
    return out


def _asserting_functions() -> tuple[dict[str, dict[str, ast.AST]], set[tuple[str, str]]]:
    """Every function of tests/*.py by module, and the (module, name) pairs that check
    something: an ``assert``, a checking call, or a call of a function of its own module (or
    imported by name from another tests/ module) that does, to any depth."""
    tests = ROOT / "tests"
    defs: dict[str, dict[str, ast.AST]] = {}
    imports: dict[str, dict[str, tuple[str, str]]] = {}
    for path in sorted(tests.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        defs[path.stem] = {
            n.name: n
            for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)
        }
        imports[path.stem] = {
            a.asname or a.name: (n.module, a.name)
            for n in tree.body
            if isinstance(n, ast.ImportFrom) and n.module and (tests / f"{n.module}.py").is_file()
            for a in n.names
        }
    checks = {
        (m, name)
        for m, fns in defs.items()
        for name, fn in fns.items()
        if any(isinstance(n, ast.Assert) for n in ast.walk(fn))
        or any(c.startswith("assert") or c in CHECKING_CALLS for c in _called(fn))
    }
    grew = True
    while grew:
        grew = False
        for m, fns in defs.items():
            for name, fn in fns.items():
                if (m, name) in checks:
                    continue
                if any((m, c) in checks or imports[m].get(c) in checks for c in _called(fn)):
                    checks.add((m, name))
                    grew = True
    return defs, checks


def test_every_test_asserts() -> None:
    """No test passes by construction for want of a check (issue 28)."""
    defs, checks = _asserting_functions()
    empty = [
        f"{m}.py::{name}"
        for m, fns in defs.items()
        if m.startswith("test_")
        for name in fns
        if name.startswith("test") and (m, name) not in checks
    ]
    assert not empty, f"tests that check nothing: {empty}"


@pytest.mark.parametrize(
    "path", sorted((ROOT / "tests").glob("reference_*.py")), ids=lambda p: p.name
)
def test_frozen_references_import_nothing_from_psdbake(path: Path) -> None:
    """A frozen reference is an oracle only while it does not import what it checks."""
    names = [
        a.name if isinstance(n, ast.Import) else n.module or ""
        for n in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(n, ast.Import | ast.ImportFrom)
        for a in (n.names if isinstance(n, ast.Import) else [n])
    ]
    assert not [m for m in names if m.split(".")[0] == "psdbake"], names

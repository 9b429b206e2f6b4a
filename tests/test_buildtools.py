"""Build-system integration: depfiles (format, content, real make and ninja runs) and
manifests (validation, parallel runs past failures, summary and JSON, exit codes)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import unquote

import pytest
import yaml
from typer.testing import CliRunner

from psdbake.app.buildtools import (
    build_relative,
    depfile_text,
    escape_dep_path,
    load_manifest,
    run_jobs,
    write_depfile,
)
from psdbake.app.cli import app
from psdbake.bake.pipeline import bake_file
from psdbake.errors import InputError
from psdbake.gltf.document import load, save

# Runs the installed command in subprocesses: make test-fast skips this module.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
ELBOW_DIR = ROOT / "fixtures" / "elbow"
PSDBAKE = [sys.executable, "-m", "psdbake"]
runner = CliRunner()


def parse_depfile(text: str) -> dict[str, list[str]]:
    """A small Make/Ninja depfile reader: continuation lines joined, ``\\ ``/``\\#``/``$$``
    unescaped, 2N backslashes before a space or # meaning N backslashes."""
    joined = text.replace("\\\n", " ")
    out: dict[str, list[str]] = {}
    for line in joined.splitlines():
        if not line.strip():
            continue
        words, word, i = [], "", 0
        while i < len(line):
            ch = line[i]
            if ch == "\\":
                j = i
                while j < len(line) and line[j] == "\\":
                    j += 1
                n = j - i
                if j < len(line) and line[j] in " #":
                    word += "\\" * (n // 2)
                    if n % 2:  # escaped special char
                        word += line[j]
                        i = j + 1
                        continue
                    i = j
                    continue
                word += "\\" * n
                i = j
            elif ch == "$" and line[i + 1 : i + 2] == "$":
                word, i = word + "$", i + 2
            elif ch == " ":
                if word:
                    words.append(word)
                word, i = "", i + 1
            else:
                word, i = word + ch, i + 1
        if word:
            words.append(word)
        assert words and words[0].endswith(":"), line
        out[words[0][:-1]] = words[1:]
    return out


# ------------------------------------------------------------------------------ depfiles


@pytest.mark.parametrize(
    ("path", "escaped"),
    [
        ("plain/file.glb", "plain/file.glb"),
        ("my dir/a b.npy", "my\\ dir/a\\ b.npy"),
        ("price$5.yaml", "price$$5.yaml"),
        ("x#1.glb", "x\\#1.glb"),
        ("back\\ slash", "back\\\\\\ slash"),  # backslash before a space is doubled, then escaped
        ("C:\\dir\\f.glb", "C:\\dir\\f.glb"),  # other backslashes are kept
    ],
)
def test_escape_dep_path(path: str, escaped: str) -> None:
    assert escape_dep_path(path) == escaped
    assert parse_depfile(f"t: {escaped}\n") == {"t": [path]}


def test_depfile_rejects_newlines_and_round_trips_odd_names() -> None:
    with pytest.raises(InputError, match="newline"):
        escape_dep_path("a\nb")
    deps = ["a b/c.glb", "$HOME/x.bin", "s#1.npy", "dup.npy", "dup.npy", "t\\ u"]
    text = depfile_text("out dir/o.glb", deps)
    assert parse_depfile(text) == {
        "out dir/o.glb": ["a b/c.glb", "$HOME/x.bin", "s#1.npy", "dup.npy", "t\\ u"]
    }
    assert text.endswith("\n") and text.count("\n") == len(deps)  # one line per dep, deduped


def _weird_case(tmp_path: Path) -> tuple[Path, Path, set[str]]:
    """The elbow fixture as .gltf + .bin + an image, in folders with a space and a $."""
    folder = tmp_path / "my rig $1"
    shutil.copytree(ELBOW_DIR / "sculpts", folder / "sculpt s")
    doc = load(ELBOW_DIR / "elbow.glb")
    (folder / "tex #1.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(16))
    doc.json["images"] = [{"uri": "tex%20%231.png", "mimeType": "image/png"}]
    doc.path = None  # write the image URI as it is (not rebased from the fixture folder)
    src = folder / "el bow.gltf"
    save(doc, src)
    spec_text = (ELBOW_DIR / "elbow.psd.yaml").read_text().replace("sculpts/", "sculpt s/")
    spec = folder / "el bow.psd.yaml"
    spec.write_text(spec_text)
    sculpts = [
        str(folder / "sculpt s" / line.split("sculpt s/")[1].strip())
        for line in spec_text.splitlines()
        if "sculpt: " in line
    ]
    assert len(sculpts) >= 3
    expected = {
        str(src),
        str(folder / unquote(json.loads(src.read_text())["buffers"][0]["uri"])),  # content-named
        str(folder / "tex #1.png"),
        str(spec),
        *sculpts,
    }
    return src, spec, expected


def test_depfile_lists_exactly_the_files_read(tmp_path: Path) -> None:
    src, spec, expected = _weird_case(tmp_path)
    out = tmp_path / "out dir" / "baked $.glb"
    out.parent.mkdir()
    dep = tmp_path / "out dir" / "baked.d"
    result = runner.invoke(
        app, ["bake", str(src), str(spec), "-o", str(out), "--depfile", str(dep), "--quiet"]
    )
    assert result.exit_code == 0, result.output
    parsed = parse_depfile(dep.read_text())
    assert list(parsed) == [str(out)]
    deps = parsed[str(out)]
    assert len(deps) == len(set(deps)) and set(deps) == expected
    assert deps[0] == str(src)  # read order: the glTF first
    assert dep.stat().st_mtime >= out.stat().st_mtime  # written after the output
    assert not [p for p in dep.parent.iterdir() if p.name.endswith(".tmp")]


def test_depfile_not_written_when_the_bake_fails(tmp_path: Path) -> None:
    src, spec, _ = _weird_case(tmp_path)
    spec.write_text(spec.read_text().replace("sculpt s/", "missing/"))
    dep = tmp_path / "x.d"
    result = runner.invoke(
        app,
        [
            "bake",
            str(src),
            str(spec),
            "-o",
            str(tmp_path / "x.glb"),
            "--depfile",
            str(dep),
            "--quiet",
        ],
    )
    assert result.exit_code == 2
    assert not dep.exists() and not (tmp_path / "x.glb").exists()


def test_build_relative(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    inside = str(tmp_path.resolve() / "sculpts" / "a.npy")
    assert build_relative(inside) == os.path.join("sculpts", "a.npy")
    assert build_relative("rel/x.glb") == "rel/x.glb"
    assert build_relative("/elsewhere/x.glb") == "/elsewhere/x.glb"
    sibling = str(tmp_path.resolve()) + "2/x.glb"  # a prefix of the text, not a parent
    assert build_relative(sibling) == sibling


def test_write_depfile_is_atomic_and_replaces(tmp_path: Path) -> None:
    dep = tmp_path / "o.d"
    dep.write_text("stale: old\n")
    write_depfile(dep, "o.glb", ["a.glb"])
    assert parse_depfile(dep.read_text()) == {"o.glb": ["a.glb"]}
    assert [p.name for p in tmp_path.iterdir()] == ["o.d"]


def _build_tree(tmp_path: Path) -> tuple[Path, Path]:
    """elbow.glb + elbow.psd.yaml + sculpts in tmp_path/build; one sculpt has a space."""
    folder = tmp_path / "build"
    shutil.copytree(ELBOW_DIR / "sculpts", folder / "sculpts")
    shutil.copy(ELBOW_DIR / "elbow.glb", folder / "elbow.glb")
    spec = (ELBOW_DIR / "elbow.psd.yaml").read_text()
    first = next(
        line.split("sculpts/")[1].strip()
        for line in spec.splitlines()
        if "sculpt: sculpts/" in line
    )
    spaced = first.replace(".", " copy.", 1)
    (folder / "sculpts" / first).rename(folder / "sculpts" / spaced)
    (folder / "elbow.psd.yaml").write_text(spec.replace(f"sculpts/{first}", f"sculpts/{spaced}"))
    _age_tree(folder)
    return folder, folder / "sculpts" / spaced


def _set_mtime(path: Path, seconds_ago: float) -> None:
    t = time.time() - seconds_ago
    os.utime(path, (t, t))


def _age_tree(folder: Path) -> None:
    """Every input 100 s old, so the build's own writes are clearly newer."""
    for path in folder.rglob("*"):
        _set_mtime(path, 100)


def _edit_after_build(sculpt: Path, out: Path) -> None:
    """The output 50 s old, the sculpt 25 s old: newer than the output, not in the future
    (so the rebuild's output is newer than every input again)."""
    _set_mtime(out, 50)
    _set_mtime(sculpt, 25)


@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
def test_make_rebuilds_when_a_sculpt_changes_and_only_then(tmp_path: Path) -> None:
    folder, sculpt = _build_tree(tmp_path)
    cmd = " ".join(PSDBAKE)
    (folder / "Makefile").write_text(
        "PSDBAKE := " + cmd + "\n"
        "all: elbow.baked.glb\n"
        "%.baked.glb: %.glb %.psd.yaml\n"
        "\t$(PSDBAKE) bake $*.glb $*.psd.yaml -o $@ --depfile $@.d --quiet\n"
        "-include elbow.baked.glb.d\n"
    )
    out = folder / "elbow.baked.glb"

    def make(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["make", "-C", str(folder), *args], capture_output=True, text=True, timeout=120
        )

    assert make().returncode == 0 and out.exists() and (folder / "elbow.baked.glb.d").exists()
    first = out.stat().st_mtime_ns
    assert make("-q").returncode == 0  # up to date: nothing changed
    second = make()
    assert second.returncode == 0 and "psdbake" not in second.stdout
    assert out.stat().st_mtime_ns == first
    _edit_after_build(sculpt, out)  # the sculpt with a space in its name (escaped as "\ ")
    assert make("-q").returncode == 1
    third = make()
    assert third.returncode == 0, third.stderr
    assert "psdbake" in third.stdout and out.stat().st_mtime_ns != first
    assert make("-q").returncode == 0


@pytest.mark.skipif(shutil.which("ninja") is None, reason="ninja not installed")
def test_ninja_rebuilds_when_a_sculpt_changes_and_only_then(tmp_path: Path) -> None:
    folder, sculpt = _build_tree(tmp_path)
    (folder / "build.ninja").write_text(
        "rule psdbake\n"
        f"  command = {' '.join(PSDBAKE)} bake $in -o $out --depfile $out.d --quiet\n"
        "  depfile = $out.d\n"
        "  deps = gcc\n"
        "build elbow.baked.glb: psdbake elbow.glb elbow.psd.yaml\n"
    )

    def ninja() -> str:
        proc = subprocess.run(
            ["ninja", "-C", str(folder)], capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return proc.stdout

    assert "no work to do" not in ninja()
    out = folder / "elbow.baked.glb"
    assert out.exists()
    assert "no work to do" in ninja()
    _edit_after_build(sculpt, out)
    assert "no work to do" not in ninja()
    assert "no work to do" in ninja()
    deps = subprocess.run(
        ["ninja", "-C", str(folder), "-t", "deps"], capture_output=True, text=True, check=True
    ).stdout
    assert f"    {sculpt.relative_to(folder)}\n" in deps  # relative to the build folder


# ----------------------------------------------------------------------------- manifests


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[]", "non-empty list"),
        ("jobs: 3", "non-empty list"),
        ("{jobz: []}", "unknown manifest member"),
        ("- {input: a.glb, spec: s.yaml}", "jobs[0].output: missing"),
        ("- {input: a.glb, spec: s.yaml, output: o.glb, colour: red}", "jobs[0]: unknown field"),
        ("- {input: a.glb, spec: 3, output: o.glb}", "jobs[0].spec: must be a path"),
        ("- [a.glb]", "jobs[0]: a job is a mapping"),
        (
            "- {input: a.glb, spec: s.yaml, output: o.glb}\n"
            "- {input: b.glb, spec: s.yaml, output: ./o.glb}",
            "jobs[1].output",
        ),
        ("jobs: [\n  {input: a", "not valid YAML at line"),
    ],
)
def test_invalid_manifests_name_the_problem(tmp_path: Path, text: str, needle: str) -> None:
    manifest = tmp_path / "m.yaml"
    manifest.write_text(text)
    with pytest.raises(InputError) as info:
        load_manifest(manifest)
    assert needle in str(info.value) and str(manifest) in str(info.value)


def test_invalid_manifest_exits_2(tmp_path: Path) -> None:
    manifest = tmp_path / "m.yaml"
    manifest.write_text("- {input: a.glb}\n")
    result = runner.invoke(app, ["bake", "--manifest", str(manifest)])
    assert result.exit_code == 2 and "jobs[0].spec: missing" in result.stderr
    missing = runner.invoke(app, ["bake", "--manifest", str(tmp_path / "nope.yaml")])
    assert missing.exit_code == 2 and "manifest not found" in missing.stderr


@pytest.mark.parametrize(
    "args",
    [
        ["bake", "in.glb"],
        ["bake", "in.glb", "spec.yaml"],
        ["bake", "--manifest", "m.yaml", "-o", "x.glb"],
        ["bake", "--manifest", "m.yaml", "in.glb"],
        ["bake", "--manifest", "m.yaml", "--depfile", "x.d"],
    ],
)
def test_bake_usage_errors_exit_2(args: list[str]) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    assert result.stderr.startswith("psdbake: bake: ") and len(result.stderr.splitlines()) == 1


def _manifest_case(tmp_path: Path) -> Path:
    rig = tmp_path / "rig"
    shutil.copytree(ELBOW_DIR, rig)
    bad = (rig / "elbow.psd.yaml").read_text().replace("sculpts/", "nowhere/", 1)
    (rig / "broken.yaml").write_text(bad)
    (tmp_path / "out").mkdir()
    jobs = {
        "jobs": [
            {
                "input": "rig/elbow.glb",
                "spec": "rig/elbow.psd.yaml",
                "output": "out/psd.glb",
                "report": "out/psd.json",
                "depfile": "out/psd.glb.d",
            },
            {
                "input": "rig/elbow.glb",
                "spec": "rig/broken.yaml",
                "output": "out/broken.glb",
                "name": "broken",
            },
            {"input": "rig/elbow.glb", "spec": "rig/elbow.wpsd.yaml", "output": "out/wpsd.glb"},
        ]
    }
    manifest = tmp_path / "m.yaml"
    manifest.write_text(yaml.safe_dump(jobs))
    return manifest


def test_manifest_paths_are_relative_to_the_manifest(tmp_path: Path) -> None:
    manifest = _manifest_case(tmp_path)
    jobs = load_manifest(manifest)
    assert [j.name for j in jobs] == ["out/psd.glb", "broken", "out/wpsd.glb"]
    assert jobs[0].input == tmp_path / "rig" / "elbow.glb"
    assert jobs[0].depfile == tmp_path / "out" / "psd.glb.d" and jobs[1].report is None


def test_manifest_runs_in_parallel_past_a_failure(tmp_path: Path) -> None:
    """-j 2 in worker processes: exit 1, the good jobs written (same bytes as a direct bake),
    the failed one not, per-job report and depfile, JSON results in manifest order."""
    manifest = _manifest_case(tmp_path)
    proc = subprocess.run(
        [*PSDBAKE, "bake", "--manifest", str(manifest), "-j", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 1, proc.stderr
    data = json.loads(proc.stdout)
    assert data["psdbake_manifest_results"] == 1 and data["ok"] is False
    assert data["failed"] == 1
    assert [j["status"] for j in data["jobs"]] == ["ok", "failed", "ok"]
    assert [j["exit_code"] for j in data["jobs"]] == [0, 2, 0]
    assert "nowhere" in data["jobs"][1]["message"]
    assert "broken" in proc.stderr and "nowhere" in proc.stderr
    out = tmp_path / "out"
    assert not (out / "broken.glb").exists()
    assert json.loads((out / "psd.json").read_text())["psdbake_report"] == 1
    deps = parse_depfile((out / "psd.glb.d").read_text())[str(out / "psd.glb")]
    assert str(tmp_path / "rig" / "elbow.psd.yaml") in deps
    rig = tmp_path / "rig"
    for spec, name in (("elbow.psd.yaml", "psd.glb"), ("elbow.wpsd.yaml", "wpsd.glb")):
        direct = tmp_path / f"direct_{name}"
        bake_file(rig / "elbow.glb", rig / spec, direct)
        assert direct.read_bytes() == (out / name).read_bytes(), name


def test_manifest_summary_table_in_process(tmp_path: Path) -> None:
    manifest = _manifest_case(tmp_path)
    result = runner.invoke(
        app, ["bake", "--manifest", str(manifest), "-j", "1"], terminal_width=200
    )
    assert result.exit_code == 1
    table = result.stdout
    assert "3 jobs, 1 failed" in table
    for header in ("job", "status", "seconds", "message"):
        assert header in table
    rows = [line for line in table.splitlines() if "out/" in line or "broken" in line]
    assert any("broken" in r and "failed (exit 2)" in r for r in rows)
    assert sum(" ok " in r for r in rows) == 2


def test_run_jobs_keeps_order_and_reports_each(tmp_path: Path) -> None:
    manifest = _manifest_case(tmp_path)
    seen: list[str] = []
    results = run_jobs(load_manifest(manifest), 1, on_done=lambda r: seen.append(r.name))
    assert [r.name for r in results] == seen == ["out/psd.glb", "broken", "out/wpsd.glb"]
    assert [r.ok for r in results] == [True, False, True]
    assert all(r.seconds > 0 for r in results)
    with pytest.raises(InputError):
        run_jobs(load_manifest(manifest), 0)

"""The input checks of issue 27, through the installed command: wrong angles and units, weak
correctives, ``--strict``, welded sculpts, one figure for a curve's peak, and ``check``
agreeing with ``bake`` on every bad input.

The rig for the angle cases is ``fixtures/leg/leg.glb`` (``fixtures/leg.py``): the knee
``node_5`` bends about world X; a sculpt made at one angle and declared at another must fail.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
LEG = ROOT / "fixtures" / "leg" / "leg.glb"
ELBOW = ROOT / "fixtures" / "elbow"
MORPHS = ROOT / "fixtures" / "morphs"
EXE = Path(sys.executable).parent / "psdbake"
KNEE = np.array([0.15, 0.5, 0.0])  # fixtures/leg.py WORLD[3]
BULGE = 0.002  # the intended corrective of the knee task (model units)

pytestmark = pytest.mark.slow


def run(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(EXE), *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def one_line(result: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    assert result.returncode == code, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr
    lines = [ln for ln in result.stderr.strip().splitlines() if ln]
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def warnings_of(result: subprocess.CompletedProcess) -> list[str]:
    return [ln for ln in result.stderr.splitlines() if ln.startswith("psdbake: warning:")]


def knee_sculpt(folder: Path, degrees: float, name: str) -> Path:
    """The leg posed with the knee at ``degrees`` about its hinge, with a BULGE push
    (along +z) of the vertices within 0.12 of the knee: a sculpt made at that angle."""
    out = folder / "sculpts" / f"{name}.npy"
    out.parent.mkdir(exist_ok=True)
    result = run("pose", LEG, "-o", out, "--joint", f"node_5+=bend:{degrees:g}")
    assert result.returncode == 0, result.stderr
    posed = np.load(out).astype(np.float64)
    near = np.linalg.norm(posed - KNEE, axis=1) < 0.12
    posed[near, 2] += BULGE
    np.save(out, posed.astype(np.float32))
    return out


def leg_spec(folder: Path, rotation: str, sculpt: str, extra: str = "", controls=("node_5",)):
    spec = folder / "leg.yaml"
    lines = ["psdbake: 1", "mesh: mesh_0", "solver:", "  method: psd", "controls:"]
    lines += [f"  - joint: {c}" for c in controls]
    lines += [
        "examples:",
        "  - name: knee",
        f'    pose: {{joints: {{node_5: {{relative: "{rotation}"}}}}}}',
        f"    sculpt: sculpts/{sculpt}.npy",
        "output:",
        "  tolerance: auto",
    ]
    spec.write_text("\n".join(lines) + "\n" + extra)
    return spec


# ----------------------------------------------------------------------------- item 4
def test_sculpt_made_at_60_for_a_90_pose_fails_naming_60(tmp_path: Path) -> None:
    knee_sculpt(tmp_path, 60, "k60")
    spec = leg_spec(tmp_path, "bend:90", "k60")
    for command in ("check", "bake"):
        args = [command, LEG, spec] + (["-o", tmp_path / "o.glb"] if command == "bake" else [])
        line = one_line(run(*args), 2, f"{spec}:", "example 'knee'", "node_5 at 60°", "90°")
    assert not (tmp_path / "o.glb").exists()
    assert "radians" not in line
    # the same sculpt declared at its own angle bakes, to the intended bulge
    ok = leg_spec(tmp_path, "bend:60", "k60")
    assert run("bake", LEG, ok, "-o", tmp_path / "o.glb", "--quiet").returncode == 0


def test_radians_in_an_axis_form_fail_with_the_unit_hint(tmp_path: Path) -> None:
    knee_sculpt(tmp_path, 90, "k90")
    axis = "-0.230278,0.951433,0.204323"  # the knee's hinge, as inspect prints it
    spec = leg_spec(tmp_path, f"axis:{axis},{math.pi / 2:.4f}", "k90")
    line = one_line(run("check", LEG, spec), 2, "node_5 at 90°", "looks like radians")
    assert "1.571 rad = 90°" in line


def test_radians_hints_are_warnings_strict_makes_them_fail(tmp_path: Path) -> None:
    """A small angle with a sculpt that fits it (no better angle) still gets the hint; and
    sigma in degrees where radians are meant."""
    knee_sculpt(tmp_path, 3, "k3")
    spec = leg_spec(tmp_path, "bend:3", "k3", extra="")
    text = spec.read_text().replace("  method: psd\n", "  method: psd\n  sigma: 45\n")
    spec.write_text(text)
    result = run(
        "bake", LEG, spec, "-o", tmp_path / "o.glb"
    )  # warnings on stderr (--quiet hides them)
    assert result.returncode == 0, result.stderr
    warned = warnings_of(result)
    assert any("turns node_5 only 3°" in w and "3 radians would be 172°" in w for w in warned)
    assert any("solver.sigma: sigma 45 is beyond" in w and "45° is 0.785" in w for w in warned)
    (tmp_path / "o.glb").unlink()
    strict = run("bake", LEG, spec, "-o", tmp_path / "o.glb", "--strict")
    one_line(strict, 2, "strict (--strict)", "only 3°", "more warning")
    assert not (tmp_path / "o.glb").exists()
    spec.write_text(spec.read_text() + "  strict: true\n")
    one_line(run("check", LEG, spec), 2, "strict (output.strict)")


# ----------------------------------------------------------------------------- item 3
def test_weak_corrective_names_the_controls_that_dilute_it(tmp_path: Path) -> None:
    knee_sculpt(tmp_path, 90, "k90")
    controls = ("node_5", "node_4", "node_7", "node_3")
    spec = leg_spec(tmp_path, "bend:90", "k90", controls=controls)
    # a narrow kernel, so that the two moving controls the pose leaves at rest dilute it
    spec.write_text(spec.read_text().replace("  method: psd\n", "  method: psd\n  sigma: 0.1\n"))
    report = tmp_path / "r.json"
    result = run("bake", LEG, spec, "-o", tmp_path / "o.glb", "--report", report)
    assert result.returncode == 0, result.stderr
    (weak,) = [w for w in warnings_of(result) if "peaks at a weight of" in w]
    peak = float(re.search(r"peaks at a weight of ([0-9.e+-]+)", weak)[1])
    curves = json.loads(run("inspect", tmp_path / "o.glb", "--curves", "--json").stdout)
    # the figure is the one the file's curve reaches (its keys keep the peak here)
    assert peak < 0.1 and peak == pytest.approx(curves["curves"][0]["max"], rel=1e-3)
    # node_3 does not move in the clip: it dilutes nothing and is not named
    assert "the controls node_7, node_4, which its pose leaves at rest" in weak
    assert "(node_5)" in weak
    # the same example with its one control plays fully: no warning
    alone = leg_spec(tmp_path, "bend:90", "k90")
    result = run("bake", LEG, alone, "-o", tmp_path / "o1.glb")
    assert result.returncode == 0 and not any("peaks at" in w for w in warnings_of(result))


# ----------------------------------------------------------------------------- item 8
def test_summary_and_inspect_curves_report_the_same_peak(tmp_path: Path) -> None:
    out, report = tmp_path / "e.glb", tmp_path / "r.json"
    result = run(
        "bake", ELBOW / "elbow.glb", ELBOW / "elbow.psd.yaml", "-o", out, "--report", report
    )
    assert result.returncode == 0, result.stderr
    (clip,) = json.loads(report.read_text())["clips"]
    rows = json.loads(run("inspect", out, "--curves", "--json").stdout)["curves"]
    assert clip["weight_range"] == [min(r["min"] for r in rows), max(r["max"] for r in rows)]
    lo, hi = clip["weight_range"]
    assert f"[{lo:.3g}, {hi:.3g}]" in result.stdout


def _obj(path: Path, positions: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in positions]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def test_weld_that_keeps_copies_is_matched_through_the_faces(tmp_path: Path) -> None:
    """A re-export that merges coincident vertices but keeps some copies apart (more
    vertices than distinct positions, as trimesh does for differing normals) is matched."""
    shutil.copytree(MORPHS, tmp_path / "m")
    folder = tmp_path / "m"
    sys.path.insert(0, str(ROOT))
    from psdbake.gltf.document import load
    from psdbake.rig.mesh import read_mesh

    mesh = read_mesh(load(folder / "morphs.glb"), 0)
    sculpt = np.load(folder / "sculpts" / "bend_90.npy").astype(np.float64)
    _, first, group = np.unique(mesh.positions, axis=0, return_index=True, return_inverse=True)
    group = group.reshape(-1)
    dup = np.flatnonzero(np.bincount(group)[group] > 1)
    keep = np.zeros(mesh.vertex_count, bool)
    keep[first] = True
    keep[dup[-1]] = True  # one copy kept apart: vertices = distinct positions + 1
    # each dropped vertex becomes the kept vertex of its group (the first copy)
    survivor = np.where(keep, np.arange(mesh.vertex_count), first[group])
    index = np.cumsum(keep) - 1
    welded = sculpt[keep]
    _obj(folder / "sculpts" / "bend_90.obj", welded, index[survivor[mesh.triangles]])
    spec = folder / "morphs.psd.yaml"
    spec.write_text(spec.read_text().replace("sculpts/bend_90.npy", "sculpts/bend_90.obj"))
    assert len(welded) == len(first) + 1 < mesh.vertex_count
    result = run("check", folder / "morphs.glb", spec)
    assert result.returncode == 0, result.stderr
    assert any(
        f"is welded ({len(welded)} vertices for the mesh's {mesh.vertex_count})" in w
        for w in warnings_of(result)
    )
    # a "weld" that merges two different positions is refused
    bad = index[survivor[mesh.triangles]].copy()
    bad[bad == 0] = 1
    _obj(folder / "sculpts" / "bend_90.obj", welded, bad)
    one_line(run("check", folder / "morphs.glb", spec), 2, "bend_90.obj", "vertices")


# ----------------------------------------------------------------------------- item 6
#: the elbow spec's examples replaced by one whose sculpt is the posed mesh itself
ONLY_POSED = (
    "  - name: flex_45\n"
    "    pose: {joints: {lowerarm: {euler_deg: [0, 0, 45], order: XYZ}}}\n"
    "    sculpt: sculpts/posed.npy\n"
    "output:\n"
    "  tolerance: auto\n"
)


def _bad_cases(folder: Path) -> dict[str, Path]:
    """Bad inputs, one spec each (the elbow's, edited): every kind the suite's bad-input
    tests use (tests/test_bake_errors.py, tests/test_authoring.py) and this issue's."""
    base = (ELBOW / "elbow.psd.yaml").read_text()
    shutil.copytree(ELBOW / "sculpts", folder / "sculpts")
    edits = {
        "mesh": ("mesh: Arm", "mesh: Body"),
        "joint": ("  - joint: lowerarm", "  - joint: elbow_L"),
        "clip": ("  animations: all", "  animations: [Walk]"),
        "kernel": ("  kernel: wendland", "  kernel: gauss"),
        "polynomial": ("  kernel: wendland", "  kernel: thin_plate"),
        "sculpt-missing": ("sculpts/flex_45.npy", "sculpts/missing.npy"),
        "sculpt-count": ("sculpts/flex_45.npy", "sculpts/short.npy"),
        "sculpt-nan": ("sculpts/flex_45.npy", "sculpts/nan.npy"),
        "nothing-to-bake": (base[base.index("  - name: flex_45"):], ONLY_POSED),
        "wrong-angle": ("sculpts/flex_45.npy", "sculpts/flex_90.npy"),
        "bend-unmoved": (
            "{joints: {lowerarm: {euler_deg: [0, 0, 45], order: XYZ}}}",
            '{joints: {upperarm: "bend:45"}}',
        ),
        "weak-strict": ("  tolerance: auto", "  tolerance: auto\n  strict: true"),
        "yaml": ("psdbake: 1", "psdbake: 1\n  bad: [indent"),
    }  # fmt: skip
    np.save(folder / "sculpts" / "short.npy", np.zeros((10, 3), np.float32))
    nan = np.load(ELBOW / "sculpts" / "flex_45.npy")
    nan[5, 1] = np.nan
    np.save(folder / "sculpts" / "nan.npy", nan)
    posed = folder / "sculpts" / "posed.npy"
    run("pose", ELBOW / "elbow.glb", "-o", posed, "--joint", "lowerarm=euler:0,0,45")
    out = {}
    for name, (old, new) in edits.items():
        assert old in base, (name, old)
        spec = folder / f"{name}.yaml"
        spec.write_text(base.replace(old, new, 1))
        out[name] = spec
    return out


def test_check_and_bake_agree_on_every_bad_input(tmp_path: Path) -> None:
    cases = _bad_cases(tmp_path)
    for name, spec in cases.items():
        checked = run("check", ELBOW / "elbow.glb", spec)
        baked = run("bake", ELBOW / "elbow.glb", spec, "-o", tmp_path / "o.glb", "--quiet")
        assert checked.returncode == baked.returncode == 2, (name, checked.stderr, baked.stderr)
        assert checked.stderr.splitlines()[-1] == baked.stderr.splitlines()[-1], name
        assert not (tmp_path / "o.glb").exists(), name


# ----------------------------------------------------------------------------- item 2, 5
def test_spec_rig_forms_pose_what_pose_poses(tmp_path: Path) -> None:
    """``bend:90`` and ``world_axis:1,0,0,90`` in a spec resolve to the rotation the sculpt
    was posed at (``pose --joint node_5+=bend:90``): a wrong resolution would fail the angle
    check. A notes-only re-bake passes ``--strict``."""
    knee_sculpt(tmp_path, 90, "k90")
    for form in ("bend:90", "world_axis:1,0,0,90"):
        result = run("check", LEG, leg_spec(tmp_path, form, "k90"))
        assert result.returncode == 0, (form, result.stderr)
        assert warnings_of(result) == [], form
    spec = leg_spec(tmp_path, "bend:90", "k90")
    first, again = tmp_path / "a.glb", tmp_path / "b.glb"
    assert run("bake", LEG, spec, "-o", first, "--quiet", "--strict").returncode == 0
    result = run("bake", first, spec, "-o", again, "--strict")
    assert result.returncode == 0, result.stderr
    assert any("replaced the previous psdbake bake" in w for w in warnings_of(result))


def test_sculpt_path_from_the_working_folder_names_the_rule_and_the_fix(tmp_path: Path) -> None:
    (tmp_path / "specs").mkdir()
    knee_sculpt(tmp_path, 90, "k90")  # tmp/sculpts/k90.npy, the spec in tmp/specs/
    spec = leg_spec(tmp_path, "bend:90", "k90")
    moved = tmp_path / "specs" / "leg.yaml"
    spec.rename(moved)
    line = one_line(run("check", LEG, Path("specs") / "leg.yaml", cwd=tmp_path), 2)
    assert "specs/leg.yaml:10: examples[0].sculpt:" in line  # the sculpt line
    assert "relative to the spec's folder" in line
    assert "write sculpt: ../sculpts/k90.npy" in line

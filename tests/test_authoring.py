"""Authoring mistakes, through the installed ``psdbake`` command as a user runs it (issue 12).

Every failure case checks the exit code, a single stderr line naming the file (and, for spec
problems, the line) and the fix, and that nothing was written.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import require_samples

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow"
EXE = Path(sys.executable).parent / "psdbake"


def sample(name: str) -> Path:
    """A Khronos sample's .glb (tests calling this are marked ``samples``)."""
    return require_samples() / name / "glTF-Binary" / f"{name}.glb"


def run(*args: str | Path, cwd: Path | None = None, umask: int | None = None):
    def preexec() -> None:
        if umask is not None:
            os.umask(umask)

    return subprocess.run(
        [str(EXE), *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        preexec_fn=preexec if umask is not None else None,
        check=False,
    )


def one_line(result, code: int, *needles: str) -> str:
    assert result.returncode == code, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr
    lines = [ln for ln in result.stderr.strip().splitlines() if ln]
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def warnings_of(result) -> list[str]:
    return [ln for ln in result.stderr.splitlines() if ln.startswith("psdbake: warning:")]


def obj_positions(path: Path) -> np.ndarray:
    rows = [ln.split()[1:4] for ln in path.read_text().splitlines() if ln.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)


def write_obj_positions(path: Path, positions: np.ndarray, source: Path | None = None) -> None:
    """``source``'s OBJ (faces, UVs, normals) with its ``v`` lines replaced."""
    lines = (source or path).read_text().splitlines()
    it = iter(positions)
    out = [
        "v {:.9g} {:.9g} {:.9g}".format(*next(it)) if ln.startswith("v ") else ln for ln in lines
    ]
    path.write_text("\n".join(out) + "\n")


@pytest.fixture
def elbow(tmp_path: Path) -> Path:
    shutil.copytree(ELBOW, tmp_path / "elbow")
    return tmp_path / "elbow"


def spec_with(folder: Path, name: str, replace: dict[str, str], base: str = "elbow.psd.yaml"):
    text = (folder / base).read_text()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    (folder / name).write_text(text)
    return folder / name


def line_of(path: Path, needle: str) -> int:
    return next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if needle in ln)


# ------------------------------------------------------------------------- pose syntax
@pytest.mark.samples
def test_relative_joint_rotation_composes_onto_rest(tmp_path: Path) -> None:
    figure = sample("RiggedFigure")
    rest = tmp_path / "rest.npy"
    assert run("pose", figure, "-o", rest).returncode == 0
    for arg, moves in (("arm_joint_L_2+=identity", False), ("arm_joint_L_2=identity", True)):
        out = tmp_path / "p.npy"
        result = run("pose", figure, "-o", out, "--joint", arg)
        assert result.returncode == 0, result.stderr
        moved = np.linalg.norm(np.load(out) - np.load(rest), axis=1).max()
        # absolute identity throws the forearm off (0.21 units in the issue); relative
        # identity is the rest pose to float32 storage
        assert (moved > 0.1) if moves else (moved < 1e-6), (arg, moved)


def test_pose_prints_a_spec_snippet_that_check_accepts(elbow: Path) -> None:
    obj = elbow / "sculpts" / "bend.obj"
    result = run("pose", elbow / "elbow.glb", "-o", obj, "--joint", "lowerarm+=euler:0,0,60")
    assert result.returncode == 0, result.stderr
    snippet = next(ln for ln in result.stdout.splitlines() if "pose: {" in ln)
    pose = snippet[snippet.index("pose: {") :]
    assert pose == 'pose: {joints: {lowerarm: {relative: "euler:0,0,60"}}}'
    spec = elbow / "s.yaml"
    spec.write_text(
        "psdbake: 1\nmesh: Arm\ncontrols:\n  - joint: lowerarm\nexamples:\n"
        f"  - name: bend\n    {pose}\n    sculpt: sculpts/bend.obj\n"
        '  - name: text_form\n    pose: {joints: {lowerarm: "euler:0,0,90"}}\n'
        "    sculpt: sculpts/flex_90.npy\n"
    )
    result = run("check", elbow / "elbow.glb", spec)
    assert result.returncode == 0, result.stderr


@pytest.mark.samples
def test_obj_export_has_uvs_and_normals(tmp_path: Path) -> None:
    man = sample("CesiumMan")
    out = tmp_path / "m.obj"
    assert run("pose", man, "-o", out).returncode == 0
    lines = out.read_text().splitlines()
    vt = np.array([ln.split()[1:] for ln in lines if ln.startswith("vt ")], dtype=float)
    vn = [ln for ln in lines if ln.startswith("vn ")]
    faces = [ln for ln in lines if ln.startswith("f ")]
    assert len(vt) == len(vn) == 3273
    assert faces[0].split()[1].count("/") == 2 and "//" not in faces[0]
    sys.path.insert(0, str(ROOT))
    from psdbake.gltf.accessors import read_accessor
    from psdbake.gltf.document import load

    doc = load(man)
    uv = read_accessor(doc, doc.json["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"])
    np.testing.assert_allclose(vt, np.column_stack([uv[:, 0], 1 - uv[:, 1]]), atol=1e-6)


# ------------------------------------------------------------------------ spec mistakes
@pytest.mark.parametrize(
    ("name", "text", "line", "needles"),
    [
        (
            "typo",
            "psdbake: 1\nmesh: Arm\ncontols:\n  - joint: lowerarm\nexamples: []\n",
            3,
            ["contols: unknown field", "did you mean 'controls'?"],
        ),
        (
            "duplicate_name",
            "psdbake: 1\nmesh: Arm\nexamples:\n  - name: a\n    pose: {}\n    sculpt: x.npy\n"
            "  - name: a\n    pose: {}\n    sculpt: y.npy\n",
            7,
            ["examples[1].name", "'a' is already used by examples[0]"],
        ),
        (
            "duplicate_key",
            "psdbake: 1\nmesh: Arm\nmesh: Other\nexamples: []\n",
            3,
            ["'mesh' appears twice", "first at line 2"],
        ),
        (
            "bad_text_rotation",
            "psdbake: 1\nmesh: Arm\nexamples:\n  - name: a\n"
            '    pose: {joints: {lowerarm: "euler:0,90"}}\n    sculpt: x.npy\n',
            5,
            ["joints.lowerarm", "expected 3 numbers", "euler:X,Y,Z"],
        ),
    ],
)
def test_spec_mistakes_name_their_line(
    elbow: Path, name: str, text: str, line: int, needles: list[str]
) -> None:
    spec = elbow / f"{name}.yaml"
    spec.write_text(text)
    one_line(run("check", elbow / "elbow.glb", spec), 2, f"{spec}:{line}:", *needles)


def test_alias_bomb_exits_2(elbow: Path) -> None:
    levels = ['  a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    levels += [f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    spec = elbow / "bomb.yaml"
    spec.write_text("psdbake: 1\nmesh: Arm\njunk:\n" + "\n".join(levels) + "\nexamples: []\n")
    # 9 levels of 9 aliases: 387 million values if expanded (30 s+ and 1.7 GB before)
    one_line(run("check", elbow / "elbow.glb", spec), 2, f"{spec}:", "alias", "write the values")


@pytest.mark.samples
def test_not_found_names_suggest_the_right_one(elbow: Path) -> None:
    figure = sample("RiggedFigure")
    result = run("pose", figure, "-o", elbow / "x.obj", "--joint", "arm_joint_l_2+=identity")
    one_line(result, 2, "node 'arm_joint_l_2' not found; did you mean 'arm_joint_L_2'?")
    assert not (elbow / "x.obj").exists()
    spec = spec_with(
        elbow, "anim.yaml", {"output:\n  animations: all": "output:\n  animations: [flex]"}
    )
    one_line(run("check", elbow / "elbow.glb", spec), 2, "did you mean 'Flex'?")


def test_example_posing_a_non_control_names_it(elbow: Path) -> None:
    spec = spec_with(
        elbow,
        "loose.yaml",
        {
            "{joints: {lowerarm: {euler_deg: [0, 0, 45], order: XYZ}}}": "{joints: {upperarm: "
            '{relative: "euler:0,0,30"}}}'
        },
    )
    line = line_of(spec, "upperarm: {relative")
    one_line(
        run("bake", elbow / "elbow.glb", spec, "-o", elbow / "o.glb"),
        2,
        f"{spec}:{line}:",
        "example 'flex_45' poses 'upperarm', which is not a control",
        "add '- joint: upperarm' to controls",
    )
    assert not (elbow / "o.glb").exists()


def test_debug_after_the_command(elbow: Path) -> None:
    result = run("check", elbow / "elbow.glb", elbow / "missing.yaml", "--debug")
    assert result.returncode == 2 and "Traceback" in result.stderr


# ------------------------------------------------------------------------ sculpt checks
def _elbow_obj(elbow: Path, name: str, positions: np.ndarray) -> Path:
    """An OBJ as psdbake pose writes it (faces, normals) holding ``positions``."""
    template = elbow / "template.obj"
    if not template.exists():
        assert run("pose", elbow / "elbow.glb", "-o", template).returncode == 0
    out = elbow / "sculpts" / name
    write_obj_positions(out, positions, template)
    return out


def test_reordered_obj_fails_naming_the_example(elbow: Path) -> None:
    flex = np.load(elbow / "sculpts" / "flex_90.npy")
    perm = np.random.default_rng(0).permutation(len(flex))
    obj = _elbow_obj(elbow, "flex_90.obj", flex[perm])
    new_index = np.argsort(perm)  # a tool that reorders vertices rewrites its faces to match
    lines = [
        "f " + " ".join(str(new_index[int(c.split("/")[0]) - 1] + 1) for c in ln.split()[1:])
        if ln.startswith("f ")
        else ln
        for ln in obj.read_text().splitlines()
    ]
    obj.write_text("\n".join(lines) + "\n")
    spec = spec_with(elbow, "s.yaml", {"sculpts/flex_90.npy": "sculpts/flex_90.obj"})
    line = line_of(spec, "sculpts/flex_90.obj")
    one_line(
        run("bake", elbow / "elbow.glb", spec, "-o", elbow / "o.glb"),
        2,
        f"{spec}:{line}: examples[1].sculpt",
        "flex_90.obj: its faces do not match the mesh's triangles",
        "reordered",
    )
    assert not (elbow / "o.glb").exists()
    _elbow_obj(elbow, "flex_90.obj", flex)  # the same file in order passes
    assert run("check", elbow / "elbow.glb", spec).returncode == 0


@pytest.mark.parametrize(
    ("transform", "needle"),
    [
        (lambda p: p * 1e6, "scaled by 1e+06"),
        (lambda p: p * 100, "scaled by 100 (centimetres against metres?)"),
        (lambda p: np.column_stack([p[:, 0], -p[:, 2], p[:, 1]]), "(Y-up against Z-up)"),
        (lambda p: p + [0.0, 0.5, 0.0], "moved by (0, 0.5, 0)"),
    ],
    ids=["1e6", "cm", "z-up", "offset"],
)
def test_units_and_axes_are_named(elbow: Path, transform, needle: str) -> None:
    flex = np.load(elbow / "sculpts" / "flex_90.npy").astype(np.float64)
    np.save(elbow / "sculpts" / "bad.npy", transform(flex))
    spec = spec_with(elbow, "s.yaml", {"sculpts/flex_90.npy": "sculpts/bad.npy"})
    line = line_of(spec, "sculpts/bad.npy")
    one_line(
        run("bake", elbow / "elbow.glb", spec, "-o", elbow / "o.glb", "--report", elbow / "r.json"),
        2,
        f"{spec}:{line}: examples[1].sculpt",
        needle,
        "export it in the glTF's units and axes",
    )
    assert not (elbow / "o.glb").exists() and not (elbow / "r.json").exists()


def test_rest_sculpt_for_a_bent_example_fails(elbow: Path) -> None:
    # the rest pose is the example's own rotation at 0°: another angle, an error (issue 27)
    assert run("pose", elbow / "elbow.glb", "-o", elbow / "sculpts" / "rest.npy").returncode == 0
    spec = spec_with(elbow, "s.yaml", {"sculpts/flex_90.npy": "sculpts/rest.npy"})
    result = run("check", elbow / "elbow.glb", spec)
    where = f"{spec}:{line_of(spec, 'name: flex_90') + 1}: examples[1].pose"  # its pose line
    one_line(result, 2, where, "example 'flex_90'", "lowerarm at 0°", "not at its pose's 90°")
    clean = run("check", elbow / "elbow.glb", elbow / "elbow.psd.yaml")
    assert not [w for w in warnings_of(clean) if "sculpt" in w]


def test_intrinsic_euler_sculpts_are_warned(tmp_path: Path) -> None:
    """Sculpts posed with the intrinsic reading of the spec's Euler angles (3-bone chain)."""
    sys.path.insert(0, str(ROOT))
    from scipy.spatial.transform import Rotation

    from fixtures.chain import BONES, ChainCase, write_case
    from fixtures.truth import load_rig, truth_pose
    from psdbake.rig.skeleton import find_node

    out = write_case(tmp_path, ChainCase(vertices=2_010, examples=4))
    rig = load_rig(out["glb"])
    nodes = [find_node(rig.skeleton, b) for b in BONES]
    angles = np.random.default_rng(5).uniform(-60, 60, size=(4, 3, 3))
    lines = ["psdbake: 1", "mesh: Chain", "controls:", *[f"  - joint: {b}" for b in BONES]]
    lines.append("examples:")
    for k in range(4):
        pose = rig.skeleton.rest_pose()
        for node, a in zip(nodes, angles[k], strict=True):
            pose = pose.with_rotation(node, Rotation.from_euler("XYZ", a, degrees=True).as_quat())
        np.save(tmp_path / f"in_{k}.npy", truth_pose(rig, pose))
        joints = ", ".join(
            f'{b}: "euler:{a[0]:.4f},{a[1]:.4f},{a[2]:.4f}"'
            for b, a in zip(BONES, angles[k], strict=True)
        )
        lines += [
            f"  - name: in_{k}",
            f"    pose: {{joints: {{{joints}}}}}",
            f"    sculpt: in_{k}.npy",
        ]
    spec = tmp_path / "intrinsic.yaml"
    spec.write_text("\n".join(lines) + "\n")
    result = run("check", out["glb"], spec)
    assert result.returncode == 0, result.stderr
    found = [w for w in warnings_of(result) if "sculpt fits" in w]
    assert len(found) == 4
    assert all("the same Euler angles read as intrinsic rotations" in w for w in found)
    assert not [w for w in warnings_of(run("check", out["glb"], out["psd"])) if "sculpt" in w]


@pytest.mark.samples
def test_absolute_rotation_meant_as_relative_is_warned(tmp_path: Path) -> None:
    figure = sample("RiggedFigure")
    obj = tmp_path / "bend.obj"
    assert run("pose", figure, "-o", obj, "--joint", "arm_joint_L_2+=euler:0,0,40").returncode == 0
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "psdbake: 1\nmesh: Proxy\ncontrols:\n  - joint: arm_joint_L_2\nexamples:\n"
        '  - name: bend\n    pose: {joints: {arm_joint_L_2: "euler:0,0,40"}}\n'
        "    sculpt: bend.obj\n"
    )
    result = run("check", figure, spec)
    assert result.returncode == 0
    (warning,) = [w for w in warnings_of(result) if "sculpt fits" in w]
    assert "taken relative to the rest rotation" in warning and "NAME+=ROT" in warning


@pytest.mark.samples
def test_welded_sculpt_is_matched_or_explained(tmp_path: Path) -> None:
    figure = sample("RiggedFigure")  # 370 vertices, 130 distinct positions (flat shading)
    obj = tmp_path / "bend.obj"
    assert run("pose", figure, "-o", obj, "--joint", "arm_joint_L_2+=euler:0,0,40").returncode == 0
    posed = obj_positions(obj)
    _, first, inverse = np.unique(posed.round(5), axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    welded = posed[np.sort(first)] + [0.0, 0.0, 0.002]  # a small sculpted change
    faces = [ln.split()[1:] for ln in obj.read_text().splitlines() if ln.startswith("f ")]
    text = ["v {:.9g} {:.9g} {:.9g}".format(*p) for p in welded]
    text += [
        "f " + " ".join(str(rank[inverse[int(c.split("/")[0]) - 1]] + 1) for c in f) for f in faces
    ]
    (tmp_path / "welded.obj").write_text("\n".join(text) + "\n")
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "psdbake: 1\nmesh: Proxy\ncontrols:\n  - joint: arm_joint_L_2\nexamples:\n"
        '  - name: bend\n    pose: {joints: {arm_joint_L_2: {relative: "euler:0,0,40"}}}\n'
        "    sculpt: welded.obj\n"
    )
    result = run("check", figure, spec)
    assert result.returncode == 0, result.stderr
    assert any(
        "is welded (130 vertices for the mesh's 370); matched by position" in w
        for w in warnings_of(result)
    )
    scrambled = welded[np.random.default_rng(1).permutation(len(welded))]
    (tmp_path / "welded.obj").write_text(
        "\n".join("v {:.9g} {:.9g} {:.9g}".format(*p) for p in scrambled) + "\n"
    )
    one_line(run("check", figure, spec), 2, f"{spec}:8:", "welded", "export without merging")


@pytest.mark.samples
def test_seam_duplicates_moved_apart_are_averaged(tmp_path: Path) -> None:
    figure = sample("RiggedFigure")
    obj = tmp_path / "bend.obj"
    assert run("pose", figure, "-o", obj, "--joint", "arm_joint_L_2+=euler:0,0,40").returncode == 0
    p = obj_positions(obj)
    p[0] += [0.0, 0.01, 0.0]  # one copy of a corner shared by several flat faces
    write_obj_positions(obj, p)
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "psdbake: 1\nmesh: Proxy\ncontrols:\n  - joint: arm_joint_L_2\nexamples:\n"
        '  - name: bend\n    pose: {joints: {arm_joint_L_2: {relative: "euler:0,0,40"}}}\n'
        "    sculpt: bend.obj\n"
    )
    result = run("check", figure, spec)
    assert result.returncode == 0, result.stderr
    assert any("seam vertices" in w and "averaged" in w for w in warnings_of(result))


def _lost_wpsd(elbow: Path, mode: str | None) -> Path:
    """WPSD with only lowerarm as a control, and a sculpt that also moves vertices bound
    only to the upper arm: WPSD cannot reach those."""
    sys.path.insert(0, str(ROOT))
    from psdbake.gltf.document import load
    from psdbake.rig.mesh import read_mesh

    mesh = read_mesh(load(elbow / "elbow.glb"), 0)
    upper_only = ((mesh.joints == 0) * mesh.weights).sum(axis=1) > 0.999
    flex = np.load(elbow / "sculpts" / "flex_90.npy").astype(np.float64)
    flex[upper_only] += [0.0, 0.01, 0.0]
    np.save(elbow / "sculpts" / "lost.npy", flex)
    extra = f"  lost_correctives: {mode}\n" if mode else ""
    return spec_with(
        elbow,
        "lost.yaml",
        {
            "controls:\n  - joint: upperarm\n": "controls:\n",
            "sculpts/flex_90.npy": "sculpts/lost.npy",
            "  tolerance: auto\n": "  tolerance: auto\n" + extra,
        },
        base="elbow.wpsd.yaml",
    )


def test_lost_wpsd_corrective_fails_with_a_report(elbow: Path) -> None:
    spec = _lost_wpsd(elbow, None)
    out, report = elbow / "o.glb", elbow / "r.json"
    result = run(
        "bake", elbow / "elbow.glb", spec, "-o", out, "--report", report, "--json", "--quiet"
    )
    where = f"{spec}:{line_of(spec, 'name: flex_90')}"
    line = one_line(result, 1, f"{where}: example 'flex_90': WPSD loses its corrective")
    assert "output.lost_correctives: warn" in line
    # the cause, counted from the mesh: the edited vertices have no lowerarm weight (WPSD
    # sees them at rest); every one of them was moved by the edit
    from psdbake.gltf.document import load
    from psdbake.rig.mesh import read_mesh

    mesh = read_mesh(load(elbow / "elbow.glb"), 0)
    blind = int((((mesh.joints == 1) * mesh.weights).sum(axis=1) <= 1e-3).sum())
    found = re.search(r"(\d+) of its (\d+) sculpted vertices are skinned to upperarm", line)
    assert found and int(found[1]) == blind and int(found[2]) >= blind, line
    assert "not to the controls its pose moves (lowerarm)" in line
    assert not out.exists()
    data = json.loads(report.read_text())
    assert data["ok"] is False and "WPSD loses its corrective" in data["error"]
    assert json.loads(result.stdout)["error"] == data["error"]
    spec = _lost_wpsd(elbow, "warn")
    result = run("bake", elbow / "elbow.glb", spec, "-o", out)
    assert result.returncode == 0, result.stderr
    lost = [w for w in warnings_of(result) if "WPSD loses its corrective" in w]
    assert lost and out.exists()
    assert "lost_correctives: warn" not in lost[0]  # it is set: the fix is not to set it


def test_corrective_no_clip_drives_is_warned(elbow: Path) -> None:
    # the Flex clip bends lowerarm about z only; a bend about y is far from all of it
    sculpt = elbow / "sculpts" / "twist_90.npy"  # sculpted at that pose: a small push
    assert (
        run(
            "pose", elbow / "elbow.glb", "-o", sculpt, "--joint", "lowerarm=euler:0,-100,0"
        ).returncode
        == 0
    )
    posed = np.load(sculpt)
    posed[:40] += np.float32(0.01)
    np.save(sculpt, posed)
    spec = spec_with(
        elbow,
        "dead.yaml",
        {
            "{joints: {lowerarm: {euler_deg: [90, 0, 0], order: XYZ}}}": (
                '{joints: {lowerarm: "euler:0,-100,0"}}'
            )
        },
    )
    result = run("bake", elbow / "elbow.glb", spec, "-o", elbow / "o.glb")
    assert result.returncode == 0, result.stderr
    dead = [w for w in warnings_of(result) if "no clip drives its corrective" in w]
    assert len(dead) == 1 and "'twist_90'" in dead[0]


# ---------------------------------------------------------------------- clean failures
@pytest.mark.parametrize("option", ["--report", "--depfile"])
def test_missing_output_folder_writes_nothing(elbow: Path, option: str) -> None:
    out = elbow / "o.glb"
    side = elbow / "nope" / "side"
    result = run("bake", elbow / "elbow.glb", elbow / "elbow.psd.yaml", "-o", out, option, side)
    one_line(result, 2, str(side), f"{option}: folder", "mkdir -p")
    assert not out.exists() and not side.parent.exists()


def test_report_that_cannot_be_written_takes_the_output_with_it(elbow: Path) -> None:
    (elbow / "r.json").mkdir()  # a folder where the report should go
    out = elbow / "o.glb"
    result = run(
        "bake",
        elbow / "elbow.glb",
        elbow / "elbow.psd.yaml",
        "-o",
        out,
        "--report",
        elbow / "r.json",
    )
    one_line(result, 2, "--report: is a folder")
    assert not out.exists()


def test_failed_bake_explains_itself(elbow: Path) -> None:
    spec = spec_with(elbow, "tight.yaml", {"tolerance: auto": "tolerance: 1.0e-12"})
    out, report = elbow / "o.glb", elbow / "r.json"
    result = run(
        "bake", elbow / "elbow.glb", spec, "-o", out, "--report", report, "--json", "--quiet"
    )
    one_line(result, 1, "over the tolerance 1e-12")
    data = json.loads(report.read_text())
    assert data["ok"] is False and "over the tolerance" in data["error"]
    assert json.loads(result.stdout)["ok"] is False
    assert not out.exists()


def test_files_follow_the_umask(elbow: Path) -> None:
    out, report, dep = elbow / "o.glb", elbow / "r.json", elbow / "o.d"
    result = run(
        "bake", elbow / "elbow.glb", elbow / "elbow.psd.yaml", "-o", out,
        "--report", report, "--depfile", dep, "--quiet", umask=0o027,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert run("pose", elbow / "elbow.glb", "-o", elbow / "p.obj", umask=0o027).returncode == 0
    for path in (out, report, dep, elbow / "p.obj"):
        assert path.stat().st_mode & 0o777 == 0o640, path


def test_readme_quick_start_from_a_fresh_folder(tmp_path: Path) -> None:
    """The quick start's commands, as written in the README, in a copy without out/."""
    readme = (ROOT / "README.md").read_text()
    start = readme.index("## Quick start")
    block = readme[start:].split("```")[1].strip().splitlines()
    shutil.copytree(ROOT / "fixtures" / "elbow", tmp_path / "fixtures" / "elbow")
    for command in block:
        args = command.split()
        if args[0] == "mkdir":
            (tmp_path / args[-1]).mkdir(parents=True, exist_ok=True)
            continue
        assert args[0].endswith("psdbake")
        result = run(*args[1:], cwd=tmp_path)
        assert result.returncode == 0, (command, result.stderr)
    assert (tmp_path / "out" / "elbow_baked.glb").is_file()


# ---------------------------------------------------------------- init and the loop
def test_init_writes_a_spec_check_reads(elbow: Path) -> None:
    spec = elbow / "new.yaml"
    result = run("init", elbow / "elbow.glb", "-o", spec)
    assert result.returncode == 0, result.stderr
    text = spec.read_text()
    # the clip's bending joint is the one control; its parent is offered for WPSD
    assert "  # - joint: upperarm" in text and "  - joint: lowerarm" in text
    assert "--joint lowerarm+=axis:0,0,1,90" in text and "# - name: another_pose" in text
    # the sculpt is the posed mesh until edited: check says what bake would (issue 27)
    one_line(run("check", elbow / "elbow.glb", spec), 2, "nothing to bake", "sculpt it first")
    again = run("init", elbow / "elbow.glb", "-o", spec)
    one_line(again, 2, str(spec), "exists; pass --force")


def test_schema_describes_the_fields() -> None:
    schema = json.loads(run("schema").stdout)
    relative = schema["$defs"]["RelativeRotationSpec"]["properties"]["relative"]
    assert "rest rotation" in relative["description"]
    assert "description" in schema["$defs"]["ControlSpec"]["properties"]["twist_axis"]


@pytest.mark.samples
def test_inspect_shows_rest_rotation_and_bone_axis() -> None:
    figure = sample("RiggedFigure")
    result = run("inspect", figure, "--json")
    joints, stack = {}, list(json.loads(result.stdout)["skins"][0]["joints"])
    while stack:
        j = stack.pop()
        joints[j["name"]] = j
        stack += j["children"]
    assert joints["arm_joint_L_2"]["bone_axis"] == pytest.approx([0, 1, 0], abs=1e-3)
    assert joints["arm_joint_L_3"]["bone_axis"] is None
    assert len(joints["arm_joint_L_2"]["rest_rotation"]) == 4
    human = run("inspect", figure).stdout
    assert "arm_joint_L_2  rest euler:4.252,15.518,32.447  bone +y" in human


@pytest.mark.samples
@pytest.mark.parametrize("model", ["RiggedFigure", "CesiumMan"])
def test_authoring_loop(tmp_path: Path, model: str) -> None:
    """init, relative pose to OBJ, edit, check, bake, inspect: what a new user does."""
    glb = sample(model)
    spec = tmp_path / "spec.yaml"
    result = run("init", glb, "-o", spec)
    assert result.returncode == 0, result.stderr
    text = spec.read_text()
    command = next(ln for ln in text.splitlines() if "psdbake pose" in ln).split("psdbake pose")[1]
    args = command.split()
    assert "+=" in args[-1]
    result = run("pose", *args, cwd=tmp_path)  # the spec's own pose command, relative rotation
    assert result.returncode == 0, result.stderr
    sculpt = tmp_path / args[args.index("-o") + 1]
    posed = obj_positions(sculpt)
    # the edit: push every vertex of the posed mesh within reach of the top out by 1%
    diag = np.linalg.norm(posed.max(axis=0) - posed.min(axis=0))
    top = posed[:, 1] > np.quantile(posed[:, 1], 0.9)
    center = posed[top].mean(axis=0)
    posed[top] += (
        0.01
        * diag
        * (posed[top] - center)
        / np.linalg.norm(posed[top] - center, axis=1, keepdims=True).clip(1e-9)
    )
    write_obj_positions(sculpt, posed)
    result = run("check", glb, spec)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out.glb"
    result = run("bake", glb, spec, "-o", out, "--report", tmp_path / "r.json", "--quiet")
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["ok"] is True and report["totals"]["targets_added"] == 1
    assert report["examples"][0]["residual"] <= report["tolerance"]
    data = json.loads(run("inspect", out, "--json").stdout)
    assert data["meshes"][0]["psdbake"]["targets"] == 1


def test_sculpt_of_another_example_fails(elbow: Path) -> None:
    # flex_45's sculpt for flex_120: the same joint at another angle, an error (issue 27)
    spec = spec_with(elbow, "s.yaml", {"sculpts/flex_120.npy": "sculpts/flex_45.npy"})
    result = run("check", elbow / "elbow.glb", spec)
    one_line(result, 2, "example 'flex_120'", "lowerarm at 45°", "not at its pose's 120°")


def test_corrective_far_beyond_the_skinning_is_warned(elbow: Path) -> None:
    flex = np.load(elbow / "sculpts" / "flex_90.npy").astype(np.float64)
    flex[:10] += [0.0, 5.0, 0.0]  # 5 units on a 1.55-diagonal arm: no pose explains it
    np.save(elbow / "sculpts" / "spike.npy", flex)
    spec = spec_with(elbow, "s.yaml", {"sculpts/flex_90.npy": "sculpts/spike.npy"})
    result = run("check", elbow / "elbow.glb", spec)
    assert result.returncode == 0, result.stderr
    (warning,) = [w for w in warnings_of(result) if "skinning's own motion" in w]
    assert "example 'flex_90'" in warning and "x the skinning's own motion" in warning


def test_clip_pose_snippet_pastes_into_a_spec(elbow: Path) -> None:
    out = elbow / "sculpts" / "clip.npy"
    result = run(
        "pose", elbow / "elbow.glb", "-o", out, "-a", "Flex", "-t", "0.5",
        "--joint", "upperarm+=axis:0,1,0,20",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    snippet = next(ln for ln in result.stdout.splitlines() if "pose: {" in ln)
    pose = snippet[snippet.index("pose: {") :]
    assert pose == (
        'pose: {animation: Flex, time: 0.5, joints: {upperarm: {relative: "axis:0,1,0,20"}}}'
    )
    posed = np.load(out)  # a small edit: an unedited sculpt has nothing to bake
    posed[:40] += np.float32(1e-3)
    np.save(out, posed)
    spec = elbow / "s.yaml"
    spec.write_text(
        "psdbake: 1\nmesh: Arm\nexamples:\n"
        f"  - name: clip\n    {pose}\n    sculpt: sculpts/clip.npy\n"
    )
    result = run("check", elbow / "elbow.glb", spec)
    assert result.returncode == 0, result.stderr
    # the sculpt fits its own pose: no pose warning
    assert not [w for w in warnings_of(result) if "sculpt" in w]


@pytest.mark.parametrize(
    ("solver", "cause"),
    [
        ("{method: wpsd, kernel: gaussian, normalize: bounded}", "normalize: bounded gives up"),
        ("{method: wpsd}", "no skin weight on the controls it moves"),
    ],
)
def test_lost_corrective_message_names_the_normalization_when_it_is_bounded(
    solver: str, cause: str
) -> None:
    """With normalize: bounded (given; no default since issue 26) the loss comes from the
    normalization, measured on the 100k Gaussian chain: the message says so and names the
    fix; otherwise it names missing skin weight."""
    from psdbake.bake.spec.loader import parse_spec
    from psdbake.bake.verify import lost_message

    spec = parse_spec(
        "psdbake: 1\nmesh: Arm\nsolver: " + solver + "\nexamples:\n  - name: flex\n"
        "    pose: {joints: {lowerarm: {euler_deg: [0, 0, 90]}}}\n    sculpt: flex.obj\n",
        "s.yaml",
    )
    message = lost_message(spec, 0, "flex", 2e-3, 1e-4, None)  # every vertex sees the pose
    assert cause in message and "example 'flex'" in message, message
    assert message.endswith("or accept it with output.lost_correctives: warn")

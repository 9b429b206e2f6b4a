"""Bad input to ``psdbake bake`` / ``check``: one line naming the file and the problem,
exit status 2, no traceback, and no output file (not even a partial one)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_bake import ELBOW, _bulged, write_case

from psdbake.gltf.document import load, save

# Runs the installed command in subprocesses: make test-fast skips this module.
pytestmark = pytest.mark.slow


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "psdbake", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        check=False,
    )


def assert_input_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture
def case(tmp_path: Path) -> tuple[Path, Path, Path]:
    src, spec = write_case(tmp_path, ELBOW, "lowerarm")
    return src, spec, tmp_path / "out.glb"


def _edit(spec: Path, old: str, new: str) -> None:
    text = spec.read_text()
    assert old in text
    spec.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("old", "new", "needles"),
    [
        ("mesh: 0", "mesh: Body", ("spec.yaml:2: mesh:", "'Body' not found")),
        ("  - joint: lowerarm", "  - joint: elbow_L", ("spec.yaml:5: controls[0]:", "elbow_L")),
        (
            "{joints: {lowerarm: {euler_deg: [0, 0, 45]}}}",
            "{animation: Walk, time: 0.5}",
            ("examples[0].pose.animation:", "Walk"),
        ),
        (
            "{joints: {lowerarm: {euler_deg: [0, 0, 45]}}}",
            "{joints: {lowerarm: {euler_deg: [0, 0, 90]}}}",
            ("spec.yaml: ", "flex45", "flex90"),
        ),  # duplicate poses name both examples
        (
            "sculpt: s45.npy",
            "corrective: {morph_target: fix}",
            ("examples[0].corrective.morph_target:", "no morph target 'fix'"),
        ),
        ("sculpt: s45.npy", "sculpt: missing.npy", ("missing.npy", "no such file")),
        (
            "solver: {method: psd}",
            "solver: {method: psd, kernel: gauss}",
            ("spec.yaml:3: solver.kernel:", "allowed: gaussian"),
        ),
        (
            "solver: {method: psd}",
            "solver: {method: psd, kernel: thin_plate}",
            ("spec.yaml: ", "polynomial term of degree 1"),
        ),
    ],
    ids=[
        "mesh",
        "joint",
        "clip",
        "duplicate-poses",
        "target",
        "sculpt-missing",
        "kernel",
        "polynomial",
    ],
)
def test_spec_problems(case, old: str, new: str, needles: tuple[str, ...]) -> None:
    src, spec, out = case
    _edit(spec, old, new)
    assert_input_error(run("bake", str(src), str(spec), "-o", str(out)), *needles)
    assert not out.exists()
    assert_input_error(run("check", str(src), str(spec)), *needles)


def test_sculpt_with_wrong_vertex_count(case) -> None:
    src, spec, out = case
    np.save(spec.parent / "s45.npy", np.zeros((10, 3), np.float32))
    assert_input_error(
        run("bake", str(src), str(spec), "-o", str(out)), "s45.npy", "10 vertices", "960"
    )
    assert not out.exists()


def test_sculpt_with_nan(case) -> None:
    src, spec, out = case
    data = np.load(spec.parent / "s90.npy")
    data[5, 1] = np.nan
    np.save(spec.parent / "s90.npy", data)
    assert_input_error(run("bake", str(src), str(spec), "-o", str(out)), "s90.npy", "NaN")
    assert not out.exists()


def test_mesh_that_is_not_skinned(case, tmp_path: Path) -> None:
    src, spec, out = case
    doc = load(src)
    for node in doc.json["nodes"]:
        node.pop("skin", None)
    unskinned = tmp_path / "unskinned.glb"
    save(doc, unskinned)
    assert_input_error(
        run("bake", str(unskinned), str(spec), "-o", str(out)), "unskinned.glb", "not skinned"
    )


def test_unreadable_input_and_spec(case, tmp_path: Path) -> None:
    src, spec, out = case
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"glTF\x02\x00\x00\x00\xff\xff")
    assert_input_error(run("bake", str(garbage), str(spec), "-o", str(out)), "garbage.glb")
    assert_input_error(
        run("bake", str(src), str(tmp_path / "nope.yaml"), "-o", str(out)), "nope.yaml"
    )
    assert not out.exists()


def test_output_equal_to_input_needs_force(case, tmp_path: Path) -> None:
    src, spec, _ = case
    copy = tmp_path / "in.glb"
    copy.write_bytes(src.read_bytes())
    assert_input_error(run("bake", str(copy), str(spec), "-o", str(copy)), "--force")
    assert copy.read_bytes() == src.read_bytes()
    ok = run("bake", str(copy), str(spec), "-o", str(copy), "--force", "--quiet")
    assert ok.returncode == 0, ok.stderr
    targets = load(copy).json["meshes"][0]["extras"]["psdbake"]["targets"]
    assert targets["count"] == 3 + (targets["constant"] != "")  # weights: unit


def test_debug_shows_the_traceback(case) -> None:
    src, spec, out = case
    _edit(spec, "mesh: 0", "mesh: Body")
    proc = run("--debug", "bake", str(src), str(spec), "-o", str(out))
    assert proc.returncode == 2 and "Traceback" in proc.stderr


def test_check_writes_nothing_and_schema_is_json(case) -> None:
    src, spec, _ = case
    before = sorted(p.name for p in spec.parent.iterdir())
    proc = run("check", str(src), str(spec))
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in spec.parent.iterdir()) == before
    schema = run("schema")
    assert schema.returncode == 0 and json.loads(schema.stdout)["title"].startswith("psdbake")


def test_warnings_go_to_stderr_and_report(case, tmp_path: Path) -> None:
    """A weight far outside [0, 1]: two close examples under a wide sigma ring (the
    weights reach about +-8.6 along the clip)."""
    src, spec, out = case
    _edit(spec, "solver: {method: psd}", "solver: {method: psd, sigma: 2.0}")
    _edit(spec, "[0, 0, 45]", "[0, 0, 84]")
    # its sculpt made at 84° too (a 45° sculpt would be the wrong angle: an error)
    sculpt = _bulged(load(src), "lowerarm", "euler:0,0,84", 0.05 * 84 / 90)
    np.save(spec.parent / "s45.npy", sculpt.astype(np.float32))
    report = tmp_path / "r.json"
    proc = run("bake", str(src), str(spec), "-o", str(out), "--report", str(report))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(report.read_text())
    assert any("far outside [0, 1]" in w for w in data["warnings"]), data["warnings"]
    for warning in data["warnings"]:
        assert f"warning: {warning}" in proc.stderr


MORPHS_DIR = Path(__file__).resolve().parent.parent / "fixtures" / "morphs"


def _morphs_copy(tmp_path: Path, edit=None) -> tuple[Path, Path]:
    """The morphs fixture (a clip animating weights and a morph_weight control) in tmp."""
    import shutil

    shutil.copytree(MORPHS_DIR, tmp_path / "m")
    src, spec = tmp_path / "m" / "morphs.glb", tmp_path / "m" / "morphs.psd.yaml"
    if edit is not None:
        doc = load(src)
        edit(doc.json)
        save(doc, src)
    return src, spec


def test_clip_outside_the_selection_still_gets_every_target(
    tmp_path: Path, node_tools: Path
) -> None:
    """animations: [] adds no driver curves, but Pump animates the mesh's weights, so its
    channel must be widened (new targets at their defaults, the rest pose) or the file is
    invalid."""
    from gltf_validator import validator_codes

    from psdbake.bake.write.document import read_channel

    src, spec = _morphs_copy(tmp_path)
    _edit(spec, "animations: all", "animations: []")
    out = tmp_path / "out.glb"
    proc = run("bake", str(src), str(spec), "-o", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert not validator_codes(out), validator_codes(out)
    doc = load(out)
    channel = read_channel(doc, 0, 0)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    assert channel.values.shape[-1] == 2 + 4 + (block["targets"]["constant"] != "")
    defaults = np.asarray(doc.json["meshes"][0]["weights"][2:], dtype=np.float32)
    assert np.all(channel.values[..., 2:] == defaults)  # unit: the constant target at 1
    assert block["targets"]["constant"] == "" or defaults[-1] == 1.0


def test_nothing_to_bake_is_an_input_error(case) -> None:
    src, spec, out = case
    for a in (45, 90, 120):  # sculpt = the LBS pose itself: no corrective anywhere
        from psdbake.app.pose import PoseOptions, pose_document
        from psdbake.rig.rotation import parse_rotation

        posed = pose_document(
            load(src), PoseOptions(joints={"lowerarm": parse_rotation(f"euler:0,0,{a}")})
        )
        np.save(spec.parent / f"s{a}.npy", posed.positions.astype(np.float32))
    _edit(spec, "solver: {method: psd}", "solver: {method: wpsd}")
    assert_input_error(
        run("bake", str(src), str(spec), "-o", str(out)), "spec.yaml", "nothing to bake"
    )
    assert not out.exists()


def test_mesh_extras_that_are_not_an_object(tmp_path: Path) -> None:
    src, spec = _morphs_copy(tmp_path, lambda j: j["meshes"][0].update(extras="tool X"))
    assert_input_error(run("check", str(src), str(spec)), "morphs.glb", "extras is a str")


def test_clip_listed_twice(tmp_path: Path) -> None:
    src, spec = _morphs_copy(tmp_path)
    _edit(spec, "animations: all", "animations: [Pump, 0]")
    assert_input_error(run("check", str(src), str(spec)), "output.animations[1]", "listed twice")


def test_morph_weight_control_on_a_mesh_with_two_instances(tmp_path: Path) -> None:
    def second_instance(j: dict) -> None:
        j["nodes"].append({"name": "Limb2", "mesh": 0, "skin": 0, "weights": [0.25, 0.0]})
        j["scenes"][0]["nodes"].append(len(j["nodes"]) - 1)

    src, spec = _morphs_copy(tmp_path, second_instance)
    assert_input_error(
        run("check", str(src), str(spec)), "controls[1].morph_weight", "used by one node"
    )


def test_zero_twist_axis_names_the_spec_line(tmp_path: Path) -> None:
    src, spec = _morphs_copy(tmp_path)
    _edit(spec, "twist_axis: x", "twist_axis: [0, 0, 0]")
    assert_input_error(
        run("check", str(src), str(spec)), "morphs.psd.yaml:14: controls[0]:", "twist_axis"
    )

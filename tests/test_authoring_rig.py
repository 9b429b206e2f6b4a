"""Authoring on a rig without glTF maths (issue 27), through the installed command.

The rig is ``fixtures/leg/leg.glb`` (``fixtures/leg.py``): joints ``node_2`` ... ``node_7``,
tilted rest frames, a Z-up root ``matrix``, and a knee (``node_5``) that the clip bends about
the world X axis, which is the non-axis local direction :func:`fixtures.leg.knee_local_axis`.
Every expected figure below comes from the generator's own parameters, not from psdbake.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures import leg  # noqa: E402
from fixtures.rigs import quat_matrix  # noqa: E402

pytestmark = pytest.mark.slow

LEG = ROOT / "fixtures" / "leg" / "leg.glb"
ELBOW = ROOT / "fixtures" / "elbow"
EXE = Path(sys.executable).parent / "psdbake"
#: float32 storage of the rig: positions and rotations are exact to ~1e-7
F32 = 1e-5


def run(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(EXE), *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def one_line(result: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    assert result.returncode == code, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr
    lines = [ln for ln in result.stderr.strip().splitlines() if ln]
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def joints_by_name(data: dict) -> dict[str, dict]:
    out, stack = {}, list(data["skins"][0]["joints"])
    while stack:
        joint = stack.pop()
        out[joint["name"]] = joint
        stack += joint["children"]
    return out


def test_leg_fixture_regenerates_byte_identical(tmp_path: Path) -> None:
    subprocess.run(
        [sys.executable, str(ROOT / "fixtures" / "leg.py"), "--out", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    assert (tmp_path / "leg" / "leg.glb").read_bytes() == LEG.read_bytes(), "run fixtures/leg.py"


# ----------------------------------------------------------------------------- inspect
def test_inspect_json_gives_bind_position_family_and_measured_hinge() -> None:
    result = run("inspect", LEG, "--json")
    assert result.returncode == 0, result.stderr
    joints = joints_by_name(json.loads(result.stdout))
    knee = joints["node_5"]
    assert knee["world_position"] == pytest.approx(leg.WORLD[3].tolist(), abs=F32)
    assert knee["parent"] == "node_4" and [c["name"] for c in knee["children"]] == ["node_6"]
    assert joints["node_2"]["parent"] is None
    (motion,) = knee["motion"]
    assert motion["clip"] == "walk"
    assert motion["axis"] == pytest.approx(leg.knee_local_axis().tolist(), abs=F32)
    assert (motion["low_deg"], motion["high_deg"]) == pytest.approx(leg.KNEE_RANGE, abs=1e-3)
    assert motion["hinge"] == pytest.approx(1.0, abs=1e-4)
    # the thigh swings both ways: the axis is signed so that the clip's mean bend is positive
    (thigh,) = joints["node_4"]["motion"]
    truth = quat_matrix(leg.world_rotations()[2]).T @ leg.WORLD_X
    assert thigh["axis"] == pytest.approx(truth.tolist(), abs=F32)
    assert (thigh["low_deg"], thigh["high_deg"]) == pytest.approx(leg.THIGH_RANGE, abs=1e-3)
    assert joints["node_3"]["motion"] == [] and joints["node_6"]["motion"] == []


def test_inspect_table_says_where_and_how_the_knee_bends() -> None:
    result = run("inspect", LEG)
    assert result.returncode == 0, result.stderr
    axis = ", ".join(f"{v:.3f}" for v in leg.knee_local_axis())
    assert f"bends about local ({axis}), 7°-160° in walk" in result.stdout
    assert "at bind (0.15, 0.5, 0)" in result.stdout
    assert "│ skin 0 │" in result.stdout  # not a bare 0 under "skins"


# ----------------------------------------------------------------------------- pose
def _posed(tmp_path: Path, *joint: str) -> np.ndarray:
    out = tmp_path / f"p{len(list(tmp_path.iterdir()))}.npy"
    args = [a for j in joint for a in ("--joint", j)]
    result = run("pose", LEG, "-o", out, *args)
    assert result.returncode == 0, result.stderr
    return np.load(out).astype(np.float64)


def test_bend_and_world_axis_forms_turn_the_knee_about_its_hinge(tmp_path: Path) -> None:
    rest = _posed(tmp_path)
    bend = _posed(tmp_path, "node_5+=bend:90")
    world = _posed(tmp_path, "node_5+=world_axis:1,0,0,90")
    same = _posed(tmp_path, "node_5=bend:90")  # rest-relative whatever the operator
    axis = ",".join(f"{v:.9f}" for v in leg.knee_local_axis())
    local = _posed(tmp_path, f"node_5+=axis:{axis},90")
    np.testing.assert_allclose(bend, local, atol=F32)
    np.testing.assert_allclose(world, local, atol=F32)
    np.testing.assert_array_equal(same, bend)
    # the shin below the blend is rigid on the knee: it turns 90° about world X at the knee
    shin = rest[:, 1] < leg.WORLD[3, 1] - 0.1
    c, s = 0.0, 1.0
    rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    expected = leg.WORLD[3] + (rest[shin] - leg.WORLD[3]) @ rx.T
    np.testing.assert_allclose(bend[shin], expected, atol=F32)
    assert bend[shin][:, 2].max() < -0.05  # the foot goes back (-Z), not sideways


def test_bend_of_a_joint_no_clip_moves_names_it(tmp_path: Path) -> None:
    result = run("pose", LEG, "-o", tmp_path / "x.npy", "--joint", "node_3+=bend:30")
    one_line(result, 2, "node_3", "no clip rotates 'node_3'", "world_axis:")
    assert not (tmp_path / "x.npy").exists()
    bad = run("pose", LEG, "-o", tmp_path / "x.npy", "--joint", "node_5+=world_axis:0,0,0,9")
    one_line(bad, 2, "axis is zero")


# ----------------------------------------------------------------------------- init
def test_init_picks_the_knee_and_only_its_controls(tmp_path: Path) -> None:
    spec = tmp_path / "leg.yaml"
    result = run("init", LEG, "-o", spec)
    assert result.returncode == 0, result.stderr
    assert "1 control, 1 example" in result.stdout
    text = spec.read_text()
    controls = [ln for ln in text.splitlines() if ln.startswith("  - joint:")]
    assert [c.split()[2] for c in controls] == ["node_5"]
    assert "# - joint: node_4" in text and "With method: wpsd, add the parent" in text
    assert "7°-160° in walk" in text and "node_4 (65°), node_7 (20°)" in text
    # the example is 90° about the measured hinge; its sculpt is that pose
    line = next(ln for ln in text.splitlines() if "relative:" in ln and "#" not in ln)
    numbers = line.split('"')[1].removeprefix("axis:").split(",")
    assert [float(v) for v in numbers[:3]] == pytest.approx(leg.knee_local_axis(), abs=F32)
    assert float(numbers[3]) == 90.0
    one_line(run("check", LEG, spec), 2, "nothing to bake")  # until the sculpt is edited


def test_init_on_the_elbow_bends_it_about_its_clip_axis(tmp_path: Path) -> None:
    spec = tmp_path / "e.yaml"
    result = run("init", ELBOW / "elbow.glb", "-o", spec)
    assert result.returncode == 0, result.stderr
    text = spec.read_text()
    assert "--joint lowerarm+=axis:0,0,1,90" in text  # Flex bends 0-120° about +z
    assert "# - joint: upperarm" in text


# ----------------------------------------------------------------------------- small things
def _closed_stdout(*args: str | Path) -> tuple[int, str]:
    """Run with stdout a pipe whose reader is already gone: every write hits EPIPE."""
    proc = subprocess.Popen(
        [str(EXE), *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    return proc.wait(timeout=120), err


@pytest.mark.parametrize("json_out", [False, True])
def test_inspect_into_a_closed_pipe_exits_141_silently(json_out: bool) -> None:
    code, err = _closed_stdout("inspect", LEG, *(["--json"] if json_out else []))
    assert (code, err) == (141, "")


def test_pose_into_a_closed_pipe_exits_141_silently(tmp_path: Path) -> None:
    out = tmp_path / "p.npy"
    code, err = _closed_stdout("pose", LEG, "-o", out, "--joint", "node_5+=bend:40")
    assert (code, err) == (141, "")
    assert out.is_file()  # the file was written before the message that found the pipe shut


def test_pipe_to_head_never_prints_or_fails_otherwise() -> None:
    shell = f"'{EXE}' inspect '{LEG}' | head -1; exit ${{PIPESTATUS[0]}}"
    for _ in range(3):
        result = subprocess.run(["bash", "-c", shell], capture_output=True, text=True)
        assert result.returncode in (0, 141) and result.stderr == ""


def test_inspect_on_a_spec_says_what_it_is() -> None:
    spec = ELBOW / "elbow.psd.yaml"
    one_line(run("inspect", spec), 2, str(spec), "this is a psdbake spec, not glTF", "check")


def test_manifest_unknown_field_suggests_the_known_one(tmp_path: Path) -> None:
    manifest = tmp_path / "jobs.yaml"
    manifest.write_text("jobs:\n  - {input: a.glb, spec: b.yaml, ouptut: c.glb}\n")
    one_line(run("bake", "--manifest", manifest), 2, "did you mean 'output'?")


def test_readme_knee_walkthrough_runs_as_written(tmp_path: Path) -> None:
    """The README's "A knee on a rig you do not know" block, command by command, and what
    the prose says it shows."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme.split("**A knee on a rig you do not know.**", 1)[1]
    block = section.split("```")[1].strip().splitlines()
    prose = " ".join(section.split("```")[2].split())
    shutil.copytree(ROOT / "fixtures" / "leg", tmp_path / "fixtures" / "leg")
    outputs = {}
    for command in block:
        args = command.split()
        if args[0] == "mkdir":
            (tmp_path / args[-1]).mkdir(parents=True, exist_ok=True)
            continue
        assert args[0] == "psdbake", command
        result = run(*args[1:], cwd=tmp_path)
        assert result.returncode == 0, (command, result.stderr)
        outputs[args[1]] = result.stdout
    for quoted in (
        "at bind (0.15, 0.5, 0)",
        "bends about local (-0.230, 0.951, 0.204), 7°-160° in walk",
    ):
        assert quoted in prose and quoted in outputs["inspect"]
    spec = (tmp_path / "out" / "leg.psd.yaml").read_text()
    assert "  - joint: node_5" in spec
    knee90 = obj_vertices(tmp_path / "out" / "sculpts" / "knee_90.obj")
    sculpt = obj_vertices(tmp_path / "out" / "sculpts" / "bend_node_5.obj")
    np.testing.assert_allclose(knee90, sculpt, atol=F32)  # init's example is bend:90


def obj_vertices(path: Path) -> np.ndarray:
    rows = [ln.split()[1:4] for ln in path.read_text().splitlines() if ln.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)

"""``psdbake pose``: posed meshes written as OBJ/NPY/GLB, checked against the fixture rigs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import sample_files, sample_params
from typer.testing import CliRunner

from psdbake import __version__
from psdbake.app.cli import app
from psdbake.bake.sculpts.formats import read_positions

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures import rigs  # noqa: E402

ELBOW = ROOT / "fixtures" / "elbow" / "elbow.glb"
runner = CliRunner()


def fixture_path(name: str) -> Path:
    return ROOT / "fixtures" / name / f"{name}.glb"


def pose(*args: str | Path) -> np.ndarray:
    """Run ``psdbake pose`` to a temporary .npy and read it back (float64)."""
    out = Path(args[args.index("-o") + 1]) if "-o" in args else None
    result = runner.invoke(app, ["pose", *map(str, args)])
    assert result.exit_code == 0, result.output
    assert out is not None
    return read_positions(out)


def reference_lbs(rig: rigs.Rig, key: int) -> np.ndarray:
    """LBS straight from the fixture's own arrays at keyframe ``key`` of its clip."""
    rotations = rig.joint_rotations.copy()
    weights = np.zeros(len(rig.target_names))
    for ch in rig.clip.channels:
        if ch.path == "rotation":
            rotations[rig.joint_names.index(ch.target)] = ch.values[key]
        else:
            weights = ch.values[key]
    base = rig.positions.copy()
    offset = 0
    for prim in rig.primitives:
        n = len(prim.positions)
        for w, target in zip(weights, prim.targets, strict=False):
            base[offset : offset + n] += w * target["POSITION"]
        offset += n
    mats = rig.global_matrices(rotations) @ rig.inverse_binds()
    blend = np.einsum("vk,vkij->vij", rig.weights, mats[rig.joints])
    return np.einsum("vij,vj->vi", blend[:, :3, :3], base) + blend[:, :3, 3]


def bbox_diagonal(p: np.ndarray) -> float:
    return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


@pytest.mark.parametrize("name", list(rigs.BUILDERS))
def test_rest_pose_equals_bind_positions(tmp_path: Path, name: str) -> None:
    rig = rigs.BUILDERS[name]()
    posed = pose(fixture_path(name), "-o", tmp_path / "rest.npy")
    np.testing.assert_allclose(posed, rig.positions, atol=1e-6 * bbox_diagonal(rig.positions))


@pytest.mark.parametrize("name", list(rigs.BUILDERS))
def test_clip_keyframes_match_the_fixture_rig(tmp_path: Path, name: str) -> None:
    rig = rigs.BUILDERS[name]()
    times = rig.clip.channels[0].times
    for key in range(len(times)):
        posed = pose(
            fixture_path(name),
            "-o",
            tmp_path / "k.npy",
            "--animation",
            rig.clip.name,
            "--time",
            repr(float(times[key])),
        )
        expected = reference_lbs(rig, key)
        err = np.abs(posed - expected).max() / bbox_diagonal(rig.positions)
        assert err < 1e-5, (name, key, err)


@pytest.mark.parametrize("suffix", [".obj", ".npy", ".glb"])
def test_formats_agree(tmp_path: Path, suffix: str) -> None:
    reference = pose(ELBOW, "-o", tmp_path / "ref.npy", "-a", "Flex", "-t", "0.8")
    out = tmp_path / f"posed{suffix}"
    back = pose(ELBOW, "-o", out, "-a", "Flex", "-t", "0.8")
    np.testing.assert_allclose(back, reference, rtol=0, atol=1e-6)
    if suffix == ".obj":
        text = out.read_text()
        lines = text.splitlines()
        assert lines[0].startswith(f"# posed by psdbake {__version__} from ")
        assert "Flex" in lines[0] and str(ELBOW) in lines[0]
        assert sum(ln.startswith("f ") for ln in lines) == 1872
        assert sum(ln.startswith("vn ") for ln in lines) == 960


def test_joint_override_replaces_the_rotation(tmp_path: Path) -> None:
    at_key = pose(ELBOW, "-o", tmp_path / "a.npy", "-a", "Flex", "-t", "1")
    by_joint = pose(ELBOW, "-o", tmp_path / "b.npy", "--joint", "lowerarm=axis:0,0,1,120")
    np.testing.assert_allclose(by_joint, at_key, atol=1e-6)
    by_euler = pose(ELBOW, "-o", tmp_path / "c.npy", "-j", "lowerarm=euler:0,0,120:ZYX")
    np.testing.assert_allclose(by_euler, at_key, atol=1e-6)
    # overriding the animated joint with its rest rotation gives the rest pose back
    rest = pose(ELBOW, "-o", tmp_path / "d.npy", "-a", "Flex", "-t", "1", "-j", "lowerarm=identity")
    np.testing.assert_allclose(rest, rigs.build_elbow().positions, atol=1e-6)
    # wrist at the end of a 120 degree bend: (1 + cos 120, sin 120) on the axis
    rig = rigs.build_elbow()
    wrist = at_key[rig.positions[:, 0] == rig.positions[:, 0].max()].mean(axis=0)
    np.testing.assert_allclose(
        wrist, [1 + np.cos(np.radians(120)), np.sin(np.radians(120)), 0], atol=1e-6
    )


def test_frame_is_time_times_fps(tmp_path: Path) -> None:
    by_time = pose(ELBOW, "-o", tmp_path / "a.npy", "-a", "Flex", "-t", "0.5")
    by_frame = pose(ELBOW, "-o", tmp_path / "b.npy", "-a", "Flex", "--frame", "15")
    by_fps = pose(ELBOW, "-o", tmp_path / "c.npy", "-a", "0", "--frame", "12", "--fps", "24")
    np.testing.assert_allclose(by_frame, by_time, atol=0)
    np.testing.assert_allclose(by_fps, by_time, atol=0)


def test_morph_weights_are_applied_before_skinning(tmp_path: Path) -> None:
    rig = rigs.build_morphs()
    posed = pose(fixture_path("morphs"), "-o", tmp_path / "m.npy", "-a", "Pump", "-t", "0.5")
    np.testing.assert_allclose(posed, reference_lbs(rig, 1), atol=1e-6)
    assert np.abs(posed - reference_lbs(rig, 0)).max() > 0.01  # the bulge is on at 0.5 s


def test_mesh_by_name_and_index(tmp_path: Path) -> None:
    a = pose(ELBOW, "-o", tmp_path / "a.npy", "--mesh", "Arm")
    b = pose(ELBOW, "-o", tmp_path / "b.npy", "--mesh", "0")
    np.testing.assert_array_equal(a, b)


def test_console_script_and_module(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / "psdbake"
    version = subprocess.run([str(exe), "--version"], capture_output=True, text=True, check=True)
    assert version.stdout.strip() == f"psdbake {__version__}"
    out = tmp_path / "m.obj"
    run = subprocess.run(
        [sys.executable, "-m", "psdbake", "pose", str(ELBOW), "-o", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "wrote" in run.stdout and out.exists()


SKINNED = [
    p
    for p in sample_files()
    if p.parent.parent.name in ("CesiumMan", "Fox", "RiggedFigure", "RiggedSimple", "SimpleSkin")
]


@pytest.mark.parametrize(
    "path", sample_params(SKINNED, ids=lambda p: f"{p.parent.parent.name}-{p.suffix}")
)
def test_pose_samples_round_trip(tmp_path: Path, path: Path, samples_dir: Path) -> None:
    npy = pose(path, "-o", tmp_path / "s.npy", "-a", "0", "-t", "0.5")
    obj = pose(path, "-o", tmp_path / "s.obj", "-a", "0", "-t", "0.5")
    glb = pose(path, "-o", tmp_path / "s.glb", "-a", "0", "-t", "0.5")
    scale = bbox_diagonal(npy)
    np.testing.assert_allclose(obj, npy, atol=1e-6 * scale)
    np.testing.assert_allclose(glb, npy, atol=1e-6 * scale)

"""``psdbake pose --drive``: the drivers of a baked file evaluated at any pose.

- at every sculpted example pose (joint overrides, no clip) the driven pose reproduces the
  sculpt within the bake tolerance, where plain ``pose`` gives LBS, far from it;
- along a baked clip the driven pose equals the baked curves' pose within the tolerance
  (the curves are the drivers sampled and key-reduced within it);
- the installed command writes what the library computes, and an unbaked file is refused
  with one line, exit 2.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from scipy.spatial.transform import Rotation

from psdbake.app.pose import PoseOptions, pose_document
from psdbake.bake.examples.correctives import resolve_pose
from psdbake.bake.pipeline import bake_file
from psdbake.bake.sculpts.formats import read_positions
from psdbake.bake.spec.loader import load_spec
from psdbake.bake.spec.rigging import load_rig
from psdbake.errors import InputError
from psdbake.gltf.document import load
from psdbake.rig.clips import read_clips

BIN = Path(sys.executable).parent
SPECS = [ROOT / "fixtures/elbow/elbow.psd.yaml", ROOT / "fixtures/shoulder/shoulder.psd.yaml"]


@pytest.fixture(scope="module")
def baked(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, float]]:
    out = {}
    for spec in SPECS:
        path = tmp_path_factory.mktemp("drive") / f"{spec.stem}.glb"
        report = bake_file(spec.parent / f"{spec.parent.name}.glb", spec, path)
        out[spec.name] = (path, report.tolerance)
    return out


def _example_joints(spec_path: Path, baked_path: Path) -> list[tuple[str, dict, Path]]:
    """(name, {node name: absolute local rotation}, sculpt) of each sculpted joint example."""
    spec = load_spec(spec_path)
    doc = load(baked_path)
    rig = load_rig(doc, spec.mesh)
    out = []
    for i, ex in enumerate(spec.examples):
        if ex.sculpt is None or ex.pose.animation is not None:
            continue
        pose = resolve_pose(ex.pose, rig, spec, f"examples[{i}].pose")
        joints = {
            rig.skeleton.names[n]: Rotation.from_quat(pose.rotation[0, n])
            for n in range(rig.skeleton.node_count)
            if not np.allclose(pose.rotation[0, n], rig.skeleton.rest_rotation[n])
        }
        out.append((ex.name, joints, spec.path.parent / ex.sculpt))
    return out


@pytest.mark.parametrize("spec_path", SPECS, ids=[p.name for p in SPECS])
def test_drive_reproduces_the_sculpts_at_joint_poses(
    spec_path: Path, baked: dict[str, tuple[Path, float]]
) -> None:
    path, tolerance = baked[spec_path.name]
    examples = _example_joints(spec_path, path)
    assert examples
    doc = load(path)
    for name, joints, sculpt in examples:
        target = read_positions(sculpt)
        driven = pose_document(doc, PoseOptions(joints=joints, drive=True))
        plain = pose_document(doc, PoseOptions(joints=joints))
        err = float(np.linalg.norm(driven.positions - target, axis=1).max())
        lbs = float(np.linalg.norm(plain.positions - target, axis=1).max())
        assert err <= tolerance, (name, err, tolerance)
        assert lbs > 10 * tolerance, (name, lbs)  # without --drive: no corrective here
        assert "psdbake drivers evaluated" in driven.description


@pytest.mark.parametrize("spec_path", SPECS, ids=[p.name for p in SPECS])
def test_drive_equals_the_baked_curves_along_clips(
    spec_path: Path, baked: dict[str, tuple[Path, float]]
) -> None:
    path, tolerance = baked[spec_path.name]
    doc = load(path)
    clips = read_clips(doc)
    assert clips
    worst = 0.0
    for clip in clips:
        keys = clip.keyframe_times()
        for t in np.linspace(keys.min(), keys.max(), 9):
            options = {"animation": clip.name, "time": float(t)}
            driven = pose_document(doc, PoseOptions(**options, drive=True)).positions
            curves = pose_document(doc, PoseOptions(**options)).positions
            worst = max(worst, float(np.linalg.norm(driven - curves, axis=1).max()))
    assert worst <= tolerance, (worst, tolerance)


def test_drive_refuses_an_unbaked_file() -> None:
    doc = load(ROOT / "fixtures/elbow/elbow.glb")
    with pytest.raises(InputError, match=r"elbow\.glb: --drive: mesh 'Arm' has no psdbake"):
        pose_document(doc, PoseOptions(drive=True))


@pytest.mark.slow
def test_installed_pose_drive(baked: dict[str, tuple[Path, float]], tmp_path: Path) -> None:
    path, _ = baked["elbow.psd.yaml"]
    name, joints, _ = _example_joints(SPECS[0], path)[0]
    (joint, rotation), *_ = joints.items()
    quat = ",".join(repr(float(v)) for v in rotation.as_quat())
    out = tmp_path / "driven.npy"
    cmd = [str(BIN / "psdbake"), "pose", str(path), "--joint", f"{joint}=quat:{quat}"]
    done = subprocess.run([*cmd, "--drive", "-o", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "psdbake drivers evaluated" in done.stdout
    expected = pose_document(load(path), PoseOptions(joints=joints, drive=True)).positions
    assert np.abs(read_positions(out) - expected).max() <= 1e-6  # float32 .npy storage
    src = ROOT / "fixtures/elbow/elbow.glb"
    bad = subprocess.run(
        [str(BIN / "psdbake"), "pose", str(src), "--drive", "-o", str(out)],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        f"psdbake: {src}: --drive: mesh 'Arm' has no psdbake drivers (extras.psdbake): "
        "bake it with psdbake first"
    ]

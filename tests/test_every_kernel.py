"""Every kernel bakes with its own defaults (issue 26, item 2).

A Gaussian WPSD with every skin joint as a control (``controls: all``, the default) and
DQS sculpts at clip keyframes must bake, exit 0, on every Khronos skinned sample and on a
production-style character whose corrections are small (``bench/make_character.py``):
psdbake's own normalization may not lose a corrective (``above_one``, exact at the
examples, is every kernel's WPSD default). Through the installed command, with Python
warnings turned into errors.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, sample_params

from fixtures.truth import load_rig, truth_pose
from psdbake.rig.clips import sample_clip

pytestmark = pytest.mark.slow

EXE = Path(sys.executable).parent / "psdbake"
#: sample -> (file under ../shared/gltf-samples, the clip keys' stride)
SAMPLES = {
    "Fox": ("Fox/glTF-Binary/Fox.glb", 4),
    "CesiumMan": ("CesiumMan/glTF-Binary/CesiumMan.glb", 3),
    "RiggedFigure": ("RiggedFigure/glTF-Binary/RiggedFigure.glb", 2),
    "RiggedSimple": ("RiggedSimple/glTF-Binary/RiggedSimple.glb", 2),
}


def bake(glb: Path, spec: Path, out: Path) -> dict:
    run = subprocess.run(
        [str(EXE), "bake", str(glb), str(spec), "-o", str(out), "--json", "--quiet"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONWARNINGS": "error"},
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""
    return json.loads(run.stdout)


def keyframe_spec(glb: Path, folder: Path, stride: int, mesh: int = 0) -> Path:
    """A Gaussian WPSD spec over every stride-th key of the first clip (at most 12
    examples, rest-like keys dropped; a 25-point grid for clips of fewer than 9 keys) with
    DQS sculpts."""
    rig = load_rig(glb, mesh)
    clip = rig.clips[0]
    lines = ["psdbake: 1", f"mesh: {rig.mesh.index}", "solver:", "  method: wpsd"]
    lines += ["  kernel: gaussian", "examples:"]
    rest = rig.skeleton.rest_pose()
    kept = 0
    times = clip.keyframe_times()
    if times.size < 9:  # a few keys only: a 25-point grid, as bench/quality_real.py samples
        times = np.linspace(clip.start, clip.start + clip.duration, 25)
    for k, t in enumerate(times[1::stride]):
        pose = sample_clip(rig.skeleton, clip, [float(t)])
        if np.abs(pose.rotation - rest.rotation).max() < 1e-3 or kept == 12:
            continue
        np.save(folder / f"k{k}.npy", truth_pose(rig, pose).astype(np.float32))
        lines += [
            f"  - name: k{k}",
            f"    pose: {{animation: {clip.index}, time: {float(t)!r}}}",
            f"    sculpt: k{k}.npy",
        ]
        kept += 1
    spec = folder / "gaussian.yaml"
    spec.write_text("\n".join(lines) + "\n")
    return spec


@pytest.mark.parametrize(
    "sample", sample_params([ROOT.parent / "shared" / "gltf-samples" / s for s in SAMPLES])
)
def test_gaussian_wpsd_bakes_every_sample(sample: Path, tmp_path: Path) -> None:
    rel, stride = SAMPLES[sample.name]
    glb = sample.parent / rel
    report = bake(glb, keyframe_spec(glb, tmp_path, stride), tmp_path / "out.glb")
    assert report["ok"] and report["kernel"] == "gaussian"
    assert all(e["residual"] <= report["tolerance"] for e in report["examples"])


def test_gaussian_wpsd_bakes_the_small_correction_character(tmp_path: Path) -> None:
    from bench import make_character

    paths = make_character.write_case(tmp_path / "character")
    report = bake(paths["glb"], paths["gaussian"], tmp_path / "out.glb")
    assert report["ok"] and report["kernel"] == "gaussian"
    assert len(report["examples"]) == 17
    assert all(e["residual"] <= report["tolerance"] for e in report["examples"])

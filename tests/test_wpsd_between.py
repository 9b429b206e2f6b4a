"""WPSD's bound between the examples (issue 26, round 3), through the installed command.

Fox baked with the WPSD defaults (Gaussian) on every second key of Walk and Run, DQS
sculpts: leave-one-out picks 1.5 x the row mean and the cliff rule takes 1 x
(``sigma_scale`` in the report); over every key of every clip no vertex moves from
skinning further than 1.5 x 1.048 x b_i (b_i its largest posed sculpted corrective), some
vertex between the examples moves further than the plain 1.05 b_i, and every example is
within the tolerance.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, sample_params
from test_bake_bound import _moved

from fixtures.truth import load_rig, skinning_inputs, truth_pose
from psdbake.psd.bound import BETWEEN_FACTOR, BOUND_FACTOR
from psdbake.rig.clips import sample_clip
from psdbake.rig.skinning import lbs

pytestmark = pytest.mark.slow

EXE = Path(sys.executable).parent / "psdbake"
FOX = ROOT.parent / "shared" / "gltf-samples" / "Fox" / "glTF-Binary" / "Fox.glb"


def _spec(glb: Path, folder: Path) -> tuple[Path, np.ndarray]:
    """Every second key of Walk and Run (distinct poses only); the spec and b_i (V,)."""
    rig = load_rig(glb)
    lines = ["psdbake: 1", f"mesh: {rig.mesh.index}", "solver:", "  method: wpsd", "examples:"]
    seen = [rig.skeleton.rest_pose().rotation]
    limit = np.zeros(rig.mesh.vertex_count)
    for clip in (c for c in rig.clips if c.name in ("Walk", "Run")):
        for k, t in enumerate(clip.keyframe_times()[::2]):
            pose = sample_clip(rig.skeleton, clip, [float(t)])
            if any(np.abs(pose.rotation - r).max() < 1e-3 for r in seen):
                continue
            seen.append(pose.rotation)
            sculpt = truth_pose(rig, pose).astype(np.float32)
            mats, base = skinning_inputs(rig, pose)
            plain = lbs(base, rig.mesh.joints, rig.mesh.weights, mats)
            limit = np.maximum(limit, np.linalg.norm(sculpt - plain, axis=1))
            name = f"{clip.name}{k}"
            np.save(folder / f"{name}.npy", sculpt)
            lines += [
                f"  - name: {name}",
                f"    pose: {{animation: {clip.index}, time: {float(t)!r}}}",
                f"    sculpt: {name}.npy",
            ]
    spec = folder / "spec.yaml"
    spec.write_text("\n".join(lines) + "\n")
    return spec, limit


@pytest.mark.parametrize("sample", sample_params([FOX]))
def test_fox_moves_past_the_plain_bound_between_its_examples_only(sample, tmp_path) -> None:
    spec, limit = _spec(sample, tmp_path)
    out = tmp_path / "out.glb"
    run = subprocess.run(
        [str(EXE), "bake", str(sample), str(spec), "-o", str(out), "--json", "--quiet"],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["kernel"] == "gaussian" and report["sigma_scale"] == 1.0
    assert all(e["residual"] <= report["tolerance"] for e in report["examples"])
    moved, diag = _moved(out)
    slack = 2e-4 * diag  # the bake's tolerance (1e-4 diag) covers float32 and the encoding
    assert np.all(moved <= BETWEEN_FACTOR * BOUND_FACTOR * limit + slack)
    assert np.any(moved > 1.05 * limit + slack)  # looser than the plain bound somewhere

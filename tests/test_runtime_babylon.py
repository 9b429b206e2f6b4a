"""Babylon.js (NullEngine, @babylonjs/core + loaders pinned in tests/node) with psdbake's
live drivers (runtime/js/babylon.js): the MorphTargetManager influences the adapter sets
from onBeforeRenderObservable equal psdbake's drivers (``drive_pose``) at the pose Babylon
holds, within 1e-9, on the Fox and CesiumMan bakes of tests/live_rigs.py:

- clip poses played by Babylon's animation groups (Babylon's node rotations there are
  psdbake's clip sampling within 1e-3 rad, so the adapter reads the pose Babylon plays);
- cross-fade poses (two clips slerped 50/50) and procedural poses (random joint rotations)
  set on the nodes.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import require_samples
from live_rigs import RIGS, bake_live_rig
from scipy.spatial.transform import Rotation, Slerp

from psdbake.bake.spec.rigging import load_rig
from psdbake.bake.write.live import drive_pose
from psdbake.gltf.document import load
from psdbake.rig.clips import find_clip, sample_clip

pytestmark = pytest.mark.samples
CLIPS = {"Fox": [("Walk", 0.3), ("Run", 0.2), ("Survey", 1.0)], "CesiumMan": [("animation_0", 0.7)]}
FADES = {"Fox": ("Walk", "Run"), "CesiumMan": ("animation_0", "animation_0")}


@pytest.fixture(scope="module")
def bakes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    require_samples()
    root = tmp_path_factory.mktemp("liveb")
    return {name: bake_live_rig(rig, root / name) for name, rig in RIGS.items()}


def _locals_jobs(model: str, rig, rng: np.random.Generator) -> list[dict]:
    """Cross-fades (50/50 slerp of two clips' local rotations, lerp of translations) and
    procedural poses (driver joints turned by random rotations, sd 0.3 rad per axis)."""
    a, b = (find_clip(rig.clips, n) for n in FADES[model])
    jobs = []
    for t in (0.15, 0.4, 0.65):
        pa = sample_clip(rig.skeleton, a, np.array([t]))
        pb = sample_clip(rig.skeleton, b, np.array([t + (0.3 if a is b else 0.0)]))
        locals_ = {}
        for n in sorted(set(a.nodes) | set(b.nodes)):
            pair = Rotation.from_quat([pa.rotation[0, n], pb.rotation[0, n]])
            q = Slerp([0.0, 1.0], pair)(0.5).as_quat()
            tr = 0.5 * (pa.translation[0, n] + pb.translation[0, n])
            locals_[str(n)] = [*q.tolist(), *tr.tolist()]
        jobs.append({"locals": locals_})
    for _ in range(3):
        locals_ = {}
        for n in rig.skin.joints[1:]:
            n = int(n)
            rest = Rotation.from_quat(rig.skeleton.rest_rotation[n])
            q = (rest * Rotation.from_rotvec(rng.normal(0, 0.3, 3))).as_quat()
            locals_[str(n)] = [*q.tolist(), *rig.skeleton.rest_translation[n].tolist()]
        jobs.append({"locals": locals_})
    return jobs


@pytest.mark.parametrize("model", list(RIGS))
def test_babylon_weights_equal_drive(
    model: str, bakes: dict[str, Path], node_tools: Path, tmp_path: Path
) -> None:
    doc = load(bakes[model])
    rig = load_rig(doc, 0)
    block = doc.json["meshes"][rig.mesh.index]["extras"]["psdbake"]
    first = block["targets"]["first"]
    jobs = [
        {"clip": c, "clipIndex": find_clip(rig.clips, c).index, "time": t} for c, t in CLIPS[model]
    ]
    jobs += _locals_jobs(model, rig, np.random.default_rng(3))
    path = tmp_path / "jobs.json"
    path.write_text(json.dumps(jobs))
    done = subprocess.run(
        ["node", str(node_tools / "babylon_live.mjs"), str(bakes[model]), str(path)],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout)
    assert out["selfTest"][0]["ok"], out["selfTest"]
    controls = {str(c["node"]) for c in block["drivers"]["controls"]}
    assert controls <= set(out["jobs"][0]["locals"])  # Babylon holds every control node
    worst, on = 0.0, 0
    for job, result in zip(jobs, out["jobs"], strict=True):
        pose = rig.skeleton.rest_pose()
        for n, v in result["locals"].items():
            pose = pose.with_rotation(int(n), np.asarray(v[:4])).with_translation(
                int(n), np.asarray(v[4:])
            )
        if "clip" in job:  # Babylon plays the clip as psdbake samples it, to 1e-3 rad
            # (measured: up to 7.2e-4 rad on CesiumMan, 3.9e-4 on Fox)
            clip = find_clip(rig.clips, job["clip"])
            ref = sample_clip(rig.skeleton, clip, np.array([job["time"]]))
            for n in clip.nodes:
                dot = abs(float(np.dot(ref.rotation[0, n], pose.rotation[0, n])))
                assert dot >= np.cos(1e-3 / 2), (job, n, dot)
        driven = drive_pose(block, rig.mesh, rig.skeleton, pose, rig.mesh_node)
        expected = driven.weights[rig.mesh_node][0, first:]
        got = np.asarray(result["influences"][first : first + len(expected)])
        worst = max(worst, float(np.abs(got - expected).max()))
        on += int(np.abs(expected).max() > 1e-3)
    print(f"{model}: Babylon vs drive_pose weights, max |diff| {worst:.3g} over {len(jobs)} poses")
    assert worst <= 1e-9
    assert on >= len(jobs) // 2  # most of these poses switch a corrective on

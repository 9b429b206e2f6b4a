"""psdbake's posed meshes against three.js (an independent engine) on every skinned sample.

For each skinned sample file, one node process (tests/node/three_pose.mjs) poses every
SkinnedMesh with three's GLTFLoader + AnimationMixer at all requested clip times and prints the
skinned vertices. Common space: three's ``SkinnedMesh.getVertexPosition`` (morphs, then
``applyBoneTransform``) with GLTFLoader's identity bindMatrix is exactly the glTF skinning
result in world space with the skinned node's own transform ignored, i.e. what
``pose_mesh`` returns; no mapping is needed. Three builds one SkinnedMesh per primitive; its
association (node, mesh, primitive) selects the slice ``primitive_ranges[primitive]``.

Times per clip: 0, a time strictly between two keys, the middle, the end, and past the end
(clamp). Plus the rest pose. Tolerance: 1e-5 of the posed mesh's bounding-box diagonal
(three keeps keyframes, interpolation buffers and vertices in float32).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import sample_files

from psdbake.gltf.document import load
from psdbake.rig.clips import read_clips, sample_clip
from psdbake.rig.evaluate import pose_mesh_frames
from psdbake.rig.mesh import read_mesh
from psdbake.rig.skeleton import read_skeleton, read_skin

TOLERANCE = 1e-5  # of the bounding-box diagonal


def _skinned_samples() -> list[Path]:
    out = []
    for path in sample_files():
        if path.suffix == ".gltf":
            has_skins = bool(json.loads(path.read_text(encoding="utf-8")).get("skins"))
        else:
            has_skins = bool(load(path).json.get("skins"))
        if has_skins:
            out.append(path)
    return out


SKINNED = _skinned_samples()


def _times(clip) -> list[float]:
    keys = clip.keyframe_times()
    d = clip.duration
    between = float((keys[len(keys) // 3] + keys[len(keys) // 3 + 1]) / 2) if keys.size > 1 else 0
    return sorted({0.0, between, d / 2, d, d + 0.25})


def _run_three(node_dir: Path, path: Path, jobs: list[dict]) -> dict:
    proc = subprocess.run(
        ["node", str(node_dir / "three_pose.mjs"), str(path), json.dumps(jobs)],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.parametrize(
    "path", SKINNED or [None], ids=[str(p.relative_to(p.parents[2])) for p in SKINNED] or ["none"]
)
def test_pose_matches_three(path: Path | None, node_tools: Path, samples_dir: Path) -> None:
    if path is None:
        pytest.skip("no skinned samples")
    doc = load(path)
    skeleton = read_skeleton(doc)
    clips = read_clips(doc)
    jobs = [{"clip": None, "times": [0.0]}]
    jobs += [{"clip": c.index, "times": _times(c)} for c in clips]
    three = _run_three(node_tools, path, jobs)
    assert three["meshes"], "three.js found no skinned mesh"

    poses = [skeleton.rest_pose()] + [sample_clip(skeleton, c, j["times"])
                                       for c, j in zip(clips, jobs[1:], strict=True)]
    frame_of = []  # (job index, frame index) in three's output order
    for ji, job in enumerate(jobs):
        frame_of += [(ji, fi) for fi in range(len(job["times"]))]
    assert len(frame_of) == len(three["frames"])

    worst = 0.0
    cache: dict[int, tuple] = {}
    for mi, entry in enumerate(three["meshes"]):
        node = entry["node"]
        if node not in cache:
            mesh = read_mesh(doc, entry["mesh"], node=node)
            skin = read_skin(doc, mesh.skin)
            cache[node] = (mesh, [pose_mesh_frames(mesh, skeleton, skin, p, node)
                                  for p in poses])
        mesh, ours = cache[node]
        start, stop = mesh.primitive_ranges[entry["primitive"]]
        assert entry["vertices"] == stop - start
        for (ji, fi), frame in zip(frame_of, three["frames"], strict=True):
            theirs = np.asarray(frame["positions"][mi]).reshape(-1, 3)
            mine = ours[ji][fi][start:stop]
            diag = float(np.linalg.norm(mine.max(axis=0) - mine.min(axis=0)))
            err = float(np.abs(mine - theirs).max()) / diag
            worst = max(worst, err)
            assert err <= TOLERANCE, (
                f"node {node} primitive {entry['primitive']} clip {frame['clip']} "
                f"t={frame['time']}: max error {err:.3g} of the diagonal"
            )
    print(f"{path.name}: {len(three['meshes'])} skinned meshes, {len(frame_of)} frames, "
          f"max error {worst:.3g} of the bbox diagonal")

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

Beyond the Khronos samples (all LINEAR, no morphs on skinned meshes): the project fixtures
(fixtures/*/*.glb; morphs.glb animates morph weights on a skinned mesh), and STEP and
CUBICSPLINE variants of fixtures and samples written to a temporary folder (every sampler
rewritten, with random tangents), so every interpolation is checked against three's.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import sample_files, sample_params

from psdbake.gltf.accessors import read_accessor
from psdbake.gltf.document import load, save
from psdbake.gltf.encoding import add_accessor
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
FIXTURES = sorted((Path(__file__).resolve().parent.parent / "fixtures").glob("*/*.glb"))


def _ids(paths: list[Path]) -> list[str]:
    return [str(p.relative_to(p.parents[2])) for p in paths]


def _times(clip) -> list[float]:
    keys = clip.keyframe_times()
    d = clip.duration
    between = float((keys[len(keys) // 3] + keys[len(keys) // 3 + 1]) / 2) if keys.size > 1 else 0
    return sorted({0.0, between, d / 2, d, d + 0.25})


def _run_three(node_dir: Path, path: Path, jobs: list[dict]) -> dict:
    proc = subprocess.run(
        ["node", str(node_dir / "three_pose.mjs"), str(path), json.dumps(jobs)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def compare_with_three(node_dir: Path, path: Path) -> float:
    """Pose every skinned mesh of ``path`` with psdbake and three.js; return the worst error
    (fraction of the bounding-box diagonal), asserting it is within TOLERANCE."""
    doc = load(path)
    skeleton = read_skeleton(doc)
    clips = read_clips(doc)
    jobs = [{"clip": None, "times": [0.0]}]
    jobs += [{"clip": c.index, "times": _times(c)} for c in clips]
    three = _run_three(node_dir, path, jobs)
    assert three["meshes"], "three.js found no skinned mesh"

    poses = [skeleton.rest_pose()] + [
        sample_clip(skeleton, c, j["times"]) for c, j in zip(clips, jobs[1:], strict=True)
    ]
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
            cache[node] = (mesh, [pose_mesh_frames(mesh, skeleton, skin, p, node) for p in poses])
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
    print(
        f"{path.name}: {len(three['meshes'])} skinned meshes, {len(frame_of)} frames, "
        f"max error {worst:.3g} of the bbox diagonal"
    )
    return worst


def _id(path: Path) -> str:
    return str(path.relative_to(path.parents[2]))


@pytest.mark.parametrize("path", sample_params(SKINNED, ids=_id))
def test_pose_matches_three(path: Path, node_tools: Path, samples_dir: Path) -> None:
    compare_with_three(node_tools, path)


@pytest.mark.parametrize("path", FIXTURES, ids=_ids(FIXTURES))  # committed: never empty
def test_fixture_pose_matches_three(path: Path, node_tools: Path) -> None:
    compare_with_three(node_tools, path)


def _rewrite_samplers(doc, interpolation: str, seed: int) -> None:
    """Switch every sampler of ``doc`` to ``interpolation`` in place. CUBICSPLINE outputs are
    (in-tangent, value, out-tangent) per key with random tangents of the values' scale;
    rotation tangents are kept small so the normalized spline stays a sensible rotation."""
    rng = np.random.default_rng(seed)
    for anim in doc.json.get("animations", []):
        paths = {ch["sampler"]: ch["target"]["path"] for ch in anim["channels"]}
        for si, sampler in enumerate(anim["samplers"]):
            sampler["interpolation"] = interpolation
            if interpolation != "CUBICSPLINE":
                continue
            values = read_accessor(doc, sampler["output"])
            flat = values.reshape(len(read_accessor(doc, sampler["input"])), -1)
            spread = 0.3 if paths.get(si) == "rotation" else 1.0
            scale = spread * (np.abs(flat).max() + 1e-3)
            a = rng.normal(0, scale, flat.shape)
            b = rng.normal(0, scale, flat.shape)
            triplets = np.stack([a, flat, b], axis=1).reshape(-1, *values.shape[1:])
            if values.ndim == 1:
                triplets = triplets.reshape(-1)
            sampler["output"] = add_accessor(doc, triplets)


INTERPOLATED = [
    *(pytest.param(p, id=_id(p)) for p in FIXTURES if p.suffix == ".glb"),
    *sample_params((p for p in SKINNED if p.suffix == ".glb"), ids=_id),
]


@pytest.mark.parametrize("interpolation", ["STEP", "CUBICSPLINE"])
@pytest.mark.parametrize("path", INTERPOLATED)
def test_interpolation_matches_three(
    path: Path, interpolation: str, node_tools: Path, tmp_path: Path
) -> None:
    doc = load(path)
    _rewrite_samplers(doc, interpolation, seed=len(path.name))
    out = tmp_path / f"{path.stem}_{interpolation}.glb"
    save(doc, out)
    compare_with_three(node_tools, out)

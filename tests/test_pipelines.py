"""Files from real pipelines: the real gltf-transform (tests/node, pinned) rewrites the samples
and a psdbake output with each of its common commands, and psdbake must read, pose, bake and
re-bake every result.

Inputs: Fox (GLB), CesiumMan (.gltf + .bin) and a psdbake bake of Fox (three DQS sculpts on
its busiest joint). Transforms: ``draco``, ``meshopt``, ``quantize``, ``optimize``, ``weld``,
``reorder``, ``prune``, ``dedup``, ``resample`` (CLI defaults; ``optimize`` with
``--texture-compress false`` so no texture encoder is needed). Each file is made once per
session (module fixture), with a reference copy decoded by glTF Transform itself
(tests/node/decode.mjs: read with its Draco and meshopt decoders, written uncompressed).

Checked per file:
- psdbake's decode poses exactly like glTF Transform's (rest + 7 times per clip; measured
  0.0; asserted within 1e-6 of the bounding-box diagonal, far below the finest quantization
  step gltf-transform uses, 14 bits = 6e-5 of the range);
- a bake (DQS sculpts made on the file itself, so in its vertex order) meets its tolerance,
  and re-baking that output gives the same targets and poses (no duplication);
- for the transformed psdbake output: the bake replaces the previous one (strip by name),
  every output is validator-clean (no error or warning the input lacked), and three.js plays
  it like psdbake within 1e-5 of the diagonal;
- three.js plays each transformed psdbake output (its glTF Transform decode) like psdbake,
  within 1e-5 of the diagonal (Draco: within its weight quantization, see THREE);
- `psdbake pose` on each compressed file writes exactly the rest pose of the reference;
- the transformed psdbake output still plays like the original bake, as vertex sets
  (weld/reorder/draco/optimize renumber vertices): within 1e-6 of the diagonal after the
  lossless transforms, within each lossy transform's own error (below).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import test_rig_three
from conftest import MISSING_NODE, NODE_DIR, ROOT, SAMPLES, require_samples
from gltf_validator import validate_many
from scipy.spatial import cKDTree
from test_bake_fixtures import _errors_and_warnings
from test_rig_three import compare_with_three

from psdbake.bake.pipeline import bake_file
from psdbake.gltf.container import build_glb, parse_glb
from psdbake.gltf.document import load
from psdbake.rig.clips import read_clips, sample_clip
from psdbake.rig.evaluate import pose_mesh_frames
from psdbake.rig.mesh import read_mesh
from psdbake.rig.skeleton import read_skeleton, read_skin

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.truth import lbs_pose  # noqa: E402
from fixtures.truth import load_rig as load_truth_rig  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.samples]

GLTF_TRANSFORM = NODE_DIR / "node_modules" / ".bin" / "gltf-transform"
TRANSFORMS = ["draco", "meshopt", "quantize", "optimize", "weld", "reorder", "prune", "dedup"]
TRANSFORMS += ["resample"]
EXTRA_ARGS = {"optimize": ["--texture-compress", "false"]}
SOURCES = {
    "Fox": "Fox/glTF-Binary/Fox.glb",
    "CesiumMan": "CesiumMan/glTF/CesiumMan.gltf",
}
INPUTS = [*SOURCES, "FoxBaked"]
CASES = [(i, t) for i in INPUTS for t in TRANSFORMS]

# three.js against psdbake on a bake of a transformed file, fraction of the diagonal (1e-5
# unless listed). Draco stores skin weights at 12 bits (gltf-transform default), so they no
# longer sum to 1 exactly (measured: off by up to 1.2e-4, half a step); three.js
# renormalizes float weights on load, psdbake uses them as stored: the two may differ by
# about a weight step (2^-12 = 2.4e-4) times a vertex's lever (measured 5.2e-5).
THREE = {"draco": 2.5e-4}

# Fraction of the bounding-box diagonal by which a transformed psdbake output may pose away
# from the original bake (measured on this file, then rounded up).
LOSSLESS = 1e-6
SURVIVES = {
    # gltf-transform's quantize defaults: 14-bit positions (half a step: 3e-5 of the
    # diagonal) and 8-bit skin weights (half a step, 1/510, times a vertex's distance to its
    # joints, at most half the diagonal: 1e-3); meshopt and optimize quantize the same way.
    "quantize": 1e-3,
    "meshopt": 1e-3,
    "optimize": 1e-3,  # plus weld + simplify, which keeps the surviving vertices' positions
    "draco": 2e-4,  # 14-bit positions, 12-bit weights (half a step 1.2e-4 x the lever)
    "resample": 2e-3,  # drops keys within gltf-transform's resample tolerance (1e-4 rel.)
}


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, f"{' '.join(cmd)}: {proc.stderr[-2000:]}"


def _spec_for(path: Path, folder: Path) -> Path:
    """A spec with three sculpts made on ``path`` itself (so in its vertex order).

    Sculpt = LBS at the pose plus a bulge along +y of 1% of the diagonal, scaled by the skin
    weight of the joint (quantized files have scaled joint matrices, so the DQS truth of the
    other tests is not defined there). Joint: the one carrying the most skin weight.
    """
    from scipy.spatial.transform import Rotation

    rig = load_truth_rig(path)
    mesh = rig.mesh
    totals = np.bincount(mesh.joints.ravel(), mesh.weights.ravel(), len(rig.skin.joints))
    slot = int(np.argmax(totals[1:]) + 1)
    joint = int(rig.skin.joints[slot])
    carried = (mesh.weights * (mesh.joints == slot)).sum(axis=1)
    bulge = 0.01 * rig.bbox_diagonal() * carried[:, None] * np.array([0.0, 1.0, 0.0])
    rest = Rotation.from_quat(rig.skeleton.rest_rotation[joint])
    lines = ["psdbake: 1", f"mesh: {mesh.index}", "controls:", f"  - joint: {joint}"]
    lines.append("examples:")
    for k, (axis, angle) in enumerate([("x", 40), ("z", 50), ("x", -35)]):
        local = (rest * Rotation.from_euler(axis, angle, degrees=True)).as_quat()
        pose = rig.skeleton.rest_pose().with_rotation(joint, local)
        np.save(folder / f"s{k}.npy", (lbs_pose(rig, pose) + (k + 1) * bulge).astype(np.float32))
        lines += [
            f"  - name: ex{k}",
            f"    pose: {{joints: {{{joint}: {{quaternion: {local.tolist()}}}}}}}",
            f"    sculpt: s{k}.npy",
        ]
    spec = folder / "spec.yaml"
    spec.write_text("\n".join(lines) + "\n")
    return spec


@pytest.fixture(scope="module")
def matrix(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], Path]:
    """Every (input, transform) file, and beside each its glTF Transform decode (.ref.glb)."""
    require_samples()
    if shutil.which("node") is None or not GLTF_TRANSFORM.exists():
        pytest.skip(f"{MISSING_NODE}: gltf-transform")
    root = tmp_path_factory.mktemp("pipelines")
    sources = {name: SAMPLES / rel for name, rel in SOURCES.items()}
    baked = root / "FoxBaked"
    baked.mkdir()
    bake_file(sources["Fox"], _spec_for(sources["Fox"], baked), baked / "FoxBaked.glb")
    sources["FoxBaked"] = baked / "FoxBaked.glb"
    files = {(i, t): root / f"{i}.{t}.glb" for i, t in CASES}
    jobs = [
        [str(GLTF_TRANSFORM), t, str(sources[i]), str(files[i, t]), *EXTRA_ARGS.get(t, [])]
        for i, t in CASES
    ]
    with ThreadPoolExecutor(2) as pool:  # two cores: node start-up dominates each run
        list(pool.map(_run, jobs))
        refs = [
            ["node", str(NODE_DIR / "decode.mjs"), str(f), str(f.with_suffix(".ref.glb"))]
            for f in files.values()
        ]
        list(pool.map(_run, refs))
    files.update({(i, "source"): p for i, p in sources.items()})
    return files


def posed_frames(path: Path) -> np.ndarray:
    """(frames, V, 3): rest, then 7 times per clip across each clip, of the skinned mesh."""
    doc = load(path)
    skeleton = read_skeleton(doc)
    node = next(i for i, n in enumerate(doc.json["nodes"]) if "skin" in n and "mesh" in n)
    mesh = read_mesh(doc, doc.json["nodes"][node]["mesh"], node=node)
    skin = read_skin(doc, mesh.skin)
    frames = [pose_mesh_frames(mesh, skeleton, skin, skeleton.rest_pose(), node)]
    for clip in read_clips(doc):
        times = np.linspace(0.0, clip.duration, 7)
        frames.append(
            pose_mesh_frames(mesh, skeleton, skin, sample_clip(skeleton, clip, times), node)
        )
    return np.concatenate(frames)


def _diagonal(frames: np.ndarray) -> float:
    return float(np.linalg.norm(frames[0].max(axis=0) - frames[0].min(axis=0)))


@pytest.mark.parametrize(("source", "transform"), CASES, ids=[f"{i}-{t}" for i, t in CASES])
def test_reads_like_gltf_transform(
    source: str, transform: str, matrix: dict, node_tools: Path
) -> None:
    path = matrix[source, transform]
    ours, theirs = posed_frames(path), posed_frames(path.with_suffix(".ref.glb"))
    assert ours.shape == theirs.shape
    gap = np.abs(ours - theirs).max() / _diagonal(theirs)
    print(f"{source}-{transform}: psdbake vs gltf-transform decode {gap:.3g} of the diagonal")
    assert gap <= 1e-6
    assert np.abs(ours).max() > 0  # never the all-zero mesh of an undecoded file


@pytest.mark.parametrize(("source", "transform"), CASES, ids=[f"{i}-{t}" for i, t in CASES])
def test_bakes_and_rebakes(
    source: str,
    transform: str,
    matrix: dict,
    node_tools: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    path = matrix[source, transform]
    spec = _spec_for(path, tmp_path)
    first, second = tmp_path / "first.glb", tmp_path / "second.glb"
    report = bake_file(path, spec, first)
    assert report.targets_added == 3 + report.constant_target  # weights: unit
    assert report.max_bake_error <= report.tolerance
    assert report.rebaked == (source == "FoxBaked")
    compressed = transform in ("draco", "meshopt", "optimize")
    assert any("output is written uncompressed" in w for w in report.warnings) == compressed
    again = bake_file(first, spec, second)
    assert again.rebaked and again.total_targets == report.total_targets
    assert np.array_equal(posed_frames(first), posed_frames(second))
    out = load(first)
    assert not {"KHR_draco_mesh_compression", "EXT_meshopt_compression"} & set(
        out.json.get("extensionsUsed", [])
    )
    reports = validate_many([path.with_suffix(".ref.glb"), first, second], node_tools)
    allowed = _errors_and_warnings(reports[path.with_suffix(".ref.glb").resolve()])
    assert _errors_and_warnings(reports[first.resolve()]) <= allowed
    assert _errors_and_warnings(reports[second.resolve()]) <= allowed
    if source == "FoxBaked":
        tolerance = THREE.get(transform, 1e-5)
        monkeypatch.setattr(test_rig_three, "TOLERANCE", tolerance)
        assert compare_with_three(node_tools, first) <= tolerance


@pytest.mark.parametrize("transform", TRANSFORMS)
def test_psdbake_output_survives(transform: str, matrix: dict, node_tools: Path) -> None:
    """The transformed bake plays like the bake, as vertex sets (per frame, both ways)."""
    original = posed_frames(matrix["FoxBaked", "source"])
    moved = posed_frames(matrix["FoxBaked", transform])
    assert moved.shape[0] == original.shape[0]
    diag = _diagonal(original)
    worst = 0.0
    for a, b in zip(original, moved, strict=True):
        there = cKDTree(a).query(b)[0].max()  # every moved vertex sits on an original one
        back = 0.0 if transform == "optimize" else cKDTree(b).query(a)[0].max()  # simplified
        worst = max(worst, there, back)
    print(f"FoxBaked-{transform}: survives within {worst / diag:.3g} of the diagonal")
    assert worst / diag <= SURVIVES.get(transform, LOSSLESS), worst / diag
    # extras.psdbake read back by name (format 2): the same targets and clips with curves
    from psdbake.bake.curves.readback import read_bake

    before = read_bake(load(matrix["FoxBaked", "source"]))
    after = read_bake(load(matrix["FoxBaked", transform]))
    assert after.target_names == before.target_names
    assert sorted(after.clips()) == sorted(before.clips())


@pytest.mark.parametrize("transform", TRANSFORMS)
def test_three_plays_the_transformed_bake(
    transform: str, matrix: dict, node_tools: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """three.js plays the transformed psdbake output (its glTF Transform decode, which
    psdbake reads exactly like the compressed file) like psdbake does."""
    tolerance = THREE.get(transform, 1e-5)
    monkeypatch.setattr(test_rig_three, "TOLERANCE", tolerance)
    path = matrix["FoxBaked", transform].with_suffix(".ref.glb")
    assert compare_with_three(node_tools, path) <= tolerance


COMPRESSED = [(i, t) for i in INPUTS for t in ("draco", "meshopt", "optimize")]


@pytest.mark.parametrize(
    ("source", "transform"), COMPRESSED, ids=[f"{i}-{t}" for i, t in COMPRESSED]
)
def test_pose_command_reads_compressed_files(
    source: str, transform: str, matrix: dict, node_tools: Path, tmp_path: Path
) -> None:
    """`psdbake pose` on the compressed file writes the rest pose of glTF Transform's decode."""
    path = matrix[source, transform]
    out = tmp_path / "rest.npy"
    exe = Path(sys.executable).parent / "psdbake"
    proc = subprocess.run(
        [str(exe), "pose", str(path), "-o", str(out)], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr
    want = posed_frames(path.with_suffix(".ref.glb"))[0]
    assert np.array_equal(np.load(out), want.astype(np.float32))


def test_meshopt_output_is_read_by_gltf_transform(
    matrix: dict, node_tools: Path, tmp_path: Path
) -> None:
    """`output.compression: meshopt`: validator-clean, and glTF Transform's decoder reads
    exactly what psdbake wrote (and reads back)."""
    src = matrix["Fox", "source"]
    spec = _spec_for(src, tmp_path)
    spec.write_text(spec.read_text() + "output:\n  compression: meshopt\n")
    out = tmp_path / "out.glb"
    bake_file(src, spec, out)
    assert load(out).decoded == ["EXT_meshopt_compression"]
    ref = tmp_path / "out.ref.glb"
    _run(["node", str(NODE_DIR / "decode.mjs"), str(out), str(ref)])
    assert np.array_equal(posed_frames(out), posed_frames(ref))
    reports = validate_many([src, out], node_tools)
    assert _errors_and_warnings(reports[out.resolve()]) <= _errors_and_warnings(
        reports[src.resolve()]
    )


@pytest.mark.parametrize("transform", ["draco", "meshopt"])
def test_a_corrupt_stream_is_an_input_error(
    transform: str, matrix: dict, node_tools: Path, tmp_path: Path
) -> None:
    """Zeroed compressed bytes: exit 2 naming the extension, never a wrong mesh."""
    gltf_raw, blob = parse_glb(matrix["Fox", transform].read_bytes())
    gltf = json.loads(gltf_raw)
    blob = bytearray(blob)
    for view in gltf["bufferViews"]:
        ext = view.get("extensions", {}).get("EXT_meshopt_compression")
        if ext:
            start = ext.get("byteOffset", 0)
            blob[start : start + ext["byteLength"]] = bytes(ext["byteLength"])
    for mesh in gltf["meshes"]:
        for prim in mesh["primitives"]:
            draco = prim.get("extensions", {}).get("KHR_draco_mesh_compression")
            if draco:
                view = gltf["bufferViews"][draco["bufferView"]]
                start = view.get("byteOffset", 0)
                blob[start : start + view["byteLength"]] = bytes(view["byteLength"])
    bad = tmp_path / "bad.glb"
    bad.write_bytes(build_glb(json.dumps(gltf).encode(), bytes(blob)))
    exe = Path(sys.executable).parent / "psdbake"
    proc = subprocess.run(
        [str(exe), "pose", str(bad), "-o", str(tmp_path / "p.npy")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    name = "KHR_draco_mesh_compression" if transform == "draco" else "EXT_meshopt_compression"
    assert name in proc.stderr and "cannot decode" in proc.stderr
    assert not (tmp_path / "p.npy").exists()

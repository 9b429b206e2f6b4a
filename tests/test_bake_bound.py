"""The bound of issue 9 through the installed command: on the random-pose chain rig,
baked with every kernel at the defaults, no vertex moves from LBS further than 1.05x the
largest posed corrective any sculpt gave it (plus the bake's own tolerance)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fixtures.chain import BONES, ChainCase, example_rotations, write_case  # noqa: E402
from fixtures.truth import load_rig, skinning_inputs  # noqa: E402
from psdbake.bake.write.channels import sample_existing  # noqa: E402
from psdbake.bake.write.document import read_channel  # noqa: E402
from psdbake.rig.clips import sample_clip  # noqa: E402
from psdbake.rig.skeleton import joint_matrices  # noqa: E402
from psdbake.rig.skinning import blend_matrices, lbs  # noqa: E402

pytestmark = pytest.mark.slow

CASE = ChainCase(vertices=2_000, clip_seconds=4.0)
FACTOR = 1.05


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> tuple[Path, dict[str, Path], np.ndarray]:
    folder = tmp_path_factory.mktemp("chain")
    paths = write_case(folder, CASE)
    rig = load_rig(paths["glb"])
    nodes = [rig.skeleton.names.index(b) for b in BONES]
    bound = np.zeros(rig.mesh.vertex_count)
    for k, q in enumerate(example_rotations(CASE)):
        pose = rig.skeleton.rest_pose()
        for node, quat in zip(nodes, q, strict=True):
            pose = pose.with_rotation(node, quat)
        mats, base = skinning_inputs(rig, pose)
        plain = lbs(base, rig.mesh.joints, rig.mesh.weights, mats)
        sculpt = np.load(folder / "sculpts" / f"ex_{k:02d}.npy").astype(np.float64)
        bound = np.maximum(bound, np.linalg.norm(sculpt - plain, axis=1))
    return folder, paths, bound


def _moved(out: Path) -> tuple[np.ndarray, float]:
    """max over every clip key of |L_i(t) delta_i(t)| (V,), and the bbox diagonal."""
    from psdbake.gltf.document import load

    rig = load_rig(out)
    doc = load(out)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    first = block["targets"]["first"]
    targets = np.stack([t["POSITION"] for t in rig.mesh.targets[first:]])
    moved = np.zeros(rig.mesh.vertex_count)
    for clip in rig.clips:
        anim = doc.json["animations"][clip.index]
        index = next(
            c for c, ch in enumerate(anim["channels"]) if ch["target"]["path"] == "weights"
        )
        channel = read_channel(doc, clip.index, index)
        keys = channel.times.astype(np.float64)[::3]
        w = sample_existing(channel, keys)[:, first:]
        pose = sample_clip(rig.skeleton, clip, keys)
        mats = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))
        for t in range(keys.size):
            delta = np.tensordot(w[t], targets, axes=1)
            lin = blend_matrices(rig.mesh.joints, rig.mesh.weights, mats[t])[:, :, :3]
            moved = np.maximum(moved, np.linalg.norm(np.einsum("vab,vb->va", lin, delta), axis=1))
    return moved, rig.bbox_diagonal()


@pytest.mark.parametrize("method", ["psd", "wpsd"])
@pytest.mark.parametrize("kernel", ["gaussian", "wendland", "inverse_multiquadric"])
def test_no_vertex_beyond_the_bound(chain, method: str, kernel: str, tmp_path: Path) -> None:
    folder, paths, bound = chain
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        paths[method].read_text().replace("kernel: gaussian", f"kernel: {kernel}")
        .replace("sculpts/", f"{folder}/sculpts/")
        + "output:\n  max_targets: 256\n"  # as the issue baked it
    )  # fmt: skip
    out = tmp_path / "out.glb"
    run = subprocess.run(
        [sys.executable, "-m", "psdbake", "bake", str(paths["glb"]), str(spec), "-o", str(out),
         "--quiet"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    moved, diag = _moved(out)
    # the bake's own tolerance (1e-4 diag) covers float32 storage and the WPSD encoding
    slack = 2e-4 * diag
    beyond = moved > FACTOR * bound + slack
    assert not beyond.any(), (int(beyond.sum()), float(np.max(moved - FACTOR * bound)) / diag)


def _bake_wpsd(chain, tmp_path: Path, solver: str) -> tuple[np.ndarray, np.ndarray, float, dict]:
    import json

    folder, paths, bound = chain
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        paths["wpsd"].read_text().replace("  kernel: gaussian\n", solver)
        .replace("sculpts/", f"{folder}/sculpts/")
        + "output:\n  max_targets: 256\n"
    )  # fmt: skip
    out, report = tmp_path / "out.glb", tmp_path / "report.json"
    run = subprocess.run(
        [sys.executable, "-m", "psdbake", "bake", str(paths["glb"]), str(spec), "-o", str(out),
         "--report", str(report), "--quiet"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    moved, diag = _moved(out)
    return moved, bound, diag, json.loads(report.read_text())


# the failing configuration: Gaussian WPSD, weights normalized only above one, no
# fade; one wide sigma for every vertex (since issue 26 the Gaussian's sigma: auto grid,
# 0.5-1.5 x each row's mean, no longer rings on the chain even without the falloff)
EXPLODING = "  kernel: gaussian\n  sigma: 1.5\n  normalize: above_one\n  falloff: none\n"


def test_solver_bound_is_what_holds_an_exploding_wpsd_within_the_bound(chain, tmp_path) -> None:
    moved, bound, diag, report = _bake_wpsd(chain, tmp_path, EXPLODING)
    beyond = moved > FACTOR * bound + 2e-4 * diag
    assert not beyond.any(), (int(beyond.sum()), float(np.max(moved / np.maximum(bound, 1e-9))))
    assert report["bounded_vertices"] > 0  # it acted, and the report says so


def test_without_solver_bound_the_same_bake_leaves_the_bound(chain, tmp_path) -> None:
    """The contrast: the property above is the bound's doing, not the rig's."""
    moved, bound, diag, report = _bake_wpsd(chain, tmp_path, EXPLODING + "  bound: false\n")
    # more than 50 of 2,000 beyond at this sigma; the bound's own test: none
    assert (moved > FACTOR * bound + 2e-4 * diag).sum() > 50
    assert report["bounded_vertices"] is None

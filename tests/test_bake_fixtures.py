"""Bakes whose right answer is known: every committed fixture spec (sculpts = dual-quaternion
skinning of the rig, made by fixtures/sculpts.py), and the Khronos skinned samples with DQS
sculpts made here.

Properties checked on each output file, by reading it back (not from the bake's memory):
- the Khronos validator reports no error or warning the input lacked;
- morph-then-skin of the output at every example pose, with the driver weights evaluated
  live from the metadata block, reproduces the sculpt within the bake tolerance;
- three.js, playing every clip of the output (skin + the new weights channels), poses the
  mesh as psdbake does (1e-5 of the bounding-box diagonal).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import MISSING_SAMPLES, REQUIRE_ALL, ROOT, SAMPLES, sample_files
from gltf_validator import validate_many
from test_rig_three import compare_with_three

from psdbake.bake.pipeline import bake_file
from psdbake.bake.spec.loader import load_spec
from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.gltf.document import load
from psdbake.rig.evaluate import pose_mesh
from psdbake.rig.mesh import find_mesh, read_mesh
from psdbake.rig.skeleton import read_skeleton, read_skin

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.truth import lbs_pose, truth_pose  # noqa: E402
from fixtures.truth import load_rig as load_truth_rig  # noqa: E402

SPECS = sorted((ROOT / "fixtures").glob("*/*.yaml"))


def _errors_and_warnings(report: dict) -> set[tuple[str, str]]:
    messages = report.get("issues", {}).get("messages", [])
    return {(m["code"], m.get("pointer", "")) for m in messages if m["severity"] in (0, 1)}


def check_output(src: Path, spec_path: Path, out: Path, tolerance: float) -> None:
    """Example poses of the baked file reproduce the sculpts (see the module docstring)."""
    spec = load_spec(spec_path)
    doc = load(out)
    mesh = read_mesh(doc, find_mesh(doc, spec.mesh))
    skeleton = read_skeleton(doc)
    skin = read_skin(doc, mesh.skin)
    block = doc.json["meshes"][mesh.index]["extras"]["psdbake"]
    drivers = DriverEvaluator.from_block(block["drivers"])
    first = block["targets"]["first"]
    from psdbake.bake.examples.correctives import resolve_pose
    from psdbake.bake.sculpts.formats import read_positions
    from psdbake.bake.spec.rigging import load_rig

    rig = load_rig(doc, mesh.index)
    for i, example in enumerate(spec.examples):
        pose = resolve_pose(example.pose, rig, spec, f"examples[{i}].pose")
        rotations = {skeleton.names[n]: pose.rotation[0, n] for n in range(skeleton.node_count)}
        base = pose.weights.get(mesh.nodes[0])
        w_base = (base[0] if base is not None else mesh.default_weights).copy()
        w_new = drivers.weights_from_locals(
            rotations=rotations, morph_weights=w_base[None, :first]
        )[0]
        w_base[first : first + len(w_new)] = w_new
        posed = pose_mesh(mesh, skeleton, skin, pose.with_weights(mesh.nodes[0], w_base))
        if example.sculpt is not None:
            target = read_positions(spec.path.parent / example.sculpt)
        else:
            continue  # an existing target: its own reproduction is checked in test_bake
        err = float(np.linalg.norm(posed - target, axis=1).max())
        limit = tolerance if spec.solver.method == "psd" else 2 * tolerance
        assert err <= limit, (example.name, err, tolerance)


@pytest.mark.parametrize("spec_path", SPECS, ids=[p.name for p in SPECS])
def test_fixture_spec_bakes_exactly(spec_path: Path, tmp_path: Path, node_tools: Path) -> None:
    src = spec_path.parent / f"{spec_path.parent.name}.glb"
    out = tmp_path / "out.glb"
    report = bake_file(src, spec_path, out)
    assert report.max_bake_error <= report.tolerance
    if report.method == "psd":
        assert all(e.residual <= report.tolerance for e in report.examples)
    check_output(src, spec_path, out, report.tolerance)
    reports = validate_many([src, out], node_tools)
    assert _errors_and_warnings(reports[out.resolve()]) <= _errors_and_warnings(
        reports[src.resolve()]
    )
    assert compare_with_three(node_tools, out) < 1e-5


SAMPLE_RIGS = [
    ("Fox", "glTF-Binary/Fox.glb"),
    ("CesiumMan", "glTF/CesiumMan.gltf"),
    ("RiggedFigure", "glTF-Binary/RiggedFigure.glb"),
]


def _busiest_joint(rig) -> int:
    """The skin joint (not the root) where a 40-degree bend makes DQS and LBS differ most,
    so the sculpts carry a real corrective."""
    from scipy.spatial.transform import Rotation

    def gap(joint: int) -> float:
        rest = Rotation.from_quat(rig.skeleton.rest_rotation[joint])
        local = (rest * Rotation.from_euler("x", 40, degrees=True)).as_quat()
        pose = rig.skeleton.rest_pose().with_rotation(joint, local)
        return float(np.abs(truth_pose(rig, pose) - lbs_pose(rig, pose)).max())

    return max((int(j) for j in rig.skin.joints[1:]), key=gap)


@pytest.mark.parametrize(("model", "rel"), SAMPLE_RIGS, ids=[m for m, _ in SAMPLE_RIGS])
def test_khronos_sample_bakes(
    model: str, rel: str, samples_dir: Path, tmp_path: Path, node_tools: Path
) -> None:
    """Three DQS sculpts on the sample's busiest joint (bends about two axes)."""
    src = samples_dir / model / rel
    rig = load_truth_rig(src)
    joint = _busiest_joint(rig)
    name = rig.skeleton.names[joint]
    lines = [
        "psdbake: 1",
        f"mesh: {rig.mesh.index}",
        "controls:",
        f"  - joint: {joint}",
        "examples:",
    ]
    from scipy.spatial.transform import Rotation

    rest = Rotation.from_quat(rig.skeleton.rest_rotation[joint])
    for k, (axis, angle) in enumerate([("x", 40), ("z", 50), ("x", -35)]):
        local = (rest * Rotation.from_euler(axis, angle, degrees=True)).as_quat()
        pose = rig.skeleton.rest_pose().with_rotation(joint, local)
        np.save(tmp_path / f"s{k}.npy", truth_pose(rig, pose).astype(np.float32))
        lines += [
            f"  - name: ex{k}",
            f"    pose: {{joints: {{{joint}: {{quaternion: {local.tolist()}}}}}}}",
            f"    sculpt: s{k}.npy",
        ]
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text("\n".join(lines) + "\n")
    out = tmp_path / f"{model}_baked.glb"
    report = bake_file(src, spec_path, out)
    assert report.targets_added == 3 + report.constant_target, name  # weights: unit
    assert report.max_bake_error <= report.tolerance
    check_output(src, spec_path, out, report.tolerance)
    reports = validate_many([src, out], node_tools)
    assert _errors_and_warnings(reports[out.resolve()]) <= _errors_and_warnings(
        reports[src.resolve()]
    )
    assert compare_with_three(node_tools, out) < 1e-5


@pytest.mark.samples
def test_the_sample_rigs_are_there() -> None:
    """The Khronos bakes above need these files. Without ../shared this is the one test that
    does not skip under ``PSDBAKE_REQUIRE_ALL=1`` (CI): there a skip would hide that every
    sample bake was skipped. With it, each file is one ``sample_files()`` finds."""
    if not SAMPLES.is_dir():
        if REQUIRE_ALL:
            pytest.fail(f"{MISSING_SAMPLES}, and PSDBAKE_REQUIRE_ALL=1 needs the sample bakes")
        pytest.skip(MISSING_SAMPLES)
    found = set(sample_files())
    for model, rel in SAMPLE_RIGS:
        assert SAMPLES / model / rel in found, model

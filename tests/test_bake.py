"""End-to-end bakes: exactness at the examples, curves vs live drivers, validator, re-bake.

Self-contained cases: the elbow and morphs fixtures with sculpts made here (the LBS-posed
mesh plus a smooth bulge around the joint, so the correctives are known and local).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from gltf_validator import validator_codes
from test_rig_three import compare_with_three

from psdbake.app.pose import PoseOptions, pose_document
from psdbake.bake.pipeline import bake_file
from psdbake.bake.write.channels import ExistingChannel, sample_existing
from psdbake.bake.write.document import read_channel
from psdbake.bake.write.metadata import DriverEvaluator, signed_weights, stored_weights
from psdbake.gltf.document import load
from psdbake.rig.clips import read_clips, sample_clip
from psdbake.rig.evaluate import pose_mesh
from psdbake.rig.mesh import find_mesh, read_mesh
from psdbake.rig.rotation import parse_rotation
from psdbake.rig.skeleton import read_skeleton, read_skin

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow" / "elbow.glb"
MORPHS = ROOT / "fixtures" / "morphs" / "morphs.glb"
ANGLES = (45, 90, 120)


def _bulged(doc, joint: str, rotation: str, amount: float) -> np.ndarray:
    """The LBS-posed mesh plus a compact bump (radius 0.25) around the posed joint."""
    rot = parse_rotation(rotation)
    posed = pose_document(doc, PoseOptions(joints={joint: rot}))
    skeleton = read_skeleton(doc)
    node = skeleton.names.index(joint)
    pose = skeleton.rest_pose().with_rotation(node, rot.as_quat())
    centre = skeleton.global_matrices(pose)[0, node, :3, 3]
    pos = posed.positions.copy()
    d = np.linalg.norm(posed.positions - centre, axis=1)
    bump = amount * np.clip(1 - (d / 0.25) ** 2, 0, None) ** 2  # compact, smooth
    pos[:, 2] += bump
    return pos


def write_case(
    tmp: Path, source: Path, joint: str, method: str = "psd", extra: str = ""
) -> tuple[Path, Path]:
    doc = load(source)
    lines = [
        "psdbake: 1",
        "mesh: 0",
        f"solver: {{method: {method}}}",
        "controls:",
        f"  - joint: {joint}",
        "examples:",
    ]
    for a in ANGLES:
        np.save(
            tmp / f"s{a}.npy",
            _bulged(doc, joint, f"euler:0,0,{a}", 0.05 * a / 90).astype(np.float32),
        )
        lines += [
            f"  - name: flex{a}",
            f"    pose: {{joints: {{{joint}: {{euler_deg: [0, 0, {a}]}}}}}}",
            f"    sculpt: s{a}.npy",
        ]
    spec = tmp / "spec.yaml"
    spec.write_text("\n".join(lines) + "\n" + extra)
    return source, spec


def _rig(path: Path):
    doc = load(path)
    mesh = read_mesh(doc, find_mesh(doc, 0))
    skeleton = read_skeleton(doc)
    return doc, mesh, skeleton, read_skin(doc, mesh.skin)


@pytest.fixture(params=["unit", "signed"])
def elbow_psd(tmp_path: Path, request: pytest.FixtureRequest):
    """The elbow PSD bake with each ``output.weights`` (unit: the default)."""
    extra = "" if request.param == "unit" else "output: {weights: signed}\n"
    src, spec = write_case(tmp_path, ELBOW, "lowerarm", extra=extra)
    out = tmp_path / "out.glb"
    report = bake_file(src, spec, out)
    return tmp_path, spec, out, report


def test_psd_reproduces_every_sculpt_at_its_pose(elbow_psd) -> None:
    """Output file, evaluated morph-then-skin with live driver weights at each example
    pose, equals the sculpt within the tolerance (float32 storage is the only loss)."""
    tmp, _, out, report = elbow_psd
    doc, mesh, skeleton, skin = _rig(out)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    evaluator = DriverEvaluator.from_block(block["drivers"])
    first = block["targets"]["first"]
    for a in ANGLES:
        rot = parse_rotation(f"euler:0,0,{a}").as_quat()
        w = evaluator.weights_from_locals(rotations={"lowerarm": rot})[0]
        # cardinal up to the default ridge: |c - e_k| <= lambda ||Phi^-1|| (1e-8 x ~30)
        c = signed_weights(block, w)[0]
        assert np.allclose(c, np.eye(len(ANGLES))[ANGLES.index(a)], atol=1e-6)
        assert np.all((w >= -1e-12) & (w <= 1 + 1e-12)) or block["weights"] == "signed"
        pose = skeleton.rest_pose().with_rotation(skeleton.names.index("lowerarm"), rot)
        weights = np.zeros(mesh.target_count)
        weights[first : first + len(w)] = w
        pose = pose.with_weights(mesh.nodes[0], weights)
        result = pose_mesh(mesh, skeleton, skin, pose)
        sculpt = np.load(tmp / f"s{a}.npy").astype(np.float64)
        err = np.linalg.norm(result - sculpt, axis=1).max()
        assert err < 1e-3 * report.tolerance + 1e-6, (a, err)
    assert all(e.residual < report.tolerance for e in report.examples)


def test_baked_curves_follow_live_drivers(elbow_psd) -> None:
    """Weights channel played by the glTF rules vs the metadata's live evaluator on the
    clip's poses: within the tolerance in vertex units at every sample."""
    _, _, out, report = elbow_psd
    doc, mesh, skeleton, skin = _rig(out)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    evaluator = DriverEvaluator.from_block(block["drivers"])
    clip = read_clips(doc)[0]
    channel = read_channel(
        doc,
        clip.index,
        next(
            c
            for c, ch in enumerate(doc.json["animations"][0]["channels"])
            if ch["target"]["path"] == "weights"
        ),
    )
    times = np.linspace(0, clip.duration, 241)
    played = sample_existing(channel, times)[:, block["targets"]["first"] :]
    pose = sample_clip(skeleton, clip, times)
    rest = np.asarray(skeleton.rest_rotation[skeleton.names.index("lowerarm")])
    from scipy.spatial.transform import Rotation

    rel = (
        Rotation.from_quat(rest).inv()
        * Rotation.from_quat(pose.rotation[:, skeleton.names.index("lowerarm")])
    ).as_quat()
    live = evaluator.weights([rel])
    targets = np.stack([t["POSITION"] for t in mesh.targets[block["targets"]["first"] :]])
    scale = np.linalg.norm(targets, axis=2).max(axis=1)
    # between the 30 Hz samples the live curve is smooth and the channel linear: bound the
    # weight error there by the tolerance plus the chord error of a 1/30 s segment
    bound = np.abs(played - live) @ scale
    assert bound.max() < 2 * report.tolerance, bound.max()
    keys = channel.times.astype(np.float64)
    at_keys = sample_existing(channel, keys)[:, block["targets"]["first"] :]
    pose_k = sample_clip(skeleton, clip, keys)
    rel_k = (
        Rotation.from_quat(rest).inv()
        * Rotation.from_quat(pose_k.rotation[:, skeleton.names.index("lowerarm")])
    ).as_quat()
    assert (np.abs(at_keys - evaluator.weights([rel_k])) @ scale).max() <= report.tolerance


def test_output_adds_no_validator_findings(elbow_psd, node_tools: Path) -> None:
    _, _, out, _ = elbow_psd
    before = {k: v for k, v in validator_codes(ELBOW).items() if k[0] in ("error", "warning")}
    after = {k: v for k, v in validator_codes(out).items() if k[0] in ("error", "warning")}
    assert after == before


def test_three_js_plays_the_baked_file_like_psdbake(elbow_psd, node_tools: Path) -> None:
    """An independent engine playing the clip (rotation + weights channels) agrees."""
    _, _, out, _ = elbow_psd
    assert compare_with_three(node_tools, out) < 1e-5


def test_rebake_replaces_instead_of_duplicating(elbow_psd, tmp_path: Path) -> None:
    _, spec, out, first = elbow_psd
    again = tmp_path / "again.glb"
    report = bake_file(out, spec, again)
    assert report.rebaked and report.targets_added == first.targets_added
    assert any("replaced the previous psdbake bake" in w for w in report.warnings)
    a, b = load(out).json, load(again).json
    for key in ("meshes", "animations", "nodes", "accessors", "asset"):
        assert a[key] == b[key], key
    assert len(b["meshes"][0]["primitives"][0]["targets"]) == first.targets_added


def test_existing_weights_channel_keeps_its_values(tmp_path: Path) -> None:
    """morphs.glb animates 2 targets in clip Pump: after the bake, those columns at the
    original keys are bit for bit the original floats, and play the same in between."""
    doc0 = load(MORPHS)
    mesh0 = read_mesh(doc0, 0)
    joint = read_skeleton(doc0).names[int(read_skin(doc0, mesh0.skin).joints[-1])]
    src, spec = write_case(tmp_path, MORPHS, joint)
    out = tmp_path / "m.glb"
    report = bake_file(src, spec, out)
    doc1 = load(out)
    anim = next(
        i
        for i, a in enumerate(doc0.json["animations"])
        if any(c["target"]["path"] == "weights" for c in a["channels"])
    )

    def find(d) -> int:
        return next(
            c
            for c, ch in enumerate(d.json["animations"][anim]["channels"])
            if ch["target"]["path"] == "weights"
        )

    before, after = read_channel(doc0, anim, find(doc0)), read_channel(doc1, anim, find(doc1))
    m0 = before.values.shape[-1]
    assert after.values.shape[-1] == m0 + report.targets_added
    idx = np.searchsorted(after.times, before.times)
    assert np.array_equal(after.times[idx], before.times)
    assert np.array_equal(after.values[idx][..., :m0], before.values)
    t = np.linspace(0, float(before.times[-1]), 199)
    narrowed = ExistingChannel(after.times, after.values[..., :m0], after.interpolation)
    assert np.allclose(sample_existing(narrowed, t), sample_existing(before, t), atol=1e-6)
    names = doc1.json["meshes"][0]["extras"]["targetNames"]
    assert names[:m0] == mesh0.target_names and len(names) == m0 + report.targets_added


def test_wpsd_bake_is_within_tolerance_and_reported(tmp_path: Path) -> None:
    src, spec = write_case(tmp_path, ELBOW, "lowerarm", method="wpsd")
    spec.write_text(
        spec.read_text().replace("  - joint: lowerarm", "  - joint: lowerarm\n  - joint: upperarm")
    )
    out = tmp_path / "w.glb"
    report = bake_file(src, spec, out)
    assert report.method == "wpsd"
    assert 0 < report.targets_added <= 64
    assert report.encoding_error <= 0.8 * report.tolerance
    assert report.max_bake_error <= report.tolerance
    block = load(out).json["meshes"][0]["extras"]["psdbake"]
    assert block["method"] == "wpsd" and block["targets"]["count"] == report.targets_added


def test_report_json_lists_examples_and_totals(elbow_psd) -> None:
    _, _, _, report = elbow_psd
    data = json.loads(json.dumps(report.to_json()))
    assert data["psdbake_report"] == 1
    assert [e["name"] for e in data["examples"]] == [f"flex{a}" for a in ANGLES]
    assert all(e["vertices_touched"] > 0 for e in data["examples"])
    totals = data["totals"]
    # unit: the PSD weights overshoot [0, 1] between the examples, so one constant target
    assert totals["targets_added"] == len(ANGLES) + data["constant_target"]
    assert data["constant_target"] == (data["weights"] == "unit") and totals["bytes_added"] > 0
    assert set(totals["seconds"]) >= {"load", "examples", "solve", "curves", "save"}


def test_reported_residual_equals_a_full_posing(elbow_psd) -> None:
    """The report poses only the moved vertices and takes the rest from the inversion:
    the same number as posing the whole baked mesh and comparing with the sculpt."""
    tmp, _, out, report = elbow_psd
    doc, mesh, skeleton, skin = _rig(out)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    first = block["targets"]["first"]
    for k, a in enumerate(ANGLES):
        rot = parse_rotation(f"euler:0,0,{a}").as_quat()
        weights = np.zeros(mesh.target_count)
        weights[first:] = stored_weights(block, np.eye(len(ANGLES))[k])[0]
        pose = skeleton.rest_pose().with_rotation(skeleton.names.index("lowerarm"), rot)
        full = pose_mesh(mesh, skeleton, skin, pose.with_weights(mesh.nodes[0], weights))
        sculpt = np.load(tmp / f"s{a}.npy").astype(np.float64)
        brute = np.linalg.norm(full - sculpt, axis=1).max()
        assert report.examples[k].residual == pytest.approx(brute, rel=1e-6, abs=1e-12)


def test_tangent_deltas_written_where_the_mesh_has_tangents(tmp_path: Path) -> None:
    """A mesh with TANGENT gets TANGENT deltas that keep (t + dt) orthogonal to the
    corrected normal (n + dn), and a normal delta wherever the shape changed."""
    from psdbake.gltf.accessors import ARRAY_BUFFER
    from psdbake.gltf.document import save
    from psdbake.gltf.encoding import add_accessor

    doc = load(ELBOW)
    mesh0 = read_mesh(doc, 0)
    n = mesh0.normals
    t = np.cross(n, [0.0, 0.0, 1.0])
    t[np.linalg.norm(t, axis=1) < 1e-6] = [1.0, 0.0, 0.0]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    t -= (t * n).sum(1, keepdims=True) * n
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    tangents = np.concatenate([t, np.ones((len(t), 1))], axis=1)
    prim = doc.json["meshes"][0]["primitives"][0]
    prim["attributes"]["TANGENT"] = add_accessor(
        doc, tangents.astype(np.float32), target=ARRAY_BUFFER
    )
    src = tmp_path / "tangent.glb"
    save(doc, src)
    _, spec = write_case(tmp_path, src, "lowerarm")
    out = tmp_path / "out.glb"
    bake_file(src, spec, out)
    baked = read_mesh(load(out), 0)
    assert all("TANGENT" in target for target in baked.targets)
    for target in baked.targets:
        moved = np.linalg.norm(target["NORMAL"], axis=1) > 0
        assert moved.any()
        n1 = baked.normals[moved] + target["NORMAL"][moved]
        n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
        t1 = baked.tangents[moved, :3] + target["TANGENT"][moved]
        assert np.abs((n1 * t1).sum(1)).max() < 1e-5  # float32 storage
        assert np.allclose(np.linalg.norm(t1, axis=1), 1.0, atol=1e-5)


def test_residuals_include_what_regularization_costs(tmp_path: Path) -> None:
    """A large ridge makes the drivers miss their example: the report must say so."""
    src, spec = write_case(tmp_path, ELBOW, "lowerarm")
    spec.write_text(
        spec.read_text().replace(
            "solver: {method: psd}", "solver: {method: psd, regularization: 0.5}"
        )
    )
    report = bake_file(src, spec, tmp_path / "r.glb")
    assert max(e.residual for e in report.examples) > 10 * report.tolerance
    assert any("from the sculpt at its pose" in w for w in report.warnings)


def test_driver_curves_jump_where_a_step_clip_jumps(tmp_path: Path) -> None:
    """A STEP rotation channel: the new weights get a key one float32 step before each
    jump, so they switch with the pose instead of ramping over the last sample interval."""
    from psdbake.gltf.document import save

    doc = load(ELBOW)
    for sampler in doc.json["animations"][0]["samplers"]:
        sampler["interpolation"] = "STEP"
    stepped = tmp_path / "step.glb"
    save(doc, stepped)
    src, spec = write_case(tmp_path, stepped, "lowerarm")
    out = tmp_path / "o.glb"
    bake_file(src, spec, out)
    baked = load(out)
    clip = read_clips(baked)[0]
    rotation = next(c for c in clip.channels if c.path == "rotation")
    channel = read_channel(
        baked,
        clip.index,
        next(
            i
            for i, ch in enumerate(baked.json["animations"][0]["channels"])
            if ch["target"]["path"] == "weights"
        ),
    )
    keys = rotation.input.astype(np.float32)
    edges = np.nextafter(keys[1:], np.float32(-np.inf))
    # a jump needs the key only where the weights change across it (poses the falloff's
    # rest share fades out on both sides keep the same weights: measured, 2 of 8 keys)
    values = channel.values.reshape(channel.times.size, -1)
    at = np.stack([np.interp(keys, channel.times, v) for v in values.T], axis=1)
    jumps = np.abs(at[1:] - at[:-1]).max(axis=1) > 1e-6
    assert jumps.sum() >= 4, at  # the test still sees jumps
    assert np.isin(edges[jumps], channel.times).all()


def test_live_drivers_default_unlisted_controls_to_rest(elbow_psd) -> None:
    _, _, out, _ = elbow_psd
    block = load(out).json["meshes"][0]["extras"]["psdbake"]
    evaluator = DriverEvaluator.from_block(block["drivers"])
    rest = evaluator.weights_from_locals()
    np.testing.assert_allclose(signed_weights(block, rest), 0.0, atol=1e-6)
    defaults = load(out).json["meshes"][0]["weights"]  # the rest pose is the defaults
    np.testing.assert_allclose(rest[0], defaults, atol=1e-6)
    q = parse_rotation("euler:0,0,90").as_quat()
    w = evaluator.weights_from_locals(rotations={"lowerarm": np.tile(q, (5, 1))})
    assert w.shape == (5, block["targets"]["count"])


def test_inspect_describes_the_bake(elbow_psd) -> None:
    """inspect --json reports the psdbake block of a baked mesh (and null elsewhere)."""
    from psdbake.app.inspect import summarize

    _, _, out, report = elbow_psd
    baked = summarize(load(out)).to_json()["meshes"][0]["psdbake"]
    assert baked["method"] == "psd" and baked["targets"] == report.targets_added
    assert baked["controls"] == ["lowerarm"] and baked["channels"] == 1
    assert baked["examples"][1:] == [f"flex{a}" for a in ANGLES]
    assert summarize(load(ELBOW)).to_json()["meshes"][0]["psdbake"] is None


def test_live_drivers_equal_the_baked_curves_with_a_large_ridge(tmp_path: Path) -> None:
    """With regularization 0.5 the cardinal weights are far from one-hot; the live
    evaluator must still give exactly the curves the bake sampled (c_k(x(t)))."""
    src, spec = write_case(tmp_path, ELBOW, "lowerarm")
    spec.write_text(
        spec.read_text().replace(
            "solver: {method: psd}", "solver: {method: psd, regularization: 0.5}"
        )
    )
    out = tmp_path / "r.glb"
    bake_file(src, spec, out)
    doc = load(out)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    evaluator = DriverEvaluator.from_block(block["drivers"])
    channel = read_channel(
        doc,
        0,
        next(
            i
            for i, ch in enumerate(doc.json["animations"][0]["channels"])
            if ch["target"]["path"] == "weights"
        ),
    )
    skeleton = read_skeleton(doc)
    keys = channel.times.astype(np.float64)
    pose = sample_clip(skeleton, read_clips(doc)[0], keys)
    node = skeleton.names.index("lowerarm")
    live = evaluator.weights_from_locals(rotations={"lowerarm": pose.rotation[:, node]})
    np.testing.assert_allclose(channel.values[:, block["targets"]["first"] :], live, atol=1e-6)


def test_six_decimal_obj_rounding_is_not_a_corrective(tmp_path: Path) -> None:
    """A sculpt exported with 6 decimals (a common OBJ default) moves only the vertices the
    artist moved: the rounding of the others stays under the noise floor."""
    doc = load(ELBOW)
    rot = parse_rotation("euler:0,0,100")
    posed = pose_document(doc, PoseOptions(joints={"lowerarm": rot})).positions
    sculpt = posed.copy()
    moved = np.abs(posed[:, 0] - 1.0) < 0.15
    sculpt[moved, 2] += 0.03
    with open(tmp_path / "six.obj", "w") as f:
        for v in sculpt:
            f.write(f"v {v[0]:.6f} {v[1]:.6f} {v[2]:.6f}\n")
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        "psdbake: 1\nmesh: Arm\ncontrols: [{joint: lowerarm}]\nexamples:\n"
        "  - {name: up, pose: {joints: {lowerarm: {euler_deg: [0, 0, 100]}}},"
        " sculpt: six.obj}\n"
    )
    report = bake_file(ELBOW, spec, tmp_path / "o.glb")
    assert report.examples[0].vertices_touched == int(moved.sum())
    assert report.examples[0].residual < report.tolerance

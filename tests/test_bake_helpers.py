"""output.encoding: joints: the helper-joint fit, the written rig, live drivers, re-bake.

The elbow fixture with its own DQS + bulge sculpts (fixtures/elbow/elbow.psd.yaml) is baked
with ``encoding: joints``; the exact reference is the same spec baked as morph targets (exact
PSD within its tolerance, 2e-4 model units here).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from gltf_validator import validate_many
from scipy.spatial.transform import Rotation
from test_rig_three import compare_with_three

from psdbake.bake.joints.fit import FitInput, finish_frames, fit_helpers, fit_on_rows
from psdbake.bake.joints.live import HelperEvaluator
from psdbake.bake.pipeline import bake_file, prepare
from psdbake.bake.spec.loader import load_spec
from psdbake.bake.write.joints import influence_table
from psdbake.errors import SpecError
from psdbake.gltf.document import load
from psdbake.rig.clips import read_clips, sample_clip
from psdbake.rig.evaluate import pose_mesh_frames
from psdbake.rig.mesh import read_mesh
from psdbake.rig.skeleton import read_skeleton, read_skin

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow"


def _spec(tmp: Path, name: str, **output) -> Path:
    spec = yaml.safe_load((ELBOW / "elbow.psd.yaml").read_text())
    for e in spec["examples"]:
        e["sculpt"] = str(ELBOW / e["sculpt"])
    spec["output"] = {**spec.get("output", {}), **output}
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def _posed(path: Path, times: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T, V, 3) the file posed along its first clip at ``times`` (default: 40 times)."""
    doc = load(path)
    mesh, skeleton = read_mesh(doc, 0), read_skeleton(doc)
    clip = read_clips(doc)[0]
    t = np.linspace(clip.start, clip.start + clip.duration, 40) if times is None else times
    pose = sample_clip(skeleton, clip, t)
    return t, pose_mesh_frames(mesh, skeleton, read_skin(doc, mesh.skin), pose, mesh.nodes[0])


@pytest.fixture(scope="module")
def baked(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("helpers")
    out = {"tmp": tmp}
    for name, output in {
        "morph": {},
        "joints": {"encoding": "joints", "helper_joints": 4},
        "joints4": {"encoding": "joints", "helper_joints": 4, "max_influences": 4},
    }.items():
        spec = _spec(tmp, name, **output)
        glb = tmp / f"{name}.glb"
        out[name] = (spec, glb, bake_file(ELBOW / "elbow.glb", spec, glb))
    return out


# --------------------------------------------------------------------------- the fit


def _synthetic(seed: int = 3) -> tuple[FitInput, np.ndarray]:
    """Two joints along x; the residual is what one known helper (parent joint 1, rigid
    rotation about a pivot, weight = 0.6 x the parent weight) makes at 6 frames."""
    rng = np.random.default_rng(seed)
    p = rng.uniform([-1, -0.2, -0.2], [1, 0.2, 0.2], (300, 3))
    w1 = np.clip(0.5 + p[:, 0], 0, 1)
    joints = np.tile([0, 1], (300, 1))
    weights = np.stack([1 - w1, w1], axis=1)
    ibm = np.tile(np.eye(4), (2, 1, 1))
    mats = np.tile(np.eye(4), (6, 2, 1, 1))
    angles = np.linspace(0.1, 0.6, 6)
    mats[:, 1, :3, :3] = Rotation.from_rotvec(np.outer(angles, [0, 0, 1])).as_matrix()
    pivot = np.array([0.3, 0.0, 0.0])
    d_rot = Rotation.from_rotvec(np.outer(angles * 0.5, [0, 1, 0])).as_matrix()
    true_w = 0.6 * w1
    # B = Lin(M_1 Q_1) = the joint rotation; displacement w B (R (u - c) - (u - c))
    rel = p - pivot
    disp = np.einsum("fab,nb->fna", d_rot, rel) - rel[None]
    residual = true_w[None, :, None] * np.einsum("fab,fnb->fna", mats[:, 1, :3, :3], disp)
    return FitInput(p, joints, weights, mats, ibm, residual), true_w


def test_one_helper_recovers_a_helper_made_deformation() -> None:
    data, _ = _synthetic()
    scale = np.linalg.norm(data.residual, axis=2).max()
    fit = fit_helpers(data, 1, 2)
    assert fit.count == 1 and fit.parent.tolist() == [1]
    # the model can represent the data exactly; alternating least squares converges slowly
    # along the weight-vs-angle direction, so 12 iterations leave 1.4% (48 leave 1.0%)
    assert fit.error.max() < 0.02 * scale
    # helper weight is taken out of the parent's: never above it, never negative
    parent_w = data.weights[:, 1]
    assert np.all(fit.weights >= 0) and np.all(fit.weights[:, 0] <= parent_w + 1e-12)


def test_helpers_rest_where_the_exact_bake_fades_out() -> None:
    """Frames whose residual is zero (the exact bake's correctives faded out) play plain
    LBS, though the nearest fitted frame has every helper on (issue 26: Fox's Survey clip
    played helpers where the morph bake plays LBS); the other frames keep their fit."""
    data, _ = _synthetic()
    f = data.residual.shape[0]
    faded = FitInput(
        data.positions,
        data.joints,
        data.weights,
        np.concatenate([data.joint_mats, data.joint_mats[-1:].repeat(4, axis=0)]),
        data.inverse_binds,
        np.concatenate([data.residual, np.zeros((4, *data.residual.shape[1:]))]),
    )
    rows = np.arange(f)  # the fit sees only the frames with a corrective
    partial = fit_on_rows(faded, 3, 3, rows=rows)
    assert np.abs(partial.rotation[-1] - np.eye(3)).max() > 1e-3  # the last fitted frame: on
    fit = finish_frames(faded, partial, rows)
    assert np.array_equal(fit.rotation[f:], np.broadcast_to(np.eye(3), fit.rotation[f:].shape))
    assert np.array_equal(fit.translation[f:], np.zeros_like(fit.translation[f:]))
    assert np.array_equal(fit.error[f:], np.zeros_like(fit.error[f:]))
    scale = np.linalg.norm(data.residual, axis=2).max()
    assert fit.error[:f].max() < 0.05 * scale  # the fitted frames still fit


def test_more_helpers_fit_no_worse_on_the_elbow_and_beat_the_residual(baked) -> None:
    """What the bake fits (report encoding_error) shrinks from LBS (the residual itself)."""
    rep = baked["joints"][2]
    assert rep.helpers["count"] == 4
    assert rep.targets_added == 0
    # the residual (LBS vs exact) on the elbow is 0.083 max; 4 helpers leave well under half
    assert rep.encoding_error < 0.5 * 0.0833


def test_influence_table_sorts_pads_and_normalizes() -> None:
    j = np.array([[3, 1, 0, 0, 7, 8], [2, 0, 0, 0, 0, 0]])
    w = np.array([[0.2, 0.5, 0.0, 0.0, 0.1, 0.2], [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    tj, tw = influence_table(j, w)
    assert tj.shape == (2, 4)  # 4 non-zero at most: one set of four
    assert tj[0].tolist()[:2] == [1, 3] or tj[0].tolist()[:2] == [1, 8]
    assert tw.dtype == np.float32
    assert np.all(np.abs(tw.sum(axis=1, dtype=np.float64) - 1) < 2e-7)
    assert tj[1].tolist() == [2, 0, 0, 0]


# --------------------------------------------------------------------------- the file


def test_written_rig_plays_what_the_report_says(baked) -> None:
    """Posing the written file (psdbake's reader: helpers as nodes, JOINTS_1/WEIGHTS_1) at
    the clip's samples gives the error the report claims against exact PSD."""
    _, morph_glb, _ = baked["morph"]
    _, glb, rep = baked["joints"]
    doc = load(glb)
    assert all("targets" not in p for p in doc.json["meshes"][0]["primitives"])
    mesh = read_mesh(doc, 0)
    assert mesh.joints.shape[1] == rep.helpers["influences"] == 8
    names = read_skeleton(doc).names
    assert sum(n.startswith("psd_helper_") for n in names) == 4
    t, helpers = _posed(glb)
    _, exact = _posed(morph_glb, t)
    err = np.linalg.norm(helpers - exact, axis=2).max()
    claim = rep.helpers["clips"][0]["max_error"]
    # the report's samples are 30 Hz + keys, these are 40 others: same size within 25%
    # plus the exact bake's own tolerance
    assert err <= 1.25 * claim + rep.tolerance
    assert err >= 0.5 * claim


def test_rest_pose_is_plain_skinning(baked) -> None:
    """Helpers at rest: the file is the original mesh (weights moved, nothing else)."""
    _, glb, _ = baked["joints"]
    doc, doc0 = load(glb), load(ELBOW / "elbow.glb")
    for d in (doc, doc0):
        mesh, skel = read_mesh(d, 0), read_skeleton(d)
        d.posed = pose_mesh_frames(mesh, skel, read_skin(d, mesh.skin), skel.rest_pose())[0]
    diag = np.linalg.norm(np.ptp(doc0.posed, axis=0))
    assert np.abs(doc.posed - doc0.posed).max() < 1e-6 * diag


def test_live_drivers_reproduce_the_example_transforms(baked) -> None:
    """At every example pose the metadata's PSD drivers give the fitted helper transforms;
    at the rest pose, the rest transform (pivot, identity)."""
    spec, glb, _ = baked["joints"]
    doc = load(glb)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    ev = HelperEvaluator.from_block(block)
    t_rest, q_rest, s_rest = ev.locals_from_pose()
    assert np.allclose(s_rest, 1.0, atol=1e-12)
    assert np.allclose(t_rest[0], ev.pivots, atol=1e-12)
    assert np.allclose(np.abs(q_rest[0, :, 3]), 1.0, atol=1e-12)
    prep = prepare(load(ELBOW / "elbow.glb"), load_spec(spec))
    node = prep.rig.skeleton.names.index("lowerarm")
    offset = 1  # solver order: rest first
    for k, e in enumerate(prep.examples):
        t, q, s = ev.locals_from_pose({"lowerarm": e.pose.rotation[0, node]})
        assert np.allclose(np.log(s[0]), ev.log_scale[k + offset], atol=1e-9)
        assert np.allclose(t[0], ev.pivots + ev.translation[k + offset], atol=1e-6)
        rv = Rotation.from_quat(q[0]).as_rotvec()
        assert np.allclose(rv, ev.rotvec[k + offset], atol=1e-6)


def test_bad_encoding_is_a_spec_error(tmp_path: Path) -> None:
    spec = _spec(tmp_path, "bad", encoding="bones")
    with pytest.raises(SpecError, match="encoding"):
        load_spec(spec)
    spec = _spec(tmp_path, "bad2", encoding="joints", helper_joints=0)
    with pytest.raises(SpecError, match="helper_joints"):
        load_spec(spec)


def test_rebake_removes_helpers_exactly(baked) -> None:
    """A morph bake of the joints file equals the morph bake of the original; a joints bake
    of the joints file equals the first joints bake (nodes, skins, attributes, channels)."""
    tmp = baked["tmp"]
    morph_spec, morph_glb, _ = baked["morph"]
    joints_spec, joints_glb, _ = baked["joints"]
    again = tmp / "again_morph.glb"
    rep = bake_file(joints_glb, morph_spec, again)
    assert rep.rebaked
    twice = tmp / "again_joints.glb"
    assert bake_file(joints_glb, joints_spec, twice).rebaked
    for a, b in ((morph_glb, again), (joints_glb, twice)):
        ja, jb = load(a).json, load(b).json
        for key in ("meshes", "animations", "nodes", "skins", "accessors", "scenes"):
            assert ja[key] == jb[key], (b.name, key)
    # and the original comes back: strip alone, then compare with the source file
    from psdbake.bake.write.document import strip_bake

    doc, src = load(joints_glb), load(ELBOW / "elbow.glb")
    assert strip_bake(doc, 0) == 4
    for key in ("meshes", "animations", "nodes", "skins", "scenes"):
        assert doc.json[key] == src.json[key], key


def test_validator_is_clean(baked, node_tools: Path) -> None:
    src = ELBOW / "elbow.glb"
    paths = [baked["joints"][1], baked["joints4"][1], src]
    reports = validate_many(paths, node_tools)
    for p in paths[:2]:
        issues = reports[p.resolve()]["issues"]
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
        # the original JOINTS/WEIGHTS/IBM accessors stay, unused, for an exact strip (infos)
        codes = {m["code"] for m in issues["messages"]}
        assert codes <= {"UNUSED_OBJECT"}


def test_three_js_plays_a_four_influence_bake_like_psdbake(baked, node_tools: Path) -> None:
    """three.js reads one JOINTS/WEIGHTS set: with max_influences 4 it agrees with psdbake."""
    _, glb, rep = baked["joints4"]
    assert rep.helpers["influences"] == 4
    assert compare_with_three(node_tools, glb) < 1e-5


def _cli(*args: str) -> subprocess.CompletedProcess:
    exe = Path(__file__).resolve().parent.parent / ".venv" / "bin" / "psdbake"
    return subprocess.run([str(exe), *args], capture_output=True, text=True, check=False)


@pytest.mark.slow
def test_cli_bakes_joints_reports_helpers_and_rebakes(tmp_path: Path) -> None:
    """The README's promises through the installed command: no target added, helpers and
    per-clip max/RMS in the report, a warning over the tolerance, a second set (and its
    warning) above four influences, one set with max_influences 4, and a morph re-bake of
    the joints file equal to a morph bake of the original."""
    spec = _spec(tmp_path, "cli", encoding="joints", helper_joints=4)
    out, report = tmp_path / "o.glb", tmp_path / "r.json"
    proc = _cli(
        "bake", str(ELBOW / "elbow.glb"), str(spec), "-o", str(out), "--report", str(report)
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(report.read_text())
    assert data["helpers"]["count"] == 4 and data["totals"]["targets_added"] == 0
    clip = data["helpers"]["clips"][0]
    assert 0 < clip["rms_error"] < clip["max_error"]
    assert "helper joints approximate" in proc.stderr
    assert data["helpers"]["influences"] == 8 and "JOINTS_1/WEIGHTS_1" in proc.stderr
    four = _spec(tmp_path, "four", encoding="joints", helper_joints=2, max_influences=4)
    proc = _cli(
        "bake",
        str(ELBOW / "elbow.glb"),
        str(four),
        "-o",
        str(tmp_path / "f.glb"),
        "--report",
        str(report),
    )
    assert proc.returncode == 0 and json.loads(report.read_text())["helpers"]["influences"] == 4
    morph = _spec(tmp_path, "morph")
    a, b = tmp_path / "a.glb", tmp_path / "b.glb"
    assert _cli("bake", str(ELBOW / "elbow.glb"), str(morph), "-o", str(a)).returncode == 0
    assert _cli("bake", str(out), str(morph), "-o", str(b)).returncode == 0
    assert _cli("diff", str(a), str(b)).returncode == 0


def test_a_fit_too_large_for_memory_is_one_clear_error(tmp_path: Path, monkeypatch) -> None:
    import psdbake.bake.joints.run as run

    monkeypatch.setattr(run, "MAX_FIT_BYTES", 1 << 20)
    spec = _spec(tmp_path, "big", encoding="joints")
    out = tmp_path / "o.glb"
    with pytest.raises(SpecError, match=r"moved vertices x \d+ frames need about"):
        bake_file(ELBOW / "elbow.glb", spec, out)
    assert not out.exists()


def test_auto_picks_four_or_sixteen_and_skin_without_inverse_binds_strips(tmp_path: Path) -> None:
    """helper_joints: auto fits 4, then 16 only when that is 10% better (RMS); a skin with
    no inverseBindMatrices gets one for the helpers and loses it again on a strip."""
    from psdbake.bake.write.document import strip_bake
    from psdbake.gltf.document import save

    doc = load(ELBOW / "elbow.glb")
    # identity binds: another rig (the sculpts now imply large correctives), which is all a
    # strip test needs
    del doc.json["skins"][0]["inverseBindMatrices"]
    src = tmp_path / "noibm.glb"
    save(doc, src)
    spec = _spec(tmp_path, "auto", encoding="joints")
    out = tmp_path / "o.glb"
    rep = bake_file(src, spec, out)
    assert rep.helpers["count"] in (4, 16)
    baked = load(out)
    assert "inverseBindMatrices" in baked.json["skins"][0]
    assert strip_bake(baked, 0) == rep.helpers["count"]
    assert baked.json["skins"] == load(src).json["skins"]

"""The fixtures' true deformation (DQS + crease bulge) and the sculpts and specs made from it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures import sculpts  # noqa: E402
from fixtures.truth import (  # noqa: E402
    blend_dual_quaternions,
    dqs,
    lbs_pose,
    load_rig,
    skinning_inputs,
    truth_pose,
)
from psdbake.bake.sculpts.formats import read_positions  # noqa: E402
from psdbake.bake.spec.loader import load_spec  # noqa: E402
from psdbake.rig.skeleton import find_node  # noqa: E402
from psdbake.rig.skinning import lbs  # noqa: E402

FIXTURES = ROOT / "fixtures"
NAMES = list(sculpts.TABLES)


@pytest.fixture(scope="module")
def rigs() -> dict:
    return {
        name: load_rig(sculpts.rig_path(FIXTURES, name), sculpts.TABLES[name].mesh)
        for name in NAMES
    }


def _rigid(rng: np.random.Generator, count: int) -> np.ndarray:
    mats = np.tile(np.eye(4), (count, 1, 1))
    mats[:, :3, :3] = Rotation.random(count, random_state=rng).as_matrix()
    mats[:, :3, 3] = rng.normal(size=(count, 3))
    return mats


def _exact_joint_mats(rig, pose) -> np.ndarray:
    """global(pose) @ global(rest)^-1 per joint in float64: exactly rigid (no float32 IBM)."""
    joints = rig.skin.joints
    posed = rig.skeleton.global_matrices(pose)[0][joints]
    rest = rig.skeleton.global_matrices(rig.skeleton.rest_pose())[0][joints]
    return posed @ np.linalg.inv(rest)


# ----------------------------------------------------------------------------- DQS
def test_dqs_equals_lbs_for_single_influences() -> None:
    rng = np.random.default_rng(7)
    mats = _rigid(rng, 5)
    p = rng.normal(size=(200, 3)) * 3.0
    joints = rng.integers(0, 5, size=(200, 4))
    weights = np.zeros((200, 4))
    weights[:, 0] = 1.0  # the other slots: weight 0 and any joint index
    np.testing.assert_allclose(
        dqs(p, joints, weights, mats), lbs(p, joints, weights, mats), rtol=0, atol=1e-12
    )


@pytest.mark.parametrize("name", NAMES)
def test_dqs_equals_lbs_for_single_influence_vertices_of_the_rigs(name: str, rigs) -> None:
    rig = rigs[name]
    m = rig.mesh
    single = (m.weights != 0).sum(axis=1) == 1
    assert single.any()
    for ex in sculpts.TABLES[name].examples:
        mats = _exact_joint_mats(rig, sculpts.pose_from_spec(rig, ex.pose))
        a = dqs(m.positions[single], m.joints[single], m.weights[single], mats)
        b = lbs(m.positions[single], m.joints[single], m.weights[single], mats)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=ex.name)


@pytest.mark.parametrize("name", NAMES)
def test_dqs_equals_lbs_at_rest(name: str, rigs) -> None:
    rig = rigs[name]
    m = rig.mesh
    identity = np.tile(np.eye(4), (rig.skin.joint_count, 1, 1))
    # The stored weights sum to 1 within float32 only; LBS uses them as given (its rest
    # result is p * sum(w)), DQS divides the sum out. With the sums made exact they agree.
    exact = m.weights / m.weights.sum(axis=1, keepdims=True)
    for w in (m.weights, exact):
        np.testing.assert_allclose(
            dqs(m.positions, m.joints, w, identity), m.positions, rtol=0, atol=1e-12
        )
    np.testing.assert_allclose(
        lbs(m.positions, m.joints, exact, identity), m.positions, rtol=0, atol=1e-12
    )
    # With the file's joint matrices (float32 inverse binds) the rest pose agrees to float32
    # precision, and the crease bulge is zero at rest.
    rest = rig.skeleton.rest_pose()
    diff = truth_pose(rig, rest, sculpts.bulges(name)) - lbs_pose(rig, rest)
    assert np.abs(diff).max() < 1e-6 * max(1.0, rig.bbox_diagonal())


def test_dqs_blends_antipodal_quaternions_by_hemisphere() -> None:
    """179 and 181 degrees about z: a 50/50 blend is the 180-degree rotation, not a collapse."""
    mats = np.tile(np.eye(4), (2, 1, 1))
    mats[0, :3, :3] = Rotation.from_euler("z", 179, degrees=True).as_matrix()
    mats[1, :3, :3] = Rotation.from_euler("z", 181, degrees=True).as_matrix()
    p = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.5]])
    joints = np.array([[0, 1], [1, 0]])
    weights = np.full((2, 2), 0.5)
    real, _ = blend_dual_quaternions(joints, weights, mats)
    np.testing.assert_allclose(np.abs(real[:, 2]), 1.0, atol=1e-12)
    np.testing.assert_allclose(dqs(p, joints, weights, mats), p * [-1.0, -1.0, 1.0], atol=1e-12)
    # LBS of the same blend collapses the points toward the axis (by cos(1 deg))
    assert np.linalg.norm(lbs(p, joints, weights, mats)[:, :2], axis=1)[0] < 1.0 - 1e-5


def test_dqs_rejects_non_rigid_matrices() -> None:
    mats = np.tile(np.eye(4), (1, 1, 1))
    mats[0, :3, :3] *= 1.1
    with pytest.raises(AssertionError, match="rigid"):
        dqs(np.zeros((1, 3)), np.zeros((1, 1), dtype=int), np.ones((1, 1)), mats)


def test_dqs_keeps_the_elbow_cross_section_where_lbs_collapses(rigs) -> None:
    """At a 90-degree elbow every ring of the tube keeps its radius under DQS; LBS pinches
    the 50/50 ring to ~72% of it."""
    rig = rigs["elbow"]
    m = rig.mesh
    pose = sculpts.pose_from_spec(rig, sculpts.joints(lowerarm=sculpts.euler(0, 0, 90)))
    mats, base = skinning_inputs(rig, pose)
    radius = float(np.linalg.norm(m.positions[0, 1:]))  # ring 0, vertex 0: (0, R, 0)
    segments = 24
    errors = {}
    for kind, posed in (
        ("dqs", dqs(base, m.joints, m.weights, mats)),
        ("lbs", lbs(base, m.joints, m.weights, mats)),
    ):
        rings = posed.reshape(-1, segments, 3)
        r = np.linalg.norm(rings - rings.mean(axis=1, keepdims=True), axis=2)
        errors[kind] = float(np.abs(r / radius - 1.0).max())
    assert errors["dqs"] < 1e-6  # float32 inverse binds aside, exactly rigid rings
    assert errors["lbs"] > 0.2
    assert errors["lbs"] > 1e5 * errors["dqs"]


def test_bulge_only_in_the_drivers_blend_zone(rigs) -> None:
    rig = rigs["elbow"]
    m = rig.mesh
    pose = sculpts.pose_from_spec(rig, sculpts.joints(lowerarm=sculpts.euler(0, 0, 90)))
    mats, base = skinning_inputs(rig, pose)
    no_bulge = dqs(base, m.joints, m.weights, mats)
    with_bulge = truth_pose(rig, pose, sculpts.bulges("elbow"))
    moved = np.linalg.norm(with_bulge - no_bulge, axis=1)
    single = (m.weights != 0).sum(axis=1) == 1
    assert moved[single].max() < 1e-12
    gain = sculpts.bulges("elbow")[0].gain
    assert 0.45 * gain < moved.max() <= 0.5 * gain + 1e-12  # sin^2(45 deg) = 1/2 at 50/50


# ----------------------------------------------------------------------------- files
@pytest.fixture(scope="module")
def regenerated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fixtures")
    subprocess.run(
        [sys.executable, str(FIXTURES / "make_fixtures.py"), "--out", str(out)],
        check=True,
        capture_output=True,
    )
    return out


def _generated(name: str) -> list[Path]:
    table = sculpts.TABLES[name]
    paths = [Path(ex.sculpt_path()) for ex in table.examples if ex.sculpt]
    return paths + [Path(f"{name}.{m}.yaml") for m in sculpts.spec_methods(name)]


@pytest.mark.parametrize("name", NAMES)
def test_sculpts_and_specs_regenerate_byte_identical(name: str, regenerated: Path) -> None:
    for rel in _generated(name):
        committed = FIXTURES / name / rel
        assert committed.is_file(), f"{committed} missing: run `make fixtures`"
        fresh = (regenerated / name / rel).read_bytes()
        assert fresh == committed.read_bytes(), f"{committed} is stale: run `make fixtures`"
    on_disk = sorted(p.name for p in (FIXTURES / name / "sculpts").iterdir())
    assert on_disk == sorted(rel.name for rel in _generated(name) if rel.parent.name)


@pytest.mark.parametrize("name", NAMES)
def test_sculpts_load_and_hold_the_truth(name: str, rigs) -> None:
    rig = rigs[name]
    for ex in sculpts.TABLES[name].examples:
        if ex.sculpt is None:
            continue
        path = FIXTURES / name / ex.sculpt_path()
        assert path.stat().st_size < 100_000
        got = read_positions(path, expected_vertices=rig.mesh.vertex_count)
        truth = sculpts.truth_at(rig, name, ex.pose)
        assert np.array_equal(got.astype(np.float32), truth.astype(np.float32)), ex.name
        # a real corrective: the truth is visibly off LBS at every example pose
        lbs_err = np.linalg.norm(
            truth - lbs_pose(rig, sculpts.pose_from_spec(rig, ex.pose)), axis=1
        )
        assert lbs_err.max() > 1e-3 * rig.bbox_diagonal(), ex.name


@pytest.mark.parametrize("name, method", [(n, m) for n in NAMES for m in sculpts.spec_methods(n)])
def test_specs_parse_and_match_the_table(name: str, method: str, rigs) -> None:
    path = FIXTURES / name / f"{name}.{method}.yaml"
    assert path.stat().st_size < 100_000
    spec = load_spec(path)
    rig = rigs[name]
    assert spec.solver.method == method and spec.mesh == rig.mesh.name
    names = [ex.name for ex in spec.examples]
    assert len(names) == len(set(names)) == len(sculpts.TABLES[name].examples)
    assert spec.output.animations == "all" and spec.output.tolerance == "auto"
    assert spec.output.sample_rate == 30
    for control in spec.controls:
        if control.kind == "rotation":
            assert find_node(rig.skeleton, control.ref) in rig.skin.joints
        else:
            assert control.ref in rig.mesh.target_names
    for ex in spec.examples:
        if ex.sculpt is not None:
            assert (path.parent / ex.sculpt).is_file()
        else:
            assert ex.corrective.morph_target in rig.mesh.target_names


@pytest.mark.parametrize("name", NAMES)
def test_example_poses_are_distinct_and_held_out_poses_resolve(name: str, rigs) -> None:
    rig = rigs[name]
    table = sculpts.TABLES[name]
    features = []
    for pose in [ex.pose for ex in table.examples] + [p for _, p in table.held_out]:
        nodepose = sculpts.pose_from_spec(rig, pose)
        q = nodepose.rotation[0][rig.skin.joints]
        q = q * np.where(q[:, 3:] < 0, -1.0, 1.0)
        w = nodepose.weights.get(rig.mesh_node, np.zeros((1, 0)))[0]
        features.append(np.concatenate([q.ravel(), w]))
    rest = rig.skeleton.rest_pose()
    q0 = rest.rotation[0][rig.skin.joints]
    features.append(
        np.concatenate(
            [
                (q0 * np.where(q0[:, 3:] < 0, -1.0, 1.0)).ravel(),
                rest.weights.get(rig.mesh_node, np.zeros((1, 0)))[0],
            ]
        )
    )
    f = np.array(features)
    gaps = np.linalg.norm(f[:, None] - f[None], axis=2) + np.eye(len(f)) * 10
    assert gaps.min() > 1e-2, "two example / held-out / rest poses coincide"
    names = [ex.name for ex in table.examples] + [n for n, _ in sculpts.held_out_poses(name)]
    assert len(names) == len(set(names))
    truth = sculpts.truth_at(rig, name, sculpts.held_out_poses(name)[0][1])
    assert truth.shape == rig.mesh.positions.shape and np.isfinite(truth).all()

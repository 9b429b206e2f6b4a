"""The JavaScript runtime (runtime/js) equals the Python reference ``DriverEvaluator``.

On every fixture bake, a helper-joints bake, the Fox and CesiumMan bakes of
tests/live_rigs.py, and synthetic blocks covering every kernel, rotation parameterization,
swing_dims, twist axis, translation and scalar controls, the polynomial tail, clamp, every
normalize mode and the falloff: at
the block's test vectors (the runtime's ``selfTest()``) and at 1,000 random poses per block
(near the examples, uniform random rotations, and translations/scalars far beyond the
examples), the cardinal and target weights agree within 1e-9 absolute.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, require_samples
from live_rigs import RIGS, bake_live_rig
from scipy.spatial.transform import Rotation

from psdbake.bake.pipeline import bake_file
from psdbake.bake.write.live import make_test_vectors
from psdbake.bake.write.metadata import FORMAT_VERSION, DriverEvaluator
from psdbake.gltf.document import load
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.psd.solve import build, solve

TOLERANCE = 1e-9
POSES = 1000
SPECS = sorted((ROOT / "fixtures").glob("*/*.yaml"))


def run_runtime(node_tools: Path, request: dict, tmp_path: Path) -> dict:
    path = tmp_path / "request.json"
    path.write_text(json.dumps(request))
    done = subprocess.run(
        ["node", str(node_tools / "drive.mjs"), str(path)],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def random_poses(drivers: dict, rng: np.random.Generator, count: int) -> list[list[list[float]]]:
    """``count`` poses' per-control local inputs: a third near an example (its test
    vector turned by ~0.15 rad, offsets moved by 10% of their span), a third uniform random
    rotations with offsets over 1.5x the span, a third as far with offsets 5x the span."""
    controls = drivers["controls"]
    examples = [v["inputs"] for v in drivers["test_vectors"] if v["name"].startswith("example:")]
    poses = []
    for p in range(count):
        mode = p % 3
        base = examples[int(rng.integers(len(examples)))] if examples else None
        pose = []
        for i, c in enumerate(controls):
            if c["kind"] == "rotation":
                rest = Rotation.from_quat(c["rest_rotation"])
                if mode == 0 and base is not None:
                    local = Rotation.from_quat(base[i]) * Rotation.from_rotvec(
                        rng.normal(0, 0.15, 3)
                    )
                else:
                    q = rng.normal(size=4)
                    local = rest * Rotation.from_quat(q / np.linalg.norm(q))
                pose.append(local.as_quat().tolist())
                continue
            rest_v = np.asarray(
                c["rest_translation"] if c["kind"] == "translation" else [c["rest_value"]]
            )
            spans = [np.abs(np.asarray(e[i]) - rest_v).max() for e in examples] or [1.0]
            span = max(float(max(spans)), 1e-3)
            if mode == 0 and base is not None:
                value = np.asarray(base[i]) + rng.normal(0, 0.1 * span, rest_v.shape)
            else:
                reach = 1.5 if mode == 1 else 5.0
                value = rest_v + rng.uniform(-reach * span, reach * span, rest_v.shape)
            pose.append(value.tolist())
        poses.append(pose)
    return poses


def python_weights(drivers: dict, poses: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cardinal (P, N), weights (P, M), distance to the nearest example over the median
    nearest-neighbour spacing of the examples (P,))."""
    ev = DriverEvaluator.from_block(drivers)
    inputs = [np.asarray([pose[i] for pose in poses]) for i in range(len(ev.controls))]
    values = ev.values_from_inputs(inputs)
    c = ev.cardinal(values)
    r = ev.space.distance_matrix(ev.space.features(values), ev.features)
    between = ev.space.distance_matrix(ev.features, ev.features)
    spacing = np.median(np.where(np.eye(len(between), dtype=bool), np.inf, between).min(axis=1))
    offset = 0.0 if ev.target_offset is None else ev.target_offset  # format 2: w = c E + o
    return c, c @ ev.target_weights + offset, r.min(axis=1) / spacing


def rounding_slack(drivers: dict, poses: list) -> np.ndarray:
    """Per pose, twice the textbook bound on the rounding error of the raw cardinal weights
    c = phi A + p B in float64 (2 (N + R) eps max_j sum |phi_k A_kj| + |p_r B_rj|): how
    far two correct implementations that sum in different orders may differ. Only the
    synthetic quintic block is held to it (|A| up to 1.8e5 against kernel values up to
    ~1e3 far from the examples: the raw weights cancel, and its slack reaches 1e-4; its
    normalize is none and it has no falloff, so c is raw). Every other block is held to
    1e-9 strictly."""
    from psdbake.psd.kernels import evaluate_kernel, polynomial_matrix

    ev = DriverEvaluator.from_block(drivers)
    inputs = [np.asarray([pose[i] for pose in poses]) for i in range(len(ev.controls))]
    x = ev.space.features(ev.values_from_inputs(inputs))
    phi = evaluate_kernel(ev.kernel, ev.space.distance_matrix(x, ev.features), ev.sigma)
    mag = np.abs(phi) @ np.abs(ev.matrix)
    if ev.powers.shape[0]:
        mag += np.abs(polynomial_matrix(x / ev.sigma, ev.powers)) @ np.abs(ev.poly_matrix)
    terms = ev.features.shape[0] + ev.powers.shape[0]
    return 2 * terms * np.finfo(float).eps * mag.max(axis=1)


def check_block(
    block: dict, node_tools: Path, tmp_path: Path, seed: int, cancelling: bool = False
) -> dict:
    """Runtime vs Python at the test vectors and at POSES random poses; ``cancelling``:
    the block's raw weights cancel (see :func:`rounding_slack`), held to 1e-9 + the slack."""
    drivers = block["drivers"]
    poses = random_poses(drivers, np.random.default_rng(seed), POSES)
    vectors = [v["inputs"] for v in drivers["test_vectors"]]
    out = run_runtime(node_tools, {"block": block, "poses": vectors + poses}, tmp_path)
    assert out["selfTest"]["count"] == len(drivers["test_vectors"])
    c, w, far = python_weights(drivers, vectors + poses)
    # some poses are far from every example (twice the examples' typical spacing)
    assert np.count_nonzero(far[len(vectors) :] > 2.0) >= POSES // 10, np.quantile(far, [0.5, 0.9])
    slack = np.zeros(len(c))
    if cancelling:
        slack = rounding_slack(drivers, vectors + poses)
        assert slack.max() > TOLERANCE  # else it needs no slack: test it strictly
    else:
        assert out["selfTest"]["ok"], out["selfTest"]
        assert out["selfTest"]["maxError"] <= TOLERANCE
    e_norm = np.abs(np.asarray(drivers["target_weights"])).sum(axis=0).max(initial=1.0)
    dc = np.abs(np.asarray(out["cardinal"]) - c).max(axis=1)
    dw = np.abs(np.asarray(out["weights"]).reshape(w.shape) - w).max(axis=1, initial=0.0)
    assert np.all(dc <= TOLERANCE + slack), (dc.max(), slack[dc.argmax()])
    assert np.all(dw <= TOLERANCE + slack * e_norm), dw.max()
    return {"cardinal": float(dc.max()), "weights": float(dw.max()), "slack": float(slack.max())}


def _mesh_block(path: Path) -> dict:
    doc = load(path)
    blocks = [
        m["extras"]["psdbake"] for m in doc.json["meshes"] if "psdbake" in m.get("extras", {})
    ]
    assert len(blocks) == 1
    return blocks[0]


@pytest.mark.parametrize("spec_path", SPECS, ids=[p.name for p in SPECS])
def test_runtime_equals_python_on_fixture_bakes(
    spec_path: Path, tmp_path: Path, node_tools: Path
) -> None:
    out = tmp_path / "out.glb"
    bake_file(spec_path.parent / f"{spec_path.parent.name}.glb", spec_path, out)
    diffs = check_block(_mesh_block(out), node_tools, tmp_path, seed=7)
    print(f"{spec_path.name}: max |JS - Python| {diffs}")


@pytest.mark.samples
@pytest.mark.parametrize("model", list(RIGS))
def test_runtime_equals_python_on_sample_rigs(model: str, tmp_path: Path, node_tools: Path) -> None:
    require_samples()
    out = bake_live_rig(RIGS[model], tmp_path / model)
    diffs = check_block(_mesh_block(out), node_tools, tmp_path, seed=11)
    print(f"{model}: max |JS - Python| {diffs}")


# ---------------------------------------------------------------------------------------
# synthetic blocks: every kernel / parameterization / post-processing option

_AXIS = (0.3, -0.5, 0.8)
# (kernel, degree, controls, normalize, clamp, falloff)
SYNTHETIC = [
    ("gaussian", None, [("rotvec", "x", 2)], "none", False, "auto"),
    ("wendland", None, [("swing_twist", "x", 2), ("translation",)], "always", False, "auto"),
    ("inverse_multiquadric", None, [("swing_twist", _AXIS, 3)], "above_one", True, "none"),
    ("inverse_quadratic", None, [("swing", "y", 2), ("scalar",)], "bounded", False, "auto"),
    ("multiquadric", 0, [("swing", _AXIS, 3)], "none", False, 0.4),
    ("linear", 0, [("twist", "z", 2)], "bounded", True, "auto"),
    ("thin_plate", 1, [("quaternion", "x", 2)], "none", False, "none"),
    ("cubic", 1, [("rotvec", "x", 2), ("translation",)], "above_one", False, "auto"),
    ("quintic", 2, [("twist", _AXIS, 2)], "none", False, "none"),
    ("gaussian", 1, [("rotvec", "x", 2), ("swing_twist", "y", 2), ("scalar",)], "always", True,
     "auto"),
]  # fmt: skip


def synthetic_block(index: int) -> dict:
    """A v1 block from a real solve: random examples, random rests, random E."""
    kernel, degree, specs, normalize, clamp, falloff = SYNTHETIC[index]
    rng = np.random.default_rng(100 + index)
    controls, meta, values = [], [], []
    n = 14
    for i, s in enumerate(specs):
        if s[0] in ("translation", "scalar"):
            kind = s[0]
            controls.append(Control(f"c{i}", kind=kind, scale=2.0))
            width = 3 if kind == "translation" else 1
            rest = rng.normal(size=width)
            meta.append(
                {"node": i, "node_name": f"n{i}", "target": None}
                | (
                    {"rest_translation": rest.tolist()}
                    if kind == "translation"
                    else {"rest_value": float(rest[0]), "target": 0, "node": None}
                )
            )
            values.append(rng.normal(0, 0.6, (n, width)) if width == 3 else rng.normal(0, 0.6, n))
            continue
        param, axis, dims = s
        controls.append(
            Control(f"c{i}", parameterization=param, twist_axis=axis, swing_dims=dims, scale=1.3)
        )
        q = rng.normal(size=4)
        rest = (q / np.linalg.norm(q)).tolist()
        meta.append({"node": i, "node_name": f"n{i}", "target": None, "rest_rotation": rest})
        values.append(Rotation.from_rotvec(rng.normal(0, 0.6, (n, 3))).as_quat())
    space = PoseSpace(controls)
    names = [f"e{k}" for k in range(n)]
    solver = solve(
        build(
            space.features(values),
            names,
            space=space,
            kernel=kernel,
            degree=degree,
            normalize=normalize,
            clamp=clamp,
            falloff=falloff,
        )
    )
    drivers = solver.describe()
    drivers["controls"] = [
        dict(d) | m
        for d, m in zip(drivers["controls"], meta, strict=True)  # type: ignore[arg-type]
    ]
    m = 5
    drivers["target_weights"] = rng.normal(size=(n + 1, m)).tolist()
    return {
        "version": FORMAT_VERSION,
        "method": "psd",
        "targets": {"first": 1, "count": m, "names": [f"t{j}" for j in range(m)]},
        "drivers": drivers,
    }, values


@pytest.mark.parametrize("index", range(len(SYNTHETIC)), ids=[s[0] for s in SYNTHETIC])
def test_runtime_equals_python_on_synthetic_blocks(
    index: int, tmp_path: Path, node_tools: Path
) -> None:
    block, values = synthetic_block(index)
    drivers = block["drivers"]
    # test vectors need example inputs: the examples' local values, like the bake's
    vectors = []
    for k in range(len(values[0])):
        inputs = []
        for c, v in zip(drivers["controls"], values, strict=True):
            if c["kind"] == "rotation":
                inputs.append(
                    (Rotation.from_quat(c["rest_rotation"]) * Rotation.from_quat(v[k])).as_quat()
                )
            elif c["kind"] == "translation":
                inputs.append(np.asarray(c["rest_translation"]) + v[k])
            else:
                inputs.append(np.asarray([c["rest_value"] + v[k]]))
        vectors.append(inputs)
    drivers["test_vectors"] = [
        {"name": f"example:{k}", "inputs": [np.asarray(x).tolist() for x in inputs]}
        for k, inputs in enumerate(vectors)
    ]
    ev = DriverEvaluator.from_block(drivers)
    for v in drivers["test_vectors"]:
        flat = [np.asarray(x).reshape(1, -1) for x in v["inputs"]]
        c = ev.cardinal(ev.values_from_inputs(flat))[0]
        v["cardinal"], v["weights"] = c.tolist(), (c @ ev.target_weights).tolist()
    cancelling = SYNTHETIC[index][0] == "quintic"
    diffs = check_block(block, node_tools, tmp_path, seed=index, cancelling=cancelling)
    print(f"synthetic {SYNTHETIC[index][0]}: max |JS - Python| {diffs}")


def test_make_test_vectors_are_deterministic_and_blender_safe() -> None:
    """Same vectors on a second call; only str / float / lists of floats (no nulls, no
    mixed-type lists), as Blender custom properties keep them."""
    from psdbake.bake.spec.rigging import load_rig

    doc = load(ROOT / "tests/goldens/elbow.psd.glb")
    block = _mesh_block(ROOT / "tests/goldens/elbow.psd.glb")
    rig = load_rig(doc, 0)
    drivers = {k: v for k, v in block["drivers"].items() if k != "test_vectors"}
    rest_pose = rig.skeleton.rest_pose()
    a = make_test_vectors(drivers, rig.skeleton, rig.mesh, rig.mesh_node, [("x", rest_pose)])
    b = make_test_vectors(drivers, rig.skeleton, rig.mesh, rig.mesh_node, [("x", rest_pose)])
    assert json.dumps(a) == json.dumps(b)

    def types(value: object) -> set[type]:
        if isinstance(value, list):
            inner = [types(v) for v in value]
            assert len({frozenset(t) for t in inner}) <= 1, value  # one element type
            return set().union(*inner) if inner else set()
        if isinstance(value, dict):
            return set().union(*(types(v) for v in value.values()))
        return {type(value)}

    assert types(a) <= {str, float}
    assert [v["name"] for v in a] == ["rest", "example:x", *(f"random:{k}" for k in range(4))]
    assert all(len(v["cardinal"]) == len(drivers["features"]) for v in a)


def test_runtime_equals_python_on_a_helper_joints_bake(tmp_path: Path, node_tools: Path) -> None:
    """output.encoding: joints: no targets (E is N x 0), the runtime's cardinal weights are
    what the helpers blend (psdbake.bake.helpers_meta)."""
    from test_bake_helpers import ELBOW, _spec

    spec = _spec(tmp_path, "joints", encoding="joints", helper_joints=4)
    out = tmp_path / "joints.glb"
    bake_file(ELBOW / "elbow.glb", spec, out)
    block = _mesh_block(out)
    assert block["encoding"] == "joints" and block["drivers"]["test_vectors"]
    diffs = check_block(block, node_tools, tmp_path, seed=3)
    print(f"helper joints: max |JS - Python| {diffs}")


def test_three_adapter_overrides_only_psdbakes_targets(node_tools: Path) -> None:
    """runtime/js/three.js under Node on the morphs golden (a scalar control on the mesh's own
    morph target, two targets of its own before psdbake's): after AnimationMixer plays each
    clip, live.update() leaves the mesh's own weights exactly as the mixer set them and
    sets psdbake's to the reference's at three's pose (1e-9)."""
    from psdbake.bake.spec.rigging import load_rig
    from psdbake.bake.write.live import drive_pose

    path = ROOT / "tests/goldens/morphs.psd.glb"
    doc = load(path)
    rig = load_rig(doc, 0)
    block = _mesh_block(path)
    first = block["targets"]["first"]
    assert first > 0 and any(c["kind"] == "scalar" for c in block["drivers"]["controls"])
    jobs = [{"clip": c.index, "times": [0.1, 0.3, 0.55, 0.8]} for c in rig.clips]
    done = subprocess.run(
        ["node", str(node_tools / "three_live.mjs"), str(path), json.dumps(jobs)],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["selfTest"][0]["ok"]
    worst, moved = 0.0, 0.0
    for frame in out["frames"]:
        before, after = np.asarray(frame["before"]), np.asarray(frame["after"])
        assert np.array_equal(before[:first], after[:first])  # the mesh's own morphs
        pose = rig.skeleton.rest_pose()
        for n, q in frame["rotations"].items():
            pose = pose.with_rotation(int(n), np.asarray(q))
        pose = pose.with_weights(rig.mesh_node, before)
        driven = drive_pose(block, rig.mesh, rig.skeleton, pose, rig.mesh_node)
        expected = driven.weights[rig.mesh_node][0, first:]
        worst = max(worst, float(np.abs(after[first:] - expected).max()))
        moved = max(moved, float(np.abs(after[first:] - before[first:]).max()))
    assert worst <= TOLERANCE, worst
    assert moved > 0  # the live weights replaced the baked channel's (they differ a little)

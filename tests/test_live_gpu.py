"""``output.live: gpu``: the exact WPSD tables in the file, read back, and the JS runtime's
CPU part (runtime/js WpsdRows, wpsdDeltas) against psdbake's exact WPSD.

Held: the file's tables give psdbake's exact WPSD at random poses within the float32
storage of the correctives (FILE_TOL of the largest corrective); the JS runtime's row table
equals the one Python computes from the file to JS_TOL (float64, reassociated); the
baked file stays valid (Khronos validator: no errors, no warning a plain bake lacks); a
re-bake without ``live: gpu`` removes the accessors; the spec refuses gpu for PSD and
joints (exit 2). The GPU itself: tests/test_live_gpu_three.py.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from gltf_validator import summarize, validate_many
from live_gpu import Reference, random_pose, write_forearm
from scipy.spatial.transform import Rotation

from psdbake.bake.pipeline import bake_file
from psdbake.bake.write.gpu import read_gpu, read_gpu_lengths
from psdbake.bake.write.live import control_inputs
from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.gltf.document import load, save
from psdbake.psd.wpsd.live import apply_rows, bounded, row_weights, vertex_limits

#: file vs exact, relative to the largest corrective: d_ik stored as float32 (6e-8
#: relative) times sum_k |c_k| (<= ~1.05 with the defaults)
FILE_TOL = 3e-7
#: JS table vs the Python table from the same file (float64 both)
JS_TOL = 1e-12
POSES = 12


def _spec_with(path: Path, out: Path, live: str | None, extra: str = "") -> Path:
    text = path.read_text()
    if live is not None:
        text = text.replace("output:\n", f"output:\n  live: {live}\n", 1)
    text = text.replace("solver:\n", f"solver:\n{extra}", 1) if extra else text
    out.write_text(text)
    return out


@pytest.fixture(scope="module")
def elbow(tmp_path_factory: pytest.TempPathFactory) -> dict:
    folder = tmp_path_factory.mktemp("gpu") / "elbow"
    shutil.copytree(ROOT / "fixtures/elbow", folder)
    spec = _spec_with(folder / "elbow.wpsd.yaml", folder / "gpu.yaml", "gpu")
    out = folder / "out.glb"
    report = bake_file(folder / "elbow.glb", spec, out)
    ref = Reference.of(folder / "elbow.glb", spec, report.sigma_scale)
    return {"folder": folder, "spec": spec, "out": out, "report": report, "ref": ref}


def _block(path: Path) -> dict:
    doc = load(path)
    return next(
        m["extras"]["psdbake"] for m in doc.json["meshes"] if "psdbake" in m.get("extras", {})
    )


def _poses(ref: Reference, seed: int) -> list:
    rng = np.random.default_rng(seed)
    return [random_pose(ref.prep, rng, sd) for sd in np.linspace(0.2, 1.5, POSES)]


@pytest.fixture(scope="module")
def gaussian(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The elbow with the Gaussian (WPSD's default kernel): its bound is looser between the
    examples (issue 26), and active there on the elbow's twisted flexes."""
    folder = tmp_path_factory.mktemp("gpu") / "elbow"
    shutil.copytree(ROOT / "fixtures/elbow", folder)
    text = (folder / "elbow.wpsd.yaml").read_text()
    assert "kernel: wendland" in text
    (folder / "g.wpsd.yaml").write_text(text.replace("kernel: wendland", "kernel: gaussian"))
    spec = _spec_with(folder / "g.wpsd.yaml", folder / "gpu.yaml", "gpu")
    out = folder / "out.glb"
    report = bake_file(folder / "elbow.glb", spec, out)
    ref = Reference.of(folder / "elbow.glb", spec, report.sigma_scale)
    return {"folder": folder, "spec": spec, "out": out, "report": report, "ref": ref}


def _between_poses(ref: Reference) -> list:
    """The lower arm flexed 40-70 deg and twisted 75-90 deg (between flex_45, flex_90,
    twist_90 and flex_90_twist_45, where the Gaussian elbow's bound shortens), and
    flexed 130-140 deg, past flex_120."""
    skeleton = ref.prep.rig.skeleton
    node = ref.prep.binding.controls[-1].node
    rest = Rotation.from_quat(skeleton.rest_rotation[node])
    out = []
    for flex, twist in [
        (40, 90),
        (50, 90),
        (60, 90),
        (70, 90),
        (50, 75),
        (60, 75),
        (130, 30),
        (140, 15),
    ]:
        q = (rest * Rotation.from_euler("XYZ", [twist, 0, flex], degrees=True)).as_quat()
        out.append(skeleton.rest_pose().with_rotation(node, q[None]))
    return out


def _file_vs_exact(
    bake: dict, poses: list, between: bool = True, follow: bool = True
) -> tuple[float, float]:
    """Worst |file tables - exact| and |exact| over ``poses``, of the largest corrective;
    ``between`` False: the file's bound evaluated with the plain b_i (an old shader);
    ``follow`` False: the looser limit without the posed lengths (the shader before)."""
    ref: Reference = bake["ref"]
    doc = load(bake["out"])
    block = _block(bake["out"])
    tables, positions, limit = read_gpu(doc, block)
    lengths = read_gpu_lengths(doc, block) if follow else None
    assert (limit is not None) == ref.prep.spec.solver.bound_mode()
    evaluator = DriverEvaluator.from_block(block["drivers"])
    rig = ref.prep.rig
    scale = np.abs(ref.correctives).max()
    worst, moved = 0.0, 0.0
    for pose in poses:
        exact = ref.deltas(pose)
        inputs = control_inputs(
            block["drivers"]["controls"], rig.skeleton, rig.mesh, pose, rig.mesh_node
        )
        x = evaluator.space.features(evaluator.values_from_inputs(inputs))
        dq = evaluator.space.control_sq_distances(x, evaluator.features)
        got = apply_rows(row_weights(tables, dq), tables.row_index, positions)
        if limit is not None:
            b = vertex_limits(tables, dq, limit, lengths) if between else limit
            got = bounded(got, ref.linear(pose), b)
        worst = max(worst, float(np.abs(got - exact).max()) / scale)
        moved = max(moved, float(np.abs(exact).max()) / scale)
    return worst, moved


def test_file_tables_give_exact_wpsd(elbow: dict) -> None:
    worst, moved = _file_vs_exact(elbow, _poses(elbow["ref"], 1))
    assert "between_factor" not in _block(elbow["out"])["gpu"]  # wendland: the plain b_i
    print(f"elbow: file tables vs exact WPSD {worst:.3g} of the largest corrective")
    assert moved > 0.1  # the poses do drive correctives
    assert worst <= FILE_TOL


def test_file_tables_give_exact_wpsd_bounded_between_the_examples(gaussian: dict) -> None:
    """Issue 26: the Gaussian's limit between the examples, b_i (1 + (F - 1) n_u), in the
    file (between_factor, between_share) gives the bake's exact field; the plain b_i (what
    the shader evaluated before) misses it by far more than the tolerance there."""
    from psdbake.psd.bound import BETWEEN_FACTOR, BETWEEN_SHARE

    gpu = _block(gaussian["out"])["gpu"]
    assert (gpu["between_factor"], gpu["between_share"]) == (BETWEEN_FACTOR, BETWEEN_SHARE)
    poses = _between_poses(gaussian["ref"]) + _poses(gaussian["ref"], 1)
    worst, moved = _file_vs_exact(gaussian, poses)
    plain, _ = _file_vs_exact(gaussian, poses, between=False)
    print(
        f"gaussian elbow: file tables vs exact WPSD {worst:.3g} of the largest corrective "
        f"(with the plain bound {plain:.3g})"
    )
    assert moved > 0.1
    assert worst <= FILE_TOL
    assert plain > 1e3 * FILE_TOL  # the poses are where the between limit matters


@pytest.fixture(scope="module")
def forearm(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """tests/test_wpsd_forearm.py's candy-wrapper forearm, Gaussian WPSD defaults: deep
    between its twists the bound's limit follows the examples' posed lengths."""
    folder = tmp_path_factory.mktemp("gpu")
    glb, spec = write_forearm(folder)
    out = folder / "out.glb"
    report = bake_file(glb, spec, out)
    ref = Reference.of(glb, spec, report.sigma_scale)
    return {"folder": folder, "glb": glb, "spec": spec, "out": out, "report": report, "ref": ref}


def _twist_poses(ref: Reference) -> list:
    """The wrist twisted between (and past) the forearm's examples at +-75 and +-150 deg."""
    skeleton = ref.prep.rig.skeleton
    node = ref.prep.binding.controls[0].node
    rest = Rotation.from_quat(skeleton.rest_rotation[node])
    out = []
    for twist in (-170, -130, -110, -95, -40, 20, 40, 100, 115, 130, 165):
        q = (rest * Rotation.from_euler("x", twist, degrees=True)).as_quat()
        out.append(skeleton.rest_pose().with_rotation(node, q[None]))
    return out


def test_file_tables_give_exact_wpsd_following_the_posed_lengths(forearm: dict) -> None:
    """Issue 26's forearm: deep between the examples the limit also follows the
    interpolant of their posed lengths (length_factor, length_floor, the lengths accessor);
    the file gives the bake's exact field, the looser limit alone (what the shader
    evaluated before) misses it by far more than the tolerance there."""
    gpu = _block(forearm["out"])["gpu"]
    assert "lengths" in gpu["accessors"] and "length_factor" in gpu
    poses = _twist_poses(forearm["ref"]) + _poses(forearm["ref"], 1)
    worst, moved = _file_vs_exact(forearm, poses)
    old, _ = _file_vs_exact(forearm, poses, follow=False)
    print(
        f"forearm: file tables vs exact WPSD {worst:.3g} of the largest corrective "
        f"(with the looser limit alone {old:.3g})"
    )
    assert moved > 0.1
    assert worst <= FILE_TOL
    assert old > 1e3 * FILE_TOL  # the poses are where the length limit matters


def _accessor_data(path: Path) -> dict[str, np.ndarray]:
    """Every accessor's decoded data by (mesh/animation-free) position, gpu ones left out."""
    from psdbake.gltf.accessors import read_accessor

    doc = load(path)
    out = {}
    for i, a in enumerate(doc.json["accessors"]):
        if not str(a.get("name", "")).startswith("psdbake_gpu"):
            out[f"{len(out)}:{a.get('type')}:{a.get('count')}"] = read_accessor(doc, i)
    return out


def test_forearm_bakes_the_same_with_and_without_gpu(forearm: dict, tmp_path: Path) -> None:
    """The baked targets and curves do not depend on output.live: gpu (the bound follows
    the posed lengths in both); only the gpu block and its accessors differ."""
    glb, plain_spec = write_forearm(tmp_path, live=None)
    plain = tmp_path / "plain.glb"
    bake_file(glb, plain_spec, plain)
    a, b = _accessor_data(plain), _accessor_data(forearm["out"])
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    block_a, block_b = _block(plain), _block(forearm["out"])
    assert {k: v for k, v in block_b.items() if k != "gpu"} == block_a
    assert len(load(forearm["out"]).json["accessors"]) == len(a) + 5  # the gpu ones


def _js_vs_python(bake: dict, poses: list, node_tools: Path, tmp_path: Path) -> tuple:
    """Worst |JS table - Python| and |JS deltas - Python| (of the largest corrective) from
    the same file at ``poses``, and the largest row limit multiple the JS reported."""
    ref: Reference = bake["ref"]
    doc = load(bake["out"])
    block = _block(bake["out"])
    tables, positions, limit = read_gpu(doc, block)
    lengths = read_gpu_lengths(doc, block)
    rig = ref.prep.rig
    evaluator = DriverEvaluator.from_block(block["drivers"])
    inputs = [
        control_inputs(block["drivers"]["controls"], rig.skeleton, rig.mesh, p, rig.mesh_node)
        for p in poses
    ]
    linear = [ref.linear(p)[0].reshape(-1).tolist() for p in poses]
    request = {
        "file": str(bake["out"]),
        "mesh": rig.mesh.index,
        "poses": [[np.atleast_1d(v[0]).tolist() for v in inp] for inp in inputs],
        "linear": linear,
    }
    path = tmp_path / "request.json"
    path.write_text(json.dumps(request))
    done = subprocess.run(
        ["node", str(node_tools / "wpsd_rows.mjs"), str(path)],
        capture_output=True, text=True, check=True, timeout=120,
    )  # fmt: skip
    result = json.loads(done.stdout)
    scale = np.abs(positions).max()
    worst_c, worst_d, most = 0.0, 0.0, 1.0
    for p, inp in enumerate(inputs):
        x = evaluator.space.features(evaluator.values_from_inputs(inp))
        dq = evaluator.space.control_sq_distances(x, evaluator.features)
        c = row_weights(tables, dq)[0]
        worst_c = max(worst_c, float(np.abs(np.asarray(result["tables"][p]) - c.reshape(-1)).max()))
        want = apply_rows(c[None], tables.row_index, positions)
        if limit is not None:
            want = bounded(want, ref.linear(poses[p]), vertex_limits(tables, dq, limit, lengths))
        got = np.asarray(result["deltas"][p]).reshape(-1, 3)
        worst_d = max(worst_d, float(np.abs(got - want[0]).max()) / scale)
        most = max(most, max(result["scales"][p]))
    return worst_c, worst_d, most


@pytest.mark.node
def test_js_rows_equal_python(elbow: dict, node_tools: Path, tmp_path: Path) -> None:
    worst_c, worst_d, most = _js_vs_python(elbow, _poses(elbow["ref"], 2), node_tools, tmp_path)
    print(f"elbow: JS rows vs Python {worst_c:.3g}, JS deltas {worst_d:.3g} of the largest")
    assert most == 1.0  # wendland: no between bound
    assert worst_c <= JS_TOL and worst_d <= JS_TOL


@pytest.mark.node
def test_js_rows_equal_python_bounded_between_the_examples(
    gaussian: dict, node_tools: Path, tmp_path: Path
) -> None:
    poses = _between_poses(gaussian["ref"]) + _poses(gaussian["ref"], 2)
    worst_c, worst_d, most = _js_vs_python(gaussian, poses, node_tools, tmp_path)
    print(f"gaussian elbow: JS rows vs Python {worst_c:.3g}, JS deltas {worst_d:.3g}")
    assert most > 1.0  # some row's limit is looser between the examples
    assert worst_c <= JS_TOL and worst_d <= JS_TOL


@pytest.mark.node
def test_js_rows_equal_python_following_the_posed_lengths(
    forearm: dict, node_tools: Path, tmp_path: Path
) -> None:
    poses = _twist_poses(forearm["ref"]) + _poses(forearm["ref"], 2)
    worst_c, worst_d, most = _js_vs_python(forearm, poses, node_tools, tmp_path)
    print(f"forearm: JS rows vs Python {worst_c:.3g}, JS deltas {worst_d:.3g}")
    assert most > 1.0
    assert worst_c <= JS_TOL and worst_d <= JS_TOL


@pytest.mark.node
def test_validator_no_new_warnings(elbow: dict, node_tools: Path, tmp_path: Path) -> None:
    folder = elbow["folder"]
    plain = tmp_path / "plain.glb"
    bake_file(folder / "elbow.glb", folder / "elbow.wpsd.yaml", plain)
    reports = validate_many([elbow["out"], plain], node_tools)
    gpu, base = (
        summarize(reports[Path(elbow["out"]).resolve()]),
        summarize(reports[plain.resolve()]),
    )
    assert gpu["numErrors"] == 0, gpu["codes"]
    new = {k for k in gpu["codes"] if k[0] in ("error", "warning")} - set(base["codes"])
    assert not new, new
    # the four accessors only the block names: reported as unused (an info), nothing worse
    infos = gpu["codes"][("info", "UNUSED_OBJECT")] - base["codes"].get(
        ("info", "UNUSED_OBJECT"), 0
    )
    assert infos == 4, gpu["codes"]


def test_rebake_without_gpu_removes_the_accessors(elbow: dict, tmp_path: Path) -> None:
    folder = elbow["folder"]
    plain = tmp_path / "plain.glb"
    bake_file(folder / "elbow.glb", folder / "elbow.wpsd.yaml", plain)
    again = tmp_path / "again.glb"
    bake_file(elbow["out"], folder / "elbow.wpsd.yaml", again)
    a, b = load(plain).json, load(again).json
    assert "gpu" not in _block(again)
    assert len(b["accessors"]) == len(a["accessors"])
    assert not [x for x in b["accessors"] if str(x.get("name", "")).startswith("psdbake_gpu")]
    # and a gpu re-bake of a gpu bake holds one set
    twice = tmp_path / "twice.glb"
    bake_file(elbow["out"], elbow["spec"], twice)
    names = [x.get("name") for x in load(twice).json["accessors"]]
    keys = ["vertex", "positions", "rows", "normals"]
    assert sorted(n for n in names if str(n).startswith("psdbake_gpu")) == sorted(
        f"psdbake_gpu_0_{k}" for k in keys
    )
    assert _block(twice)["gpu"]["names"] == {k: f"psdbake_gpu_0_{k}" for k in keys}


def test_rebake_of_a_renumbered_copy_holds_one_set(elbow: dict, tmp_path: Path) -> None:
    """The strip finds the old gpu data by name, as the readers do: hints that a tool's
    renumbering left pointing at other accessors neither keep the old set nor remove
    another accessor (it kept a second set, and read_gpu then found two of each name)."""
    doc = load(elbow["out"])
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    block["gpu"]["accessors"] = {k: 0 for k in block["gpu"]["accessors"]}  # stale hints
    stale = tmp_path / "stale.glb"
    save(doc, stale)
    again = tmp_path / "again.glb"
    bake_file(stale, elbow["spec"], again)
    names = [x.get("name") for x in load(again).json["accessors"]]
    assert sorted(n for n in names if str(n).startswith("psdbake_gpu")) == sorted(
        block["gpu"]["names"].values()
    )
    assert len(names) == len(load(elbow["out"]).json["accessors"])  # accessor 0 kept
    np.testing.assert_array_equal(
        read_gpu(load(again), _block(again))[1],
        read_gpu(load(elbow["out"]), _block(elbow["out"]))[1],
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "fixture, extra, message",
    [
        ("elbow.psd.yaml", "", "output.live: gpu evaluates WPSD"),
        ("elbow.wpsd.yaml", "", "drives morph targets, not joints"),
    ],
)
def test_spec_refuses_gpu(
    elbow: dict, tmp_path: Path, fixture: str, extra: str, message: str
) -> None:
    folder = elbow["folder"]
    spec = _spec_with(folder / fixture, tmp_path / "s.yaml", "gpu")
    if "joints" in message:
        spec.write_text(spec.read_text().replace("output:\n", "output:\n  encoding: joints\n", 1))
    exe = Path(sys.executable).parent / "psdbake"
    done = subprocess.run(
        [str(exe), "bake", str(folder / "elbow.glb"), str(spec), "-o", str(tmp_path / "o.glb")],
        capture_output=True, text=True, check=False, timeout=300,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "o.glb").exists()


def test_gpu_block_follows_the_schema(elbow: dict) -> None:
    from test_drivers_schema import SCHEMA, errors

    block = _block(elbow["out"])
    assert errors(block, SCHEMA) == []
    broken = {**block, "gpu": {**block["gpu"], "version": 2}}
    assert errors(broken, SCHEMA)


@pytest.mark.slow
def test_cli_bake_writes_the_gpu_block(elbow: dict, tmp_path: Path) -> None:
    """README's ``live: gpu`` through the installed command."""
    exe = Path(sys.executable).parent / "psdbake"
    out = tmp_path / "cli.glb"
    done = subprocess.run(
        [str(exe), "bake", str(elbow["folder"] / "elbow.glb"), str(elbow["spec"]), "-o", str(out)],
        capture_output=True, text=True, check=False, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    gpu = _block(out)["gpu"]
    assert gpu["version"] == 1 and gpu["vertex_count"] == 960 and gpu["bound"] is True
    assert set(gpu["accessors"]) == {"vertex", "positions", "normals", "rows"}


def test_gpu_accessors_found_by_name(elbow: dict) -> None:
    """The names are the reference, the indices hints: a renumbered index still finds its
    data; a removed accessor is refused (attachGpu does the same, by the same names)."""
    from psdbake.errors import GltfError

    doc = load(elbow["out"])
    block = _block(elbow["out"])
    want = read_gpu(doc, block)[1]
    block["gpu"]["accessors"]["positions"] = 0  # a stale hint
    np.testing.assert_array_equal(read_gpu(doc, block)[1], want)
    index = next(
        i for i, a in enumerate(doc.json["accessors"]) if a.get("name") == "psdbake_gpu_0_rows"
    )
    doc.json["accessors"][index]["name"] = "renamed"
    with pytest.raises(GltfError, match="no accessor is named psdbake_gpu_0_rows"):
        read_gpu(doc, block)


@pytest.mark.node
def test_gpu_data_survives_gltf_transform(elbow: dict, node_tools: Path, tmp_path: Path) -> None:
    """gltf-transform copy keeps the unused accessors and the extras but renumbers the
    accessors: the names find the same data."""
    copied = tmp_path / "copied.glb"
    tool = node_tools / "node_modules/.bin/gltf-transform"
    subprocess.run(
        [str(tool), "copy", str(elbow["out"]), str(copied)],
        cwd=node_tools, capture_output=True, text=True, check=True, timeout=300,
    )  # fmt: skip
    a, b = load(elbow["out"]), load(copied)
    ta, pa, la = read_gpu(a, _block(elbow["out"]))
    tb, pb, lb = read_gpu(b, _block(copied))
    hints = _block(copied)["gpu"]["accessors"]
    names = {k: b.json["accessors"][i].get("name") for k, i in hints.items()}
    assert names != _block(copied)["gpu"]["names"]  # renumbered: the hints are stale
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(ta.a, tb.a)
    np.testing.assert_array_equal(la, lb)


def test_between_fields_follow_the_schema_and_are_checked(gaussian: dict) -> None:
    """Issue 26's between_factor / between_share: in the schema (both or neither, F >= 1,
    s in [0, 1)); read_gpu refuses what the schema refuses, and a block without them (an
    older file) reads as the plain bound."""
    from test_drivers_schema import SCHEMA, errors

    from psdbake.errors import GltfError

    doc = load(gaussian["out"])
    block = _block(gaussian["out"])
    assert errors(block, SCHEMA) == []
    gpu = block["gpu"]
    bad = [
        {"between_factor": 0.9},
        {"between_share": 1.0},
        {"between_share": -0.1},
        {"between_factor": True},
        {"between_factor": "1.5"},
    ]
    for change in bad:
        broken = {**block, "gpu": {**gpu, **change}}
        assert errors(broken, SCHEMA), change
        with pytest.raises(GltfError, match="between_factor must be a number >= 1"):
            read_gpu(doc, broken)
    lone = {k: v for k, v in gpu.items() if k != "between_share"}
    assert errors({**block, "gpu": lone}, SCHEMA)
    with pytest.raises(GltfError, match="both or neither"):
        read_gpu(doc, {**block, "gpu": lone})
    with pytest.raises(GltfError, match="needs falloff and bound true"):
        read_gpu(doc, {**block, "gpu": {**gpu, "bound": False}})
    old = {k: v for k, v in gpu.items() if not k.startswith(("between_", "length_"))}
    assert errors({**block, "gpu": old}, SCHEMA) == []
    assert read_gpu(doc, {**block, "gpu": old})[0].between is None
    assert read_gpu(doc, block)[0].between == (gpu["between_factor"], gpu["between_share"])


def test_length_fields_follow_the_schema_and_are_checked(gaussian: dict) -> None:
    """Issue 26's forearm: length_factor / length_floor and the lengths accessor in the
    schema (both or neither, G > 0, R in [0, 1], with between_factor); read_gpu refuses
    what the schema refuses, and a block with the between fields but not these (baked
    before them) reads as the looser limit alone."""
    from test_drivers_schema import SCHEMA, errors

    from psdbake.errors import GltfError
    from psdbake.psd.bound import LENGTH_FACTOR, LENGTH_FLOOR

    doc = load(gaussian["out"])
    block = _block(gaussian["out"])
    gpu = block["gpu"]
    assert (gpu["length_factor"], gpu["length_floor"]) == (LENGTH_FACTOR, LENGTH_FLOOR)
    assert gpu["names"]["lengths"] == "psdbake_gpu_0_lengths"
    assert read_gpu(doc, block)[0].lengths == (LENGTH_FACTOR, LENGTH_FLOOR)
    for change in [
        {"length_factor": 0.0},
        {"length_factor": -1.0},
        {"length_floor": 1.5},
        {"length_floor": -0.1},
        {"length_factor": True},
        {"length_floor": "0.7"},
    ]:
        broken = {**block, "gpu": {**gpu, **change}}
        assert errors(broken, SCHEMA), change
        with pytest.raises(GltfError, match="length_factor must be a number > 0"):
            read_gpu(doc, broken)
    lone = {k: v for k, v in gpu.items() if k != "length_floor"}
    assert errors({**block, "gpu": lone}, SCHEMA)
    with pytest.raises(GltfError, match="both or neither"):
        read_gpu(doc, {**block, "gpu": lone})
    no_between = {k: v for k, v in gpu.items() if not k.startswith("between_")}
    assert errors({**block, "gpu": no_between}, SCHEMA)
    with pytest.raises(GltfError, match="length_factor needs between_factor"):
        read_gpu(doc, {**block, "gpu": no_between})
    no_acc = {**gpu, "accessors": {k: v for k, v in gpu["accessors"].items() if k != "lengths"}}
    with pytest.raises(GltfError, match="and a lengths accessor"):
        read_gpu(doc, {**block, "gpu": no_acc})
    old = {k: v for k, v in gpu.items() if not k.startswith("length_")}
    assert errors({**block, "gpu": old}, SCHEMA) == []
    assert read_gpu(doc, {**block, "gpu": old})[0].lengths is None

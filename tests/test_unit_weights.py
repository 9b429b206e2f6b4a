"""``output.weights: unit`` (psdbake.bake.encode.unit) and the metadata block's format 2.

- The map itself (hypothesis): unit weights in [0, 1], the same deformation at every frame
  and along LINEAR interpolation between frames, the rest pose at the default weights.
- Bakes: unit and signed bakes of the elbow (PSD, WPSD) play the same mesh at every clip
  sample, within the tolerance; every stored weight, default and live weight at the baked
  frames of a unit bake lies in [0, 1]; a signed bake has no constant target.
- Format 2 holds no null and no mixed-type array anywhere; format 1 (a bake psdbake 0.1
  wrote, tests/data/elbow.psd.format1.glb) is still read, evaluated, inspected and stripped.
- Names over indices: a block read after clips and nodes were reordered finds them by name.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_bake import ANGLES, ELBOW, write_case

from psdbake.bake.curves.readback import read_bake
from psdbake.bake.encode import lowrank
from psdbake.bake.encode.encoding import Encoding
from psdbake.bake.encode.unit import to_unit
from psdbake.bake.pipeline import bake_file
from psdbake.bake.write.channels import sample_existing
from psdbake.bake.write.document import find_weights_channel, read_channel, strip_bake
from psdbake.bake.write.headline import headline
from psdbake.bake.write.metadata import DriverEvaluator, signed_weights
from psdbake.gltf.document import load, save
from psdbake.rig.clips import read_clips, sample_clip
from psdbake.rig.evaluate import pose_mesh
from psdbake.rig.mesh import read_mesh
from psdbake.rig.skeleton import read_skeleton, read_skin

FORMAT1 = Path(__file__).resolve().parent / "data" / "elbow.psd.format1.glb"


def _encoding(rng: np.random.Generator, m: int, f: int, scale: float) -> Encoding:
    targets = rng.normal(size=(m, 20, 3))
    weights = scale * rng.normal(size=(f, m))
    flat = targets.reshape(m, -1)

    def error_of(w: np.ndarray) -> lowrank.Errors:
        diff = (w - weights[: len(w)]) @ flat
        per = np.linalg.norm(diff.reshape(len(w), -1, 3), axis=2)
        return lowrank.Errors(per.max(axis=1), np.zeros(0), (per**2).sum(axis=1))

    return Encoding(
        support=np.arange(20),
        targets=targets,
        frame_weights=weights,
        example_weights=weights[-3:],
        mixing=rng.normal(size=(4, m)),
        exact_error=0.0,
        error_of=error_of,
    )


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), m=st.integers(1, 6), scale=st.floats(0.01, 3.0))
def test_the_unit_map_is_the_same_deformation(seed: int, m: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    enc = _encoding(rng, m, 12, scale)
    unit, umap = to_unit(enc)
    u = unit.frame_weights
    assert u.min() >= 0 and u.max() <= 1
    assert unit.targets.shape[0] == m + umap.constant
    assert umap.constant == bool((enc.frame_weights < 0).any())
    shape = np.einsum("fm,msa->fsa", enc.frame_weights, enc.targets)
    np.testing.assert_allclose(np.einsum("fm,msa->fsa", u, unit.targets), shape, atol=1e-11)
    mid = 0.3 * u[:-1] + 0.7 * u[1:]  # LINEAR between keys: affine maps commute with it
    want = 0.3 * shape[:-1] + 0.7 * shape[1:]
    np.testing.assert_allclose(np.einsum("fm,msa->fsa", mid, unit.targets), want, atol=1e-11)
    rest = np.einsum("m,msa->sa", unit.defaults, unit.targets)  # signed weight 0: no change
    np.testing.assert_allclose(rest, 0.0, atol=1e-11)
    assert unit.error_of(u).frame_max.max() <= 1e-11 * np.abs(shape).max()


def _keys(out: Path) -> dict[int, np.ndarray]:
    doc = load(out)
    node = read_mesh(doc, 0).nodes[0]
    return {
        clip.index: read_channel(doc, clip.index, c).times.astype(np.float64)
        for clip in read_clips(doc)
        if (c := find_weights_channel(doc, clip.index, node)) is not None
    }


def _posed_samples(out: Path, times: dict[int, np.ndarray]) -> np.ndarray:
    """The baked mesh posed (morph then skin, the weights channel sampled per glTF) at
    ``times`` (seconds) of each clip."""
    doc = load(out)
    mesh, skeleton = read_mesh(doc, 0), read_skeleton(doc)
    skin = read_skin(doc, mesh.skin)
    frames = []
    for clip in read_clips(doc):
        channel = read_channel(
            doc, clip.index, find_weights_channel(doc, clip.index, mesh.nodes[0])
        )
        weights = sample_existing(channel, times[clip.index])
        pose = sample_clip(skeleton, clip, times[clip.index])
        for k in range(len(times[clip.index])):
            one = pose.frame(k).with_weights(mesh.nodes[0], weights[k])
            frames.append(pose_mesh(mesh, skeleton, skin, one))
    return np.stack(frames)


@pytest.fixture(scope="module", params=["psd", "wpsd"])
def pair(request, tmp_path_factory) -> dict:
    """The elbow baked unit and signed (same spec otherwise)."""
    tmp = tmp_path_factory.mktemp(f"unit_{request.param}")
    out = {}
    for weights in ("unit", "signed"):
        folder = tmp / weights
        folder.mkdir()
        src, spec = write_case(
            folder, ELBOW, "lowerarm", request.param, extra=f"output: {{weights: {weights}}}\n"
        )
        glb = folder / "out.glb"
        out[weights] = (glb, bake_file(src, spec, glb))
    return out


def test_unit_and_signed_bakes_play_the_same_mesh(pair: dict) -> None:
    (unit, ru), (signed, rs) = pair["unit"], pair["signed"]
    assert ru.targets_added == rs.targets_added + ru.constant_target
    assert ru.max_bake_error <= ru.tolerance and rs.max_bake_error <= rs.tolerance
    assert all(e.residual <= ru.tolerance for e in ru.examples)
    ku, ks = _keys(unit), _keys(signed)  # the reductions keep different keys: use both
    times = {c: np.union1d(ku[c], ks[c]) for c in ku}
    a, b = _posed_samples(unit, times), _posed_samples(signed, times)
    gap = float(np.linalg.norm(a - b, axis=2).max())
    # the same keys survive the reduction (its error is the same in u and in w), so the
    # two differ by float32 rounding only: measured 6.4e-9 (PSD) and 3.4e-10 (WPSD)
    assert gap <= 1e-3 * ru.tolerance, gap
    print(f"unit vs signed: {gap:.3g} (tolerance {ru.tolerance:.3g})")


def test_a_unit_bake_stores_only_weights_in_0_1(pair: dict) -> None:
    out, report = pair["unit"]
    doc = load(out)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    assert block["weights"] == "unit" and block["version"] == 2
    assert all(0 <= w <= 1 for w in doc.json["meshes"][0]["weights"])
    view = read_bake(doc)
    for c in view.curves:
        assert c.values.min() >= 0 and c.values.max() <= 1, c.target
    assert all(0 <= lo and hi <= 1 for lo, hi in (c.weight_range for c in report.clips))
    signed = read_bake(load(pair["signed"][0]))
    assert min(c.values.min() for c in signed.curves) < 0  # the case needs the map at all
    assert block["targets"]["constant"] == view.target_names[-1]
    assert signed_weights(block, np.ones((1, len(view.target_names)))).shape[1] == len(ANGLES) or (
        block["method"] == "wpsd"
    )


def _nulls_or_mixed(value, where: str = "") -> list[str]:
    if value is None:
        return [where]
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _nulls_or_mixed(v, f"{where}.{k}")]
    if isinstance(value, list):
        kinds = {
            "number"
            if isinstance(v, (int, float)) and not isinstance(v, bool)
            else type(v).__name__
            for v in value
        }
        bad = [f"{where} mixes {sorted(kinds)}"] if len(kinds) > 1 else []
        return bad + [p for i, v in enumerate(value) for p in _nulls_or_mixed(v, f"{where}[{i}]")]
    return []


def test_format2_holds_no_null_and_no_mixed_array(pair: dict) -> None:
    for weights in ("unit", "signed"):
        block = load(pair[weights][0]).json["meshes"][0]["extras"]["psdbake"]
        assert _nulls_or_mixed(block) == []


def test_format1_is_still_read_evaluated_and_stripped(tmp_path: Path) -> None:
    doc = load(FORMAT1)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    assert block["version"] == 1 and headline(block)["weights"] == "signed"
    view = read_bake(doc)
    assert view.rest_index == 0 and len(view.target_names) == 5
    evaluator = DriverEvaluator.from_block(block["drivers"])
    skeleton = read_skeleton(doc)
    clip = read_clips(doc)[0]
    curves = view.curves_of(clip.name)
    times = curves[0].times.astype(np.float64)
    pose = sample_clip(skeleton, clip, times)
    node = skeleton.names.index("lowerarm")
    live = evaluator.weights_from_locals(rotations={"lowerarm": pose.rotation[:, node]})
    np.testing.assert_allclose(np.stack([c.values for c in curves], 1), live, atol=1e-6)
    assert strip_bake(doc, 0) == 5
    assert "psdbake" not in doc.json["meshes"][0].get("extras", {})


def test_names_find_reordered_clips_and_nodes(pair: dict, tmp_path: Path) -> None:
    """Clips reversed and the mesh node moved last (as Blender's export reorders them):
    the curves are found by name, and a stale name is an error naming it."""
    out, _ = pair["unit"]
    doc = load(out)
    before = {(c.clip, c.target): c.values.copy() for c in read_bake(doc).curves}
    j = doc.json
    mesh_node = read_mesh(doc, 0).nodes[0]
    order = [n for n in range(len(j["nodes"])) if n != mesh_node] + [mesh_node]
    new_index = {old: new for new, old in enumerate(order)}
    j["nodes"] = [j["nodes"][n] for n in order]
    for node in j["nodes"]:
        if "children" in node:
            node["children"] = [new_index[c] for c in node["children"]]
    for scene in j.get("scenes", []):
        scene["nodes"] = [new_index[n] for n in scene["nodes"]]
    for skin in j.get("skins", []):
        skin["joints"] = [new_index[n] for n in skin["joints"]]
        if "skeleton" in skin:
            skin["skeleton"] = new_index[skin["skeleton"]]
    for anim in j.get("animations", []):
        for ch in anim["channels"]:
            ch["target"]["node"] = new_index[ch["target"]["node"]]
    j["animations"].reverse()
    moved = tmp_path / "reordered.glb"
    save(doc, moved)
    after = {(c.clip, c.target): c.values for c in read_bake(load(moved)).curves}
    assert after.keys() == before.keys()
    for key, values in before.items():
        np.testing.assert_array_equal(after[key], values)
    j["animations"][0]["name"] = "renamed"
    save(doc, moved)
    from psdbake.errors import InputError

    with pytest.raises(InputError, match="animation 'Flex'"):
        read_bake(load(moved))
    shutil.rmtree(tmp_path, ignore_errors=True)

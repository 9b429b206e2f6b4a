"""``psdbake diff``: equal by meaning through layout changes, and every kind of real change
found with its path, size and location. Subject: the elbow fixture baked with its PSD spec
(sparse morph targets, a rotation channel, a weights channel, driver metadata)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from psdbake.app.cli import app
from psdbake.app.diff import DEFAULT_TOLERANCE, DIFF_VERSION, diff_documents, diff_files
from psdbake.bake.pipeline import bake_file
from psdbake.errors import GltfError, InputError
from psdbake.gltf.accessors import read_accessor
from psdbake.gltf.document import Document, load, save
from psdbake.gltf.encoding import add_accessor
from psdbake.gltf.references import accessor_refs
from psdbake.rig.clips import read_clips, sample_channel

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow"
runner = CliRunner()


@pytest.fixture(scope="module")
def baked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("diff") / "baked.glb"
    bake_file(ELBOW / "elbow.glb", ELBOW / "elbow.psd.yaml", out)
    return out


def _doc(path: Path) -> Document:
    return load(path)


def _replace(doc: Document, pointer_suffix: str, data: np.ndarray) -> None:
    """Point the accessor reference ending in ``pointer_suffix`` at new dense data."""
    for container, key, pointer in list(accessor_refs(doc.json)):
        if pointer.endswith(pointer_suffix):
            container[key] = add_accessor(doc, data, sparse="never")
            return
    raise AssertionError(pointer_suffix)


def _sampler(doc: Document, path: str) -> dict:
    anim = doc.json["animations"][0]
    channel = next(c for c in anim["channels"] if c["target"]["path"] == path)
    return anim["samplers"][channel["sampler"]]


def test_identical_files_are_equal(baked: Path) -> None:
    result = diff_files(baked, baked)
    assert result.equal and result.differences == []
    c = result.compared
    assert c["arrays"] >= 10 and c["array_values"] > 10_000 and c["channels"] == 2
    assert c["json_values"] > 50
    assert result.summary_lines()[-1].startswith(f"equal within {DEFAULT_TOLERANCE:g}")


def test_layout_changes_are_equal(baked: Path, tmp_path: Path) -> None:
    """Accessors reversed, sparse targets made dense, a .gltf + .bin elsewhere: equal at
    tolerance 0 (decoded values are bit-identical)."""
    doc = _doc(baked)
    sparse_refs = [
        p for c, k, p in accessor_refs(doc.json) if "sparse" in doc.json["accessors"][c[k]]
    ]
    assert sparse_refs, "the bake wrote no sparse accessor: the test would prove nothing"
    for container, key, _ in list(accessor_refs(doc.json)):
        acc = doc.json["accessors"][container[key]]
        if "sparse" in acc:
            container[key] = add_accessor(doc, read_accessor(doc, container[key]))
    n = len(doc.json["accessors"])
    doc.json["accessors"] = doc.json["accessors"][::-1]
    for container, key, _ in list(accessor_refs(doc.json)):
        container[key] = n - 1 - container[key]
    (tmp_path / "sub").mkdir()
    out = tmp_path / "sub" / "relaid.gltf"
    save(doc, out)
    again = load(out)
    assert not any(
        "sparse" in again.json["accessors"][c[k]] for c, k, _ in accessor_refs(again.json)
    )
    result = diff_files(baked, out, tol=0.0)
    assert result.equal, result.summary_lines()


def test_position_change_is_found_with_size_and_location(baked: Path, tmp_path: Path) -> None:
    doc = _doc(baked)
    pointer = "/meshes/0/primitives/0/targets/1/POSITION"
    target = next(c[k] for c, k, p in accessor_refs(doc.json) if p == pointer)
    data = read_accessor(doc, target)
    data[17, 1] += 1e-3
    _replace(doc, pointer, data)
    out = tmp_path / "moved.glb"
    save(doc, out)
    result = diff_files(baked, out)
    assert not result.equal and len(result.differences) == 1
    d = result.differences[0]
    assert d.path == pointer and d.kind == "value"
    assert d.max_abs == pytest.approx(1e-3, abs=1e-6)  # float32 storage of the moved value
    assert d.where == "element 17, component 1" and (d.count, d.total) == (1, data.size)
    assert diff_files(baked, out, tol=2e-3).equal
    text = "\n".join(result.summary_lines())
    assert pointer in text and "max abs diff 0.001" in text and "1 differences" in text


def test_same_curve_with_other_keys_and_sign_is_equal(baked: Path, tmp_path: Path) -> None:
    """The rotation channel resampled with a key at every midpoint (slerp midpoints lie on
    the curve) and every quaternion negated: equal within 1e-6."""
    doc = _doc(baked)
    channel = next(c for c in read_clips(doc)[0].channels if c.path == "rotation")
    keys = channel.input
    dense = np.union1d(keys, 0.5 * (keys[:-1] + keys[1:]))
    values = -sample_channel(channel, dense)
    sampler = _sampler(doc, "rotation")
    sampler["input"] = add_accessor(doc, dense, min_max=True)
    sampler["output"] = add_accessor(doc, values)
    out = tmp_path / "resampled.glb"
    save(doc, out)
    assert len(read_clips(load(out))[0].channels[0].input) == 2 * keys.size - 1
    result = diff_files(baked, out, tol=1e-6)
    assert result.equal, result.summary_lines()


def test_interpolation_change_is_found_between_keys(baked: Path, tmp_path: Path) -> None:
    doc = _doc(baked)
    _sampler(doc, "rotation")["interpolation"] = "STEP"
    out = tmp_path / "step.glb"
    save(doc, out)
    result = diff_files(baked, out)
    assert [d.path for d in result.differences] == ["/animations/0/channels/node 2 rotation"]
    d = result.differences[0]
    assert d.kind == "value" and d.max_abs > 1e-2 and d.where.startswith("t=")


def test_weights_curve_change_and_missing_channel(baked: Path, tmp_path: Path) -> None:
    doc = _doc(baked)
    sampler = _sampler(doc, "weights")
    values = read_accessor(doc, sampler["output"]).copy()
    values[3] += 0.25
    sampler["output"] = add_accessor(doc, values)
    out = tmp_path / "weights.glb"
    save(doc, out)
    d = diff_files(baked, out).differences
    assert [x.path for x in d] == ["/animations/0/channels/node 0 weights"]
    assert d[0].max_abs == pytest.approx(0.25, abs=1e-6)
    source = diff_files(ELBOW / "elbow.glb", baked)  # the input has no weights channel
    paths = {x.path: x.kind for x in source.differences}
    assert paths["/animations/0/channels/node 0 weights"] == "missing"
    assert paths["/meshes/0/primitives/0/targets"] == "missing"


def test_json_members_compared_structurally(baked: Path, tmp_path: Path) -> None:
    a, b = _doc(baked), _doc(baked)
    a.json["materials"] = [
        {
            "name": "skin",
            "pbrMetallicRoughness": {
                "baseColorFactor": [1.0, 0.5, 0.5, 1.0],
                "roughnessFactor": 0.75,
            },
        }
    ]
    b.json["materials"] = [
        {
            "pbrMetallicRoughness": {  # other key order, same meaning
                "roughnessFactor": 0.75,
                "baseColorFactor": [1, 0.5, 0.5, 1],
            },
            "name": "skin",
        }
    ]
    assert diff_documents(a, b).equal
    b.json["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"][2] = 0.51
    b.json["nodes"][2]["name"] = "forearm"
    b.json["nodes"][2]["extras"] = {"note": 1}
    del a.json["scene"]
    found = {d.path: d for d in diff_documents(a, b).differences}
    assert set(found) == {
        "/materials/0/pbrMetallicRoughness/baseColorFactor",
        "/nodes/2/name",
        "/nodes/2/extras",
        "/scene",
    }
    color = found["/materials/0/pbrMetallicRoughness/baseColorFactor"]
    assert color.max_abs == pytest.approx(0.01) and color.where == "element 2"
    assert found["/nodes/2/name"].kind == "text" and "forearm" in found["/nodes/2/name"].message
    assert found["/nodes/2/extras"].kind == found["/scene"].kind == "missing"
    assert "only in B" in found["/nodes/2/extras"].message
    ignored = diff_documents(a, b, ignore=["/nodes/*", "/scene", "/materials/*"])
    assert ignored.equal


def test_metadata_numbers_within_tolerance(baked: Path) -> None:
    a, b = _doc(baked), _doc(baked)
    weights = b.json["meshes"][0]["extras"]["psdbake"]["drivers"]["target_weights"]
    weights[1][1] += 5e-7
    assert diff_documents(a, b).equal  # under the default 1e-6
    weights[1][1] += 1e-6
    (d,) = diff_documents(a, b).differences
    assert d.path == "/meshes/0/extras/psdbake/drivers/target_weights"
    assert d.max_abs == pytest.approx(1.5e-6) and d.where == "element 1, component 1"


def test_images_compared_by_content(baked: Path, tmp_path: Path) -> None:
    """A URI rewritten for another output folder names the same bytes: equal; other bytes
    under the same name: different."""
    (tmp_path / "tex").mkdir()
    png = tmp_path / "tex" / "skin.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(32)))
    doc = _doc(baked)
    doc.json["images"] = [{"uri": "tex/skin.png", "mimeType": "image/png"}]
    doc.path = None
    near = tmp_path / "near.glb"
    save(doc, near)
    (tmp_path / "deep" / "er").mkdir(parents=True)
    far = tmp_path / "deep" / "er" / "far.glb"
    save(load(near), far)  # the URI is rebased to ../../tex/skin.png
    assert load(far).json["images"][0]["uri"] != "tex/skin.png"
    result = diff_files(near, far)
    assert result.equal and result.compared["images"] == 1
    shutil.copytree(tmp_path / "tex", tmp_path / "deep" / "tex")
    (tmp_path / "deep" / "tex" / "skin.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(32))
    other = tmp_path / "deep" / "other.glb"
    save(load(near), other)
    doc_other = load(other)
    doc_other.json["images"][0]["uri"] = "tex/skin.png"  # same URI text, other bytes
    assert [d.path for d in diff_documents(load(near), doc_other).differences] == ["/images/0/data"]


def test_bad_tolerance_and_bad_input() -> None:
    with pytest.raises(InputError):
        diff_documents(
            Document(json={"asset": {"version": "2.0"}}),
            Document(json={"asset": {"version": "2.0"}}),
            tol=-1,
        )
    with pytest.raises(GltfError):
        diff_files(ELBOW / "nope.glb", ELBOW / "elbow.glb")


def test_cli_exit_codes_and_json(baked: Path, tmp_path: Path) -> None:
    same = runner.invoke(app, ["diff", str(baked), str(baked)])
    assert same.exit_code == 0 and "equal within 1e-06" in same.stdout
    other = runner.invoke(app, ["diff", str(ELBOW / "elbow.glb"), str(baked), "--json"])
    assert other.exit_code == 1
    data = json.loads(other.stdout)
    assert data["psdbake_diff"] == DIFF_VERSION and data["equal"] is False
    assert data["tolerance"] == DEFAULT_TOLERANCE
    assert {"path", "kind", "message", "max_abs", "where", "count", "total"} <= set(
        data["differences"][0]
    )
    text = runner.invoke(app, ["diff", str(ELBOW / "elbow.glb"), str(baked)])
    assert text.exit_code == 1 and "/meshes/0/primitives/0/targets: only in B" in text.stdout
    ignored = runner.invoke(
        app,
        [
            "diff",
            str(ELBOW / "elbow.glb"),
            str(baked),
            "--ignore",
            "/meshes/*",
            "--ignore",
            "/animations/*",
        ],
    )
    assert ignored.exit_code == 0, ignored.stdout
    missing = runner.invoke(app, ["diff", str(baked), str(tmp_path / "nope.glb")])
    assert missing.exit_code == 2 and missing.stderr.startswith("psdbake: ")
    bad_tol = runner.invoke(app, ["diff", str(baked), str(baked), "--tol", "-1"])
    assert bad_tol.exit_code == 2

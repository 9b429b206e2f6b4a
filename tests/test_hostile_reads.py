"""Issue 29, reading: the probe cases on what psdbake reads, through the installed command,
each under a 4 GiB address-space cap and a 10 s timeout (:mod:`tests.hostile`).

Every case is exit 2 with one line naming the file and the problem (or a clean success for
a legitimate input), no internal error, under 500 MB: buffer URIs outside the asset's
folder (plain, percent-encoded absolute, percent-encoded ``..``), FIFOs and devices, tiny
files declaring huge data, non-finite numbers, deep YAML.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from tests.hostile import Asset, assert_ok, assert_refused, elbow_asset, npy_header_only, run

pytestmark = pytest.mark.slow


@pytest.fixture
def asset(tmp_path: Path) -> Asset:
    return elbow_asset(tmp_path / "asset")


def _outside(asset: Asset) -> Path:
    """The elbow's .bin moved to a sibling folder of the asset's."""
    outside = asset.folder.parent / "outside"
    outside.mkdir()
    asset.bin.rename(outside / "elbow.bin")
    return outside / "elbow.bin"


# --------------------------------------------------------------------- 1. buffer URIs
@pytest.mark.parametrize(
    "uri",
    ["../outside/elbow.bin", "..%2Foutside%2Felbow.bin", "ABSOLUTE"],
    ids=["dotdot", "pct-dotdot", "pct-absolute"],
)
def test_buffer_uri_outside_the_folder_is_refused(asset: Asset, tmp_path: Path, uri: str) -> None:
    moved = _outside(asset)
    if uri == "ABSOLUTE":
        uri = str(moved).replace("/", "%2F")
    asset.json["buffers"][0]["uri"] = uri
    asset.write()
    dep = tmp_path / "out.d"
    probe = asset.bake(tmp_path / "out.glb", "--depfile", str(dep))
    line = assert_refused(probe, "buffer 0", file=str(asset.gltf))
    assert "outside the asset's folder" in line or "absolute path" in line
    assert not dep.exists() and not (tmp_path / "out.glb").exists()


def test_allow_outside_and_read_root_let_it_read(asset: Asset, tmp_path: Path) -> None:
    moved = _outside(asset)
    asset.json["buffers"][0]["uri"] = "../outside/elbow.bin"
    asset.write()
    assert_ok(run("inspect", asset.gltf, "--allow-outside"))
    assert_ok(run("--read-root", moved.parent, "inspect", asset.gltf))
    assert run("inspect", asset.gltf).code == 2


def test_symlinked_buffer_to_a_device_is_refused(asset: Asset, tmp_path: Path) -> None:
    asset.bin.unlink()
    asset.bin.symlink_to("/dev/zero")
    assert_refused(run("inspect", asset.gltf), "buffer 0", "outside the asset's folder")
    # allowed to leave the folder, it is still not a regular file
    for device in ("/dev/zero", "/dev/urandom"):
        asset.bin.unlink()
        asset.bin.symlink_to(device)
        line = assert_refused(run("--allow-outside", "inspect", asset.gltf), "buffer 0")
        assert "character device, not a regular file" in line


def test_fifo_buffer_and_fifo_sculpt_are_refused(asset: Asset, tmp_path: Path) -> None:
    asset.bin.unlink()
    os.mkfifo(asset.bin)
    assert_refused(asset.bake(tmp_path / "o.glb"), "buffer 0", "a FIFO, not a regular file")
    fresh = elbow_asset(tmp_path / "fresh")
    sculpt = fresh.folder / "sculpts" / "flex_45.npy"
    sculpt.unlink()
    os.mkfifo(sculpt)
    assert_refused(fresh.bake(tmp_path / "p.glb"), "flex_45.npy", "FIFO")


def test_bin_longer_than_byte_length_reads_only_byte_length(asset: Asset, tmp_path: Path) -> None:
    with open(asset.bin, "ab") as fh:
        fh.truncate(asset.bin.stat().st_size + 2**34)  # 16 GiB of sparse tail: never read
    probe = run("inspect", asset.gltf)
    assert_ok(probe)
    assert probe.rss_mb < 500


# ----------------------------------------------------------- 3. allocation bombs (< 56 KB)
@pytest.mark.parametrize("count", [2**31, 10**12], ids=["2^31", "1e12"])
def test_position_without_buffer_view_and_a_huge_count(asset: Asset, count: int) -> None:
    acc = asset.json["accessors"][asset.mesh_attribute("POSITION")]
    del acc["bufferView"]
    acc["count"] = count
    asset.write()
    assert_refused(run("inspect", asset.gltf), "accessor 0", "decode budget")


def test_sparse_target_with_a_huge_count(asset: Asset) -> None:
    asset.json["accessors"].append(
        {
            "componentType": 5126,
            "type": "VEC3",
            "count": 2**31,
            "sparse": {
                "count": 2**31,
                "indices": {"bufferView": 6, "componentType": 5125},
                "values": {"bufferView": 6},
            },
        }
    )
    asset.json["meshes"][0]["primitives"][0]["targets"] = [{"POSITION": 8}]
    asset.write()
    assert_refused(run("inspect", asset.gltf), "accessor 8")


def test_sparse_count_past_its_views(asset: Asset) -> None:
    asset.json["accessors"].append(
        {
            "componentType": 5126,
            "type": "VEC3",
            "count": 960,
            "sparse": {
                "count": 900,
                "indices": {"bufferView": 6, "componentType": 5125},
                "values": {"bufferView": 6},
            },
        }
    )
    asset.json["meshes"][0]["primitives"][0]["targets"] = [{"POSITION": 8}]
    asset.write()
    assert_refused(run("inspect", asset.gltf), "accessor 8 sparse indices", "bufferView 6")


def test_unused_meshopt_fallback_of_a_terabyte_costs_nothing(asset: Asset) -> None:
    asset.json["buffers"].append(
        {"byteLength": 2**40, "extensions": {"EXT_meshopt_compression": {"fallback": True}}}
    )
    asset.json["extensionsUsed"] = ["EXT_meshopt_compression"]
    asset.write()
    probe = run("inspect", asset.gltf)
    assert_ok(probe)
    assert probe.rss_mb < 500


def test_meshopt_count_past_its_stream(asset: Asset) -> None:
    asset.json["buffers"].append(
        {"byteLength": 2**31 * 12, "extensions": {"EXT_meshopt_compression": {"fallback": True}}}
    )
    asset.json["bufferViews"].append(
        {
            "buffer": 1,
            "byteLength": 2**31 * 12,
            "byteStride": 12,
            "extensions": {
                "EXT_meshopt_compression": {
                    "buffer": 0,
                    "byteLength": 144,
                    "byteStride": 12,
                    "count": 2**31,
                    "mode": "ATTRIBUTES",
                }
            },
        }
    )
    asset.json["extensionsUsed"] = ["EXT_meshopt_compression"]
    asset.write()
    assert_refused(run("inspect", asset.gltf), "bufferView 8", "cannot come from 144 bytes")


def test_npy_header_bigger_than_its_file(asset: Asset, tmp_path: Path) -> None:
    npy_header_only(asset.folder / "sculpts" / "flex_45.npy", (2**40, 3))
    assert_refused(asset.bake(tmp_path / "o.glb"), "flex_45.npy", "header says")


def test_sparse_npy_of_the_wrong_shape_is_refused_from_its_header(
    asset: Asset, tmp_path: Path
) -> None:
    path = asset.folder / "sculpts" / "flex_45.npy"
    npy_header_only(path, (200_000_000, 3))
    with open(path, "ab") as fh:
        fh.truncate(200_000_000 * 12 + 128)  # 2.4 GB, sparse: no disk used
    # a sculpt may have up to 8x the mesh's vertices (one made before the mesh was welded)
    assert_refused(asset.bake(tmp_path / "o.glb"), "flex_45.npy", "more than the 7680")


def test_obj_with_more_vertices_than_the_mesh_stops_reading(asset: Asset, tmp_path: Path) -> None:
    path = asset.folder / "sculpts" / "flex_45.obj"
    line = b"v 0.125 0.25 0.5\n"
    with open(path, "wb") as fh:
        for _ in range(80 * 2**20 // (len(line) * 4096)):  # 80 MB
            fh.write(line * 4096)
    asset.spec.write_text(asset.spec.read_text().replace("flex_45.npy", "flex_45.obj"))
    probe = asset.bake(tmp_path / "o.glb")
    assert_refused(probe, "flex_45.obj", "more 'v' lines than the 7680")  # 8 x 960
    assert probe.rss_mb < 200


# ---------------------------------------------------------------- 4. non-finite numbers
def _nan_cases(asset: Asset) -> dict[str, tuple[int, int, int]]:
    """case -> (accessor, element, component) of the float to poison."""
    skin = asset.json["skins"][0]["inverseBindMatrices"]
    sampler = asset.json["animations"][0]["samplers"][0]
    return {
        "POSITION": (asset.mesh_attribute("POSITION"), 17, 1),
        "WEIGHTS_0": (asset.mesh_attribute("WEIGHTS_0"), 5, 0),
        "inverseBindMatrices": (skin, 1, 12),
        "rotation key": (sampler["output"], 3, 2),
        "key time": (sampler["input"], 4, 0),
    }


@pytest.mark.parametrize("value", [math.nan, math.inf], ids=["nan", "inf"])
@pytest.mark.parametrize(
    "case", ["POSITION", "WEIGHTS_0", "inverseBindMatrices", "rotation key", "key time"]
)
def test_non_finite_input_is_refused_naming_accessor_and_element(
    asset: Asset, tmp_path: Path, case: str, value: float
) -> None:
    accessor, element, component = _nan_cases(asset)[case]
    asset.poke_float(accessor, element, component, value)
    line = assert_refused(asset.bake(tmp_path / "o.glb"), f"accessor {accessor}")
    assert f"first: element {element}" in line, line
    assert "tolerance" not in line  # (tolerance: auto once took the blame)


def test_zero_rotation_key_is_refused_naming_the_key(asset: Asset, tmp_path: Path) -> None:
    sampler = asset.json["animations"][0]["samplers"][0]
    for c in range(4):
        asset.poke_float(sampler["output"], 2, c, 0.0)
    assert_refused(asset.bake(tmp_path / "o.glb"), "rotation key 2 is a zero quaternion")


def test_infinite_node_translation_in_json(asset: Asset, tmp_path: Path) -> None:
    text = json.dumps(asset.json)
    node = asset.json["nodes"][2]
    node["translation"] = [0.0, 1e999, 0.0]  # JSON 1e999 parses as inf
    asset.gltf.write_text(json.dumps(asset.json).replace("Infinity", "1e999"))
    assert "1e999" in asset.gltf.read_text() and text
    line = assert_refused(asset.bake(tmp_path / "o.glb"), "node")
    assert "finite" in line


# -------------------------------------------------------------------------- 6. deep YAML
def test_deep_yaml_spec_and_manifest(asset: Asset, tmp_path: Path) -> None:
    deep = "[" * 20000 + "]" * 20000
    spec = tmp_path / "deep.psd.yaml"
    spec.write_text(f"psdbake: 1\nmesh: {deep}\n")
    assert_refused(run("check", asset.gltf, spec), "nested deeper than 64", file=str(spec))
    manifest = tmp_path / "deep.yaml"
    manifest.write_text(f"jobs: {deep}\n")
    assert_refused(run("bake", "--manifest", manifest), "nested deeper than 64")
    block = "".join("  " * i + "a:\n" for i in range(3000))
    spec.write_text("psdbake: 1\n" + block)
    assert_refused(run("check", asset.gltf, spec), "nested deeper than 64")


# ------------------------------------------------------------------ the budget option
def test_max_decoded_is_settable(asset: Asset) -> None:
    line = assert_refused(run("inspect", asset.gltf, "--max-decoded", "1k"), "decode budget")
    assert "--max-decoded 1024" in line
    assert_ok(run("--max-decoded", "64M", "inspect", asset.gltf))
    probe = run("inspect", asset.gltf, "--max-decoded", "lots")
    assert probe.code == 2 and "not a size" in probe.stderr


def test_a_huge_spec_is_not_read_whole(asset: Asset, tmp_path: Path) -> None:
    spec = tmp_path / "huge.psd.yaml"
    with open(spec, "wb") as fh:
        fh.write(b"psdbake: 1\n")
        fh.truncate(17 * 2**20)
    assert_refused(run("check", asset.gltf, spec), "over 16,777,216 bytes", file=str(spec))

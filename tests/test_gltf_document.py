"""Document load/save: GLB container errors, buffers, URIs, atomic and deterministic writes."""

from __future__ import annotations

import base64
import copy
import hashlib
import json
import struct
from pathlib import Path

import numpy as np
import pytest

from psdbake.errors import GltfError
from psdbake.gltf.accessors import read_accessor
from psdbake.gltf.container import build_glb, parse_glb
from psdbake.gltf.document import WRITERS, Document, load, save, to_glb_bytes
from psdbake.gltf.encoding import add_accessor


def minimal_json(**extra) -> dict:
    return {"asset": {"version": "2.0", "copyright": "© test", "extras": {"k": 1}}, **extra}


def write_glb(path: Path, gltf: dict, blob: bytes | None) -> Path:
    path.write_bytes(build_glb(json.dumps(gltf).encode(), blob))
    return path


def small_doc() -> Document:
    doc = Document(json=minimal_json(scene=0, scenes=[{"nodes": [0]}], nodes=[{"name": "Ärmel"}]))
    add_accessor(doc, np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]), min_max=True)
    return doc


# ---------------------------------------------------------------------------- GLB container


def test_build_glb_layout():
    data = build_glb(b'{"a":1}', b"\x01\x02\x03")
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    assert len(data) % 4 == 0
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_len == 8
    assert data[20:28] == b'{"a":1} '  # padded with a space
    bin_len, bin_type = struct.unpack_from("<II", data, 28)
    assert bin_type == 0x004E4942 and bin_len == 4
    assert data[36:40] == b"\x01\x02\x03\x00"  # padded with zero
    assert parse_glb(data) == (b'{"a":1} ', b"\x01\x02\x03\x00")


def test_unknown_chunk_is_ignored(tmp_path):
    good = build_glb(json.dumps(minimal_json()).encode(), None)
    extra = struct.pack("<II", 4, 0x12345678) + b"abcd"
    data = bytearray(good + extra)
    struct.pack_into("<I", data, 8, len(data))
    path = tmp_path / "extra.glb"
    path.write_bytes(bytes(data))
    assert load(path).json["asset"]["version"] == "2.0"


def glb_error(tmp_path: Path, name: str, data: bytes) -> str:
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(GltfError) as info:
        load(path)
    message = str(info.value)
    assert name in message  # every message names the file
    assert "\n" not in message
    return message


def test_truncated_glb(tmp_path):
    data = build_glb(json.dumps(minimal_json()).encode(), b"\0" * 64)
    msg = glb_error(tmp_path, "cut.glb", data[:100])
    assert f"truncated GLB: header says {len(data)} bytes, file has 100" in msg


def test_glb_shorter_than_header(tmp_path):
    assert "shorter than the 12-byte header" in glb_error(tmp_path, "tiny.glb", b"glTF\x02")


def test_glb_wrong_magic(tmp_path):
    data = b"glTX" + build_glb(b"{}", None)[4:]
    assert "magic is b'glTX'" in glb_error(tmp_path, "magic.glb", data)


def test_glb_wrong_version(tmp_path):
    data = bytearray(build_glb(b"{}", None))
    struct.pack_into("<I", data, 4, 1)
    assert "unsupported GLB version 1" in glb_error(tmp_path, "v1.glb", bytes(data))


def test_glb_chunk_past_end(tmp_path):
    data = bytearray(build_glb(json.dumps(minimal_json()).encode(), b"\0" * 8))
    struct.pack_into("<I", data, 12 + 8 + struct.unpack_from("<I", data, 12)[0], 4000)
    msg = glb_error(tmp_path, "chunk.glb", bytes(data))
    assert "chunk 1 (BIN) declares 4000 bytes" in msg


def test_glb_bad_json_chunk(tmp_path):
    msg = glb_error(tmp_path, "badjson.glb", build_glb(b'{"asset": {', None))
    assert "GLB JSON chunk is not valid JSON" in msg


def test_glb_first_chunk_not_json(tmp_path):
    data = bytearray(build_glb(b"{}", None))
    struct.pack_into("<I", data, 16, 0x004E4942)
    assert "chunk 0 is BIN, expected JSON" in glb_error(tmp_path, "order.glb", bytes(data))


def test_glb_bin_chunk_shorter_than_buffer(tmp_path):
    gltf = minimal_json(buffers=[{"byteLength": 100}])
    msg = glb_error(tmp_path, "short.glb", build_glb(json.dumps(gltf).encode(), b"\0" * 8))
    assert "byteLength is 100 but the GLB BIN chunk has only 8 bytes" in msg


# ---------------------------------------------------------------------------- .gltf errors


def gltf_error(tmp_path: Path, name: str, text: str | bytes) -> str:
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    with pytest.raises(GltfError) as info:
        load(path)
    assert name in str(info.value)
    return str(info.value)


def test_not_json(tmp_path):
    assert "not valid JSON" in gltf_error(tmp_path, "garbage.gltf", "hello {")
    assert "not UTF-8" in gltf_error(tmp_path, "latin.gltf", b'{"a": "\xe9"}')
    assert "not valid JSON" in gltf_error(tmp_path, "nan.gltf", '{"asset": NaN}')


def test_not_gltf(tmp_path):
    assert "no asset.version" in gltf_error(tmp_path, "other.gltf", '{"name": "x"}')
    assert "is a JSON list" in gltf_error(tmp_path, "list.gltf", "[1, 2]")
    msg = gltf_error(tmp_path, "old.gltf", '{"asset": {"version": "1.0"}}')
    assert "not a glTF 2.x file: asset.version is '1.0'" in msg


def test_missing_bin_names_the_missing_file(tmp_path):
    gltf = minimal_json(buffers=[{"uri": "my%20data.bin", "byteLength": 4}])
    msg = gltf_error(tmp_path, "scene.gltf", json.dumps(gltf))
    assert "missing file" in msg and "my data.bin" in msg  # URI-decoded


def test_short_bin_and_bad_data_uri(tmp_path):
    (tmp_path / "a.bin").write_bytes(b"\0" * 3)
    gltf = minimal_json(buffers=[{"uri": "a.bin", "byteLength": 4}])
    assert "has only 3 bytes" in gltf_error(tmp_path, "short.gltf", json.dumps(gltf))
    bad_uri = "data:application/octet-stream;base64,@@@"
    gltf = minimal_json(buffers=[{"uri": bad_uri, "byteLength": 4}])
    assert "invalid base64" in gltf_error(tmp_path, "b64.gltf", json.dumps(gltf))
    gltf = minimal_json(buffers=[{"byteLength": 4}])
    assert "buffer 0 has no uri" in gltf_error(tmp_path, "nouri.gltf", json.dumps(gltf))


def test_missing_file(tmp_path):
    with pytest.raises(GltfError, match="nothere.glb"):
        load(tmp_path / "nothere.glb")


# ---------------------------------------------------------------------------- loading


def test_load_gltf_with_external_data_and_images(tmp_path):
    blob1, blob2 = bytes(range(8)), bytes(range(8, 20))
    (tmp_path / "sub dir").mkdir()
    (tmp_path / "sub dir" / "b 1.bin").write_bytes(blob1 + b"extra")  # longer file: cut
    (tmp_path / "tex.png").write_bytes(b"png")
    gltf = minimal_json(
        buffers=[
            {"uri": "sub%20dir/b%201.bin", "byteLength": 8},
            {
                "uri": "data:application/gltf-buffer;base64," + base64.b64encode(blob2).decode(),
                "byteLength": 12,
            },
        ],
        images=[{"uri": "tex.png"}, {"uri": "missing.png"}, {"uri": "data:image/png;base64,AA=="}],
    )
    path = tmp_path / "m.gltf"
    path.write_text(json.dumps(gltf))
    doc = load(path)
    assert doc.buffers == [bytearray(blob1), bytearray(blob2)]
    assert doc.resources == [path, tmp_path / "sub dir" / "b 1.bin", tmp_path / "tex.png"]
    assert doc.path == path and not doc.repack


def test_glb_extension_is_sniffed(tmp_path):
    # a GLB named .gltf still loads (recognized by magic)
    path = write_glb(tmp_path / "misnamed.gltf", minimal_json(buffers=[{"byteLength": 3}]), b"abc")
    assert load(path).buffers == [bytearray(b"abc")]


# ---------------------------------------------------------------------------- saving


def test_save_unknown_extension(tmp_path):
    with pytest.raises(GltfError, match=r"x\.obj.*cannot write '\.obj': use \.glb, \.gltf"):
        save(small_doc(), tmp_path / "x.obj")
    assert set(WRITERS) == {".glb", ".gltf"}


def test_save_does_not_mutate_and_is_deterministic(tmp_path):
    doc = small_doc()
    doc.json["images"] = [{"uri": "data:image/png;base64,AA=="}]
    before = copy.deepcopy(doc.json)
    for name in ("a.glb", "b.glb", "a.gltf"):
        save(doc, tmp_path / name)
    assert doc.json == before
    assert (tmp_path / "a.glb").read_bytes() == (tmp_path / "b.glb").read_bytes()
    first = (tmp_path / "a.gltf").read_bytes()
    save(doc, tmp_path / "a.gltf")
    assert (tmp_path / "a.gltf").read_bytes() == first
    assert to_glb_bytes(doc) == (tmp_path / "a.glb").read_bytes()
    bin_name = "a." + hashlib.sha256(bytes(doc.buffers[0])).hexdigest()[:16] + ".bin"
    assert sorted(p.name for p in tmp_path.iterdir()) == [bin_name, "a.glb", "a.gltf", "b.glb"]


def test_json_is_compact_utf8_in_loaded_key_order(tmp_path):
    path = tmp_path / "k.gltf"
    text = '{"zeta": 1, "asset": {"version": "2.0", "generator": "hand"}, "alpha": "Ärmel"}'
    path.write_text(text, encoding="utf-8")
    save(load(path), tmp_path / "out.gltf")
    written = (tmp_path / "out.gltf").read_bytes()
    expected = '{"zeta":1,"asset":{"version":"2.0","generator":"hand"},"alpha":"Ärmel"}'
    assert written == expected.encode()
    assert not (tmp_path / "out.bin").exists()  # no buffers, no .bin


def test_gltf_output_writes_content_named_stem_bin(tmp_path):
    doc = small_doc()
    doc.json["buffers"][0]["name"] = "main"
    doc.json["buffers"][0]["extras"] = {"x": 1}
    save(doc, tmp_path / "my model.gltf")
    out = json.loads((tmp_path / "my model.gltf").read_text())
    digest = hashlib.sha256(bytes(doc.buffers[0])).hexdigest()[:16]
    assert out["buffers"] == [
        {
            "uri": f"my%20model.{digest}.bin",
            "byteLength": len(doc.buffers[0]),
            "name": "main",
            "extras": {"x": 1},
        }
    ]
    assert (tmp_path / f"my model.{digest}.bin").read_bytes() == bytes(doc.buffers[0])
    back = load(tmp_path / "my model.gltf")
    np.testing.assert_array_equal(read_accessor(back, 0), read_accessor(doc, 0))
    save(back, tmp_path / "again.glb")
    assert "uri" not in load(tmp_path / "again.glb").json["buffers"][0]


def test_buffers_are_merged_with_8_byte_alignment(tmp_path):
    views = [
        {"buffer": 0, "byteLength": 5},
        {"buffer": 1, "byteOffset": 4, "byteLength": 3},
        {"buffer": 2, "byteLength": 2},
    ]
    gltf = minimal_json(
        buffers=[{"byteLength": 5, "name": "first"}, {"byteLength": 7}, {"byteLength": 2}],
        bufferViews=views,
    )
    doc = Document(
        json=gltf, buffers=[bytearray(b"AAAAA"), bytearray(b"BBBBbbb"), bytearray(b"CC")]
    )
    save(doc, tmp_path / "m.glb")
    back = load(tmp_path / "m.glb")
    assert back.json["buffers"] == [{"byteLength": 18, "name": "first"}]
    assert bytes(back.buffers[0]) == b"AAAAA\0\0\0BBBBbbb\0CC"
    assert [v.get("byteOffset", 0) for v in back.json["bufferViews"]] == [0, 12, 16]
    assert all(v["buffer"] == 0 for v in back.json["bufferViews"])
    assert "byteOffset" not in back.json["bufferViews"][0]  # absent stays absent


def test_image_uris_are_rebased(tmp_path):
    src = tmp_path / "src"
    (src / "tex").mkdir(parents=True)
    (src / "tex" / "a b.png").write_bytes(b"png")
    gltf = minimal_json(
        images=[
            {"uri": "tex/a%20b.png"},
            {"uri": "data:image/png;base64,AA=="},
            {"uri": "https://example.com/x.png"},
        ]
    )
    (src / "m.gltf").write_text(json.dumps(gltf))
    doc = load(src / "m.gltf")

    save(doc, src / "same.gltf")  # same folder: the URI is kept verbatim
    assert json.loads((src / "same.gltf").read_text())["images"] == gltf["images"]

    out = tmp_path / "out" / "deep"
    out.mkdir(parents=True)
    save(doc, out / "m.glb")
    images = load(out / "m.glb").json["images"]
    assert images[0]["uri"] == "../../src/tex/a%20b.png"
    assert images[1:] == gltf["images"][1:]
    back = load(out / "m.glb")
    assert (src / "tex" / "a b.png").resolve() in [p.resolve() for p in back.resources]


def test_atomic_write_leaves_no_temp_files_and_replaces(tmp_path):
    target = tmp_path / "m.glb"
    target.write_bytes(b"old")
    save(small_doc(), target)
    assert load(target).json["nodes"][0]["name"] == "Ärmel"
    assert [p.name for p in tmp_path.iterdir()] == ["m.glb"]
    with pytest.raises(GltfError, match="does not exist"):
        save(small_doc(), tmp_path / "no" / "m.glb")


def test_numpy_scalars_in_json_are_written_as_numbers(tmp_path):
    doc = small_doc()
    doc.json["nodes"][0]["extras"] = {"w": np.float32(0.5), "n": np.int64(3)}
    save(doc, tmp_path / "m.gltf")
    assert json.loads((tmp_path / "m.gltf").read_text())["nodes"][0]["extras"] == {"w": 0.5, "n": 3}
    doc.json["nodes"][0]["extras"] = {"bad": float("nan")}
    with pytest.raises(GltfError, match="cannot write the document JSON"):
        save(doc, tmp_path / "m2.gltf")
    assert not (tmp_path / "m2.gltf").exists()


def test_glb_json_chunk_padded_with_nuls_still_loads(tmp_path):
    text = json.dumps(minimal_json()).encode()
    text += b"\0" * (-len(text) % 4 or 4)
    path = tmp_path / "nul.glb"
    path.write_bytes(build_glb(text, None))
    assert load(path).json["asset"]["copyright"] == "© test"


def test_repack_keeps_offsets_congruent_mod_8():
    from psdbake.gltf.packing import pack

    views = [
        {"buffer": 0, "byteOffset": 10, "byteLength": 2},
        {"buffer": 1, "byteOffset": 4, "byteLength": 4, "name": "v"},
    ]
    buffers = [bytes(range(16)), bytes(range(100, 108))]
    new_views, blob = pack(views, buffers, repack=True)
    offsets = [v["byteOffset"] for v in new_views]
    assert offsets == [2, 4]  # 10 % 8 and 4 % 8, packed as tightly as that allows
    assert blob == bytes([0, 0, 10, 11, 104, 105, 106, 107])
    assert new_views[1] == {"buffer": 0, "byteOffset": 4, "byteLength": 4, "name": "v"}
    assert views[1]["buffer"] == 1  # input untouched


@pytest.mark.parametrize(
    "bad", [{"byteLength": "4"}, {"byteOffset": -4}, {"buffer": 3}, {"byteLength": 400}]
)
def test_bad_buffer_view_fields_are_gltf_errors(tmp_path, bad):
    doc = small_doc()
    doc.path = tmp_path / "in.gltf"
    doc.json["bufferViews"][0].update(bad)
    with pytest.raises(GltfError, match="bufferView 0") as info:
        read_accessor(doc, 0)
    assert "in.gltf" in str(info.value)
    with pytest.raises(GltfError, match="bufferView 0"):
        save(doc, tmp_path / "out.glb")

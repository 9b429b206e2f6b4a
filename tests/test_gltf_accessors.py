"""Accessor decode/encode on small hand-built documents (bytes written with numpy/struct)."""

from __future__ import annotations

import copy
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from psdbake.errors import GltfError
from psdbake.gltf.accessors import (
    COMPONENT_DTYPES,
    buffer_view_bytes,
    element_layout,
    read_accessor,
    remove_accessors,
)
from psdbake.gltf.document import Document, load, save
from psdbake.gltf.encoding import add_accessor

BYTE, UBYTE, SHORT, USHORT, UINT, FLOAT = 5120, 5121, 5122, 5123, 5125, 5126


def make_doc(blob: bytes, views: list[dict], accessors: list[dict]) -> Document:
    gltf = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": len(blob)}],
        "bufferViews": views,
        "accessors": accessors,
    }
    return Document(json=gltf, buffers=[bytearray(blob)])


def empty_doc() -> Document:
    return Document(json={"asset": {"version": "2.0"}})


# ---------------------------------------------------------------------------------- decoding

INT_VALUES = {
    BYTE: [-128, -1, 0, 1, 127, 5],
    UBYTE: [0, 1, 128, 255, 7, 9],
    SHORT: [-32768, -1, 0, 32767, 300, -300],
    USHORT: [0, 1, 65535, 40000, 2, 3],
    UINT: [0, 1, 4294967295, 70000, 2, 3],
    FLOAT: [-1.5, 0.0, 0.25, 3.0e38, -7.0, 1.0e-3],
}


@pytest.mark.parametrize("ctype", sorted(INT_VALUES))
def test_every_component_type_decodes_exactly(ctype):
    values = np.array(INT_VALUES[ctype], dtype=COMPONENT_DTYPES[ctype])
    doc = make_doc(
        values.tobytes(),
        [{"buffer": 0, "byteLength": values.nbytes}],
        [{"bufferView": 0, "componentType": ctype, "count": 3, "type": "VEC2"}],
    )
    out = read_accessor(doc, 0)
    assert out.shape == (3, 2)
    if ctype == FLOAT:
        assert out.dtype == np.float64
        np.testing.assert_array_equal(out, values.astype(np.float64).reshape(3, 2))
    else:
        assert out.dtype == np.int64
        np.testing.assert_array_equal(out, np.array(INT_VALUES[ctype]).reshape(3, 2))


@pytest.mark.parametrize(
    ("ctype", "raw", "expected"),
    [
        (BYTE, [-128, -127, 0, 64, 127], [-1.0, -1.0, 0.0, 64 / 127, 1.0]),
        (UBYTE, [0, 51, 128, 255], [0.0, 0.2, 128 / 255, 1.0]),
        (SHORT, [-32768, -32767, 0, 1000, 32767], [-1.0, -1.0, 0.0, 1000 / 32767, 1.0]),
        (USHORT, [0, 13107, 65535], [0.0, 0.2, 1.0]),
    ],
)
def test_normalized_formulas(ctype, raw, expected):
    values = np.array(raw, dtype=COMPONENT_DTYPES[ctype])
    doc = make_doc(
        values.tobytes() + b"\0" * (-values.nbytes % 4),
        [{"buffer": 0, "byteLength": values.nbytes}],
        [
            {
                "bufferView": 0,
                "componentType": ctype,
                "normalized": True,
                "count": len(raw),
                "type": "SCALAR",
            }
        ],
    )
    out = read_accessor(doc, 0)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, np.array(expected))


def test_normalized_uint_is_rejected():
    doc = make_doc(
        b"\0" * 4,
        [{"buffer": 0, "byteLength": 4}],
        [
            {
                "bufferView": 0,
                "componentType": UINT,
                "normalized": True,
                "count": 1,
                "type": "SCALAR",
            }
        ],
    )
    with pytest.raises(GltfError, match="normalized"):
        read_accessor(doc, 0)


def test_interleaved_byte_stride():
    # position VEC3 float (12 bytes) + uv VEC2 ushort normalized (4 bytes) + 4 bytes padding
    vertex = np.dtype([("p", "<f4", 3), ("uv", "<u2", 2), ("pad", "u1", 4)])
    data = np.zeros(4, vertex)
    data["p"] = np.arange(12, dtype=np.float32).reshape(4, 3) * 0.5
    data["uv"] = [[0, 65535], [1, 2], [3, 4], [65535, 0]]
    doc = make_doc(
        data.tobytes(),
        [{"buffer": 0, "byteLength": data.nbytes, "byteStride": 20, "target": 34962}],
        [
            {"bufferView": 0, "componentType": FLOAT, "count": 4, "type": "VEC3"},
            {
                "bufferView": 0,
                "byteOffset": 12,
                "componentType": USHORT,
                "normalized": True,
                "count": 4,
                "type": "VEC2",
            },
        ],
    )
    np.testing.assert_array_equal(read_accessor(doc, 0), data["p"].astype(np.float64))
    np.testing.assert_array_equal(read_accessor(doc, 1), data["uv"] / 65535.0)


def test_strided_read_with_offsets():
    # 8 bytes of junk, then 3 VEC3 floats every 16 bytes, viewed from byte 8 of the buffer
    floats = np.arange(100, dtype=np.float32)
    blob = floats.tobytes()
    doc = make_doc(
        blob,
        [{"buffer": 0, "byteOffset": 8, "byteLength": 60, "byteStride": 16}],
        [{"bufferView": 0, "byteOffset": 4, "componentType": FLOAT, "count": 3, "type": "VEC3"}],
    )
    # element k starts at byte 8 + 4 + 16 k -> float index 3 + 4 k
    expected = np.array([[3, 4, 5], [7, 8, 9], [11, 12, 13]], dtype=np.float64)
    np.testing.assert_array_equal(read_accessor(doc, 0), expected)


def test_no_buffer_view_is_zeros():
    doc = make_doc(
        b"",
        [],
        [
            {"componentType": FLOAT, "count": 5, "type": "VEC3"},
            {"componentType": USHORT, "count": 2, "type": "SCALAR"},
            {"componentType": FLOAT, "count": 2, "type": "MAT3"},
        ],
    )
    out = read_accessor(doc, 0)
    assert out.dtype == np.float64 and out.shape == (5, 3) and not out.any()
    out = read_accessor(doc, 1)
    assert out.dtype == np.int64 and out.shape == (2,) and not out.any()
    assert read_accessor(doc, 2).shape == (2, 3, 3)


@pytest.mark.parametrize("index_type", [UBYTE, USHORT, UINT])
def test_sparse_with_base(index_type):
    base = np.arange(12, dtype=np.float32).reshape(6, 2)
    idx = np.array([1, 4], dtype=COMPONENT_DTYPES[index_type])
    vals = np.array([[-1, -2], [-3, -4]], dtype=np.float32)
    idx_bytes = idx.tobytes() + b"\0" * (-idx.nbytes % 4)
    blob = base.tobytes() + idx_bytes + vals.tobytes()
    doc = make_doc(
        blob,
        [
            {"buffer": 0, "byteLength": base.nbytes},
            {"buffer": 0, "byteOffset": base.nbytes, "byteLength": idx.nbytes},
            {"buffer": 0, "byteOffset": base.nbytes + len(idx_bytes), "byteLength": vals.nbytes},
        ],
        [
            {
                "bufferView": 0,
                "componentType": FLOAT,
                "count": 6,
                "type": "VEC2",
                "sparse": {
                    "count": 2,
                    "indices": {"bufferView": 1, "componentType": index_type},
                    "values": {"bufferView": 2},
                },
            }
        ],
    )
    expected = base.astype(np.float64)
    expected[[1, 4]] = vals
    np.testing.assert_array_equal(read_accessor(doc, 0), expected)


def test_sparse_without_base_and_byte_offsets():
    idx = np.array([0, 0, 2, 5], dtype="<u2")  # first two are padding, offset 4 skips them
    vals = np.array([0, 0, 7, -9], dtype="<i2")
    doc = make_doc(
        idx.tobytes() + vals.tobytes(),
        [{"buffer": 0, "byteLength": 8}, {"buffer": 0, "byteOffset": 8, "byteLength": 8}],
        [
            {
                "componentType": SHORT,
                "count": 7,
                "type": "SCALAR",
                "sparse": {
                    "count": 2,
                    "indices": {"bufferView": 0, "byteOffset": 4, "componentType": USHORT},
                    "values": {"bufferView": 1, "byteOffset": 4},
                },
            }
        ],
    )
    np.testing.assert_array_equal(read_accessor(doc, 0), [0, 0, 7, 0, 0, -9, 0])


def test_sparse_index_out_of_range():
    doc = make_doc(
        struct.pack("<BBBB", 9, 0, 0, 0) + struct.pack("<f", 1.0),
        [{"buffer": 0, "byteLength": 1}, {"buffer": 0, "byteOffset": 4, "byteLength": 4}],
        [
            {
                "componentType": FLOAT,
                "count": 3,
                "type": "SCALAR",
                "sparse": {
                    "count": 1,
                    "indices": {"bufferView": 0, "componentType": UBYTE},
                    "values": {"bufferView": 1},
                },
            }
        ],
    )
    with pytest.raises(GltfError, match="index 9 is out of range"):
        read_accessor(doc, 0)


def test_matrix_column_padding_layouts():
    assert element_layout("MAT2", UBYTE) == ((2, 2), (4, 1), 8)
    assert element_layout("MAT3", UBYTE) == ((3, 3), (4, 1), 12)
    assert element_layout("MAT3", SHORT) == ((3, 3), (8, 2), 24)
    assert element_layout("MAT2", SHORT) == ((2, 2), (4, 2), 8)
    assert element_layout("MAT4", FLOAT) == ((4, 4), (16, 4), 64)
    assert element_layout("VEC3", UBYTE) == ((3,), (1,), 3)


def test_mat3_byte_padding_decodes():
    # one MAT3 of bytes: columns (1,2,3) (4,5,6) (7,8,9), each followed by one pad byte
    blob = bytes([1, 2, 3, 0xEE, 4, 5, 6, 0xEE, 7, 8, 9, 0xEE])
    doc = make_doc(
        blob,
        [{"buffer": 0, "byteLength": 12}],
        [{"bufferView": 0, "componentType": BYTE, "count": 1, "type": "MAT3"}],
    )
    m = read_accessor(doc, 0)[0]
    np.testing.assert_array_equal(m, [[1, 4, 7], [2, 5, 8], [3, 6, 9]])  # columns -> columns


def test_mat4_round_trip_and_column_major_bytes():
    rng = np.random.default_rng(1)
    mats = rng.normal(size=(5, 4, 4)).astype(np.float32).astype(np.float64)
    mats[:, 3] = [0, 0, 0, 1]
    mats[:, :3, 3] = [[1, 2, 3]] * 5  # translation in the last column (math convention)
    doc = empty_doc()
    i = add_accessor(doc, mats)
    assert doc.json["accessors"][i]["type"] == "MAT4"
    np.testing.assert_array_equal(read_accessor(doc, i), mats)
    raw = np.frombuffer(buffer_view_bytes(doc, doc.json["accessors"][i]["bufferView"]), "<f4")
    # glTF stores columns: translation is components 12..14 of each element
    np.testing.assert_array_equal(raw[12:15], [1, 2, 3])


@pytest.mark.parametrize(("atype", "ctype"), [("MAT2", UBYTE), ("MAT3", BYTE), ("MAT3", SHORT)])
def test_padded_matrix_round_trip(atype, ctype):
    n = int(atype[-1])
    rng = np.random.default_rng(2)
    lo = -5 if ctype in (BYTE, SHORT) else 0
    mats = rng.integers(lo, 100, size=(3, n, n))
    doc = empty_doc()
    i = add_accessor(doc, mats, component_type=ctype)
    view = doc.json["bufferViews"][doc.json["accessors"][i]["bufferView"]]
    assert view["byteLength"] == 3 * element_layout(atype, ctype)[2]
    np.testing.assert_array_equal(read_accessor(doc, i), mats)


def test_out_of_range_messages():
    doc = make_doc(
        b"\0" * 40,
        [{"buffer": 0, "byteLength": 40}, {"buffer": 0, "byteOffset": 32, "byteLength": 16}],
        [
            {"bufferView": 0, "componentType": FLOAT, "count": 4, "type": "VEC3"},
            {"bufferView": 1, "componentType": FLOAT, "count": 1, "type": "SCALAR"},
            {"bufferView": 7, "componentType": FLOAT, "count": 1, "type": "SCALAR"},
            {"bufferView": 0, "componentType": 1234, "count": 1, "type": "SCALAR"},
        ],
    )
    with pytest.raises(
        GltfError,
        match=r"accessor 0 reads bytes 0\.\.48 of bufferView 0, "
        r"which has 40 bytes",
    ):
        read_accessor(doc, 0)
    with pytest.raises(GltfError, match=r"bufferView 1 spans bytes 32\.\.48 of buffer 0"):
        read_accessor(doc, 1)
    with pytest.raises(GltfError, match="bufferView 7 does not exist"):
        read_accessor(doc, 2)
    with pytest.raises(GltfError, match="unknown componentType 1234"):
        read_accessor(doc, 3)
    with pytest.raises(GltfError, match="accessor 9 does not exist"):
        read_accessor(doc, 9)


# ---------------------------------------------------------------------------------- encoding


@pytest.mark.parametrize("ctype", [BYTE, UBYTE, SHORT, USHORT, UINT])
def test_add_integer_round_trip(ctype):
    info = np.iinfo(COMPONENT_DTYPES[ctype])
    data = np.array([[info.min, info.max, 0, 1], [2, 3, 4, 5], [info.max, 0, 0, info.min]])
    doc = empty_doc()
    i = add_accessor(doc, data, component_type=ctype, min_max=True)
    out = read_accessor(doc, i)
    assert out.dtype == np.int64
    np.testing.assert_array_equal(out, data)
    acc = doc.json["accessors"][i]
    assert acc["min"] == data.min(axis=0).tolist() and acc["max"] == data.max(axis=0).tolist()


def test_add_float_min_max_and_alignment():
    doc = empty_doc()
    a = add_accessor(doc, np.array([1, 2, 3]), component_type=UBYTE)  # 3 bytes: next must pad
    pos = np.array([[0.1, -2.0, 3.0], [1.0, 0.5, -0.3]])  # float64 in, float32 stored
    p = add_accessor(doc, pos, target=34962, min_max=True, name="pos")
    acc = doc.json["accessors"][p]
    f32 = pos.astype(np.float32)
    assert acc["max"] == [float(v) for v in f32.max(axis=0)]
    assert acc["min"] == [float(v) for v in f32.min(axis=0)]
    assert all(type(v) is float for v in acc["min"] + acc["max"])
    assert acc["name"] == "pos"
    np.testing.assert_array_equal(read_accessor(doc, p), f32.astype(np.float64))
    views = doc.json["bufferViews"]
    assert all(v["byteOffset"] % 4 == 0 for v in views)
    assert views[acc["bufferView"]]["target"] == 34962
    assert "byteStride" not in views[acc["bufferView"]]
    assert doc.json["buffers"][0]["byteLength"] == len(doc.buffers[0])
    np.testing.assert_array_equal(read_accessor(doc, a), [1, 2, 3])


def test_vertex_attribute_with_3_byte_elements_gets_padded_stride():
    normals = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    doc = empty_doc()
    i = add_accessor(doc, normals, component_type=BYTE, normalized=True, target=34962)
    view = doc.json["bufferViews"][doc.json["accessors"][i]["bufferView"]]
    assert view["byteStride"] == 4 and view["byteLength"] == 8
    np.testing.assert_array_equal(read_accessor(doc, i), normals)


def test_add_normalized_quantizes():
    weights = np.array([[0.5, 0.25, 0.25, 0.0], [1.0, 0.0, 0.0, 0.0]])
    doc = empty_doc()
    i = add_accessor(doc, weights, component_type=UBYTE, normalized=True)
    assert doc.json["accessors"][i]["normalized"] is True
    out = read_accessor(doc, i)
    np.testing.assert_allclose(out, weights, atol=0.5 / 255)
    raw = np.frombuffer(buffer_view_bytes(doc, 0), np.uint8)
    np.testing.assert_array_equal(raw[:4], [128, 64, 64, 0])  # round(f * 255)


def test_add_sparse_auto_chooses_smaller():
    rng = np.random.default_rng(3)
    deltas = np.zeros((1000, 3))
    rows = np.array([3, 17, 500, 998])
    deltas[rows] = rng.normal(size=(4, 3))
    deltas[500, 1] = -5.0  # the minimum must see the substituted value
    doc = empty_doc()
    i = add_accessor(doc, deltas, min_max=True, sparse="auto")
    acc = doc.json["accessors"][i]
    assert "bufferView" not in acc
    assert acc["sparse"]["count"] == 4
    assert acc["sparse"]["indices"]["componentType"] == USHORT  # 999 > 255
    assert acc["min"][1] == -5.0
    f32 = deltas.astype(np.float32).astype(np.float64)
    assert acc["max"] == f32.max(axis=0).tolist()
    np.testing.assert_array_equal(read_accessor(doc, i), f32)
    assert all("target" not in v for v in doc.json["bufferViews"])

    dense = rng.normal(size=(10, 3))
    j = add_accessor(doc, dense, sparse="auto")
    assert "sparse" not in doc.json["accessors"][j]
    assert "bufferView" in doc.json["accessors"][j]


def test_add_sparse_always_and_small_index_type():
    data = np.array([1.0, 2.0, 0.0, 4.0])
    doc = empty_doc()
    i = add_accessor(doc, data, sparse="always")
    acc = doc.json["accessors"][i]
    assert acc["sparse"]["count"] == 3 and acc["sparse"]["indices"]["componentType"] == UBYTE
    np.testing.assert_array_equal(read_accessor(doc, i), data)


@pytest.mark.parametrize("mode", ["auto", "always"])
def test_all_zero_sparse_is_plain_zero_accessor(mode):
    doc = empty_doc()
    i = add_accessor(doc, np.zeros((50, 3)), min_max=True, sparse=mode)
    acc = doc.json["accessors"][i]
    assert "bufferView" not in acc and "sparse" not in acc
    assert acc["min"] == [0.0] * 3 and acc["max"] == [0.0] * 3
    assert "buffers" not in doc.json  # nothing was stored
    np.testing.assert_array_equal(read_accessor(doc, i), np.zeros((50, 3)))


@pytest.mark.parametrize(
    ("array", "kwargs", "match"),
    [
        (np.zeros((3, 5)), {}, "cannot infer"),
        (np.zeros((3, 3)), {"accessor_type": "VEC4"}, "needs shape"),
        (np.zeros((0, 3)), {}, "count >= 1"),
        (np.array([[np.nan, 0, 0]]), {}, "NaN"),
        (np.array([[1e39, 0, 0]]), {}, "float32"),
        (np.array([256, 0]), {"component_type": UBYTE}, "do not fit"),
        (np.array([0.5, 0.2]), {"component_type": UBYTE}, "integer data"),
        (np.array([1.5, 0.2]), {"component_type": UBYTE, "normalized": True}, r"\[0, 1\]"),
        (np.array([1.0]), {"normalized": True}, "cannot be normalized"),
        (np.array([1.0]), {"sparse": "maybe"}, "sparse must be"),
    ],
)
def test_add_accessor_rejects_bad_input(array, kwargs, match):
    with pytest.raises(ValueError, match=match):
        add_accessor(empty_doc(), array, **kwargs)


# ---------------------------------------------------------------------------------- removal


def rigged_doc() -> tuple[Document, dict[str, int]]:
    """A document whose accessors are referenced from every place remove_accessors knows."""
    doc = empty_doc()
    ids = {
        "junk0": add_accessor(doc, np.array([1.0, 2.0])),
        "pos": add_accessor(doc, np.eye(3), target=34962, min_max=True),
        "idx": add_accessor(doc, np.array([0, 1, 2]), component_type=USHORT, target=34963),
        "junk_sparse": add_accessor(doc, np.r_[np.zeros(300), 1.0], sparse="always"),
        "tgt": add_accessor(doc, np.eye(3) * 0.5, min_max=True),
        "ibm": add_accessor(doc, np.tile(np.eye(4), (2, 1, 1))),
        "time": add_accessor(doc, np.array([0.0, 1.0]), min_max=True),
        "junk1": add_accessor(doc, np.array([[5.0, 6.0]])),
        "val": add_accessor(doc, np.array([0.0, 1.0])),
        "inst": add_accessor(doc, np.ones((2, 3))),
    }
    doc.json["meshes"] = [
        {
            "primitives": [
                {
                    "attributes": {"POSITION": ids["pos"]},
                    "indices": ids["idx"],
                    "targets": [{"POSITION": ids["tgt"]}],
                }
            ]
        }
    ]
    doc.json["skins"] = [{"joints": [0], "inverseBindMatrices": ids["ibm"]}]
    doc.json["animations"] = [
        {
            "channels": [],
            "samplers": [
                {"input": ids["time"], "output": ids["val"]},
            ],
        }
    ]
    doc.json["nodes"] = [
        {
            "mesh": 0,
            "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": ids["inst"]}}},
        }
    ]
    doc.json["images"] = [
        {"bufferView": doc.json["accessors"][ids["val"]]["bufferView"], "mimeType": "image/png"}
    ]  # shares a bufferView with an accessor
    return doc, ids


def test_remove_accessors_reindexes_everything(tmp_path):
    doc, ids = rigged_doc()
    keep = [k for k in ids if not k.startswith("junk")]
    before = {k: read_accessor(doc, ids[k]) for k in keep}
    n_views = len(doc.json["bufferViews"])
    old_len = len(doc.buffers[0])
    remove_accessors(doc, [ids["junk0"], ids["junk_sparse"], ids["junk1"]])
    assert doc.repack
    assert len(doc.json["accessors"]) == len(keep)
    assert len(doc.json["bufferViews"]) == n_views - 4  # junk0, sparse idx+val, junk1
    g = doc.json
    prim = g["meshes"][0]["primitives"][0]
    refs = {
        "pos": prim["attributes"]["POSITION"],
        "idx": prim["indices"],
        "tgt": prim["targets"][0]["POSITION"],
        "ibm": g["skins"][0]["inverseBindMatrices"],
        "time": g["animations"][0]["samplers"][0]["input"],
        "val": g["animations"][0]["samplers"][0]["output"],
        "inst": g["nodes"][0]["extensions"]["EXT_mesh_gpu_instancing"]["attributes"]["TRANSLATION"],
    }
    assert sorted(refs.values()) == list(range(len(keep)))
    for k in keep:
        np.testing.assert_array_equal(read_accessor(doc, refs[k]), before[k])
    img_view = g["images"][0]["bufferView"]
    assert img_view == g["accessors"][refs["val"]]["bufferView"]

    save(doc, tmp_path / "r.glb")
    again = load(tmp_path / "r.glb")
    assert len(again.buffers[0]) < old_len  # dead bytes were dropped
    for k in keep:
        np.testing.assert_array_equal(read_accessor(again, refs[k]), before[k])
    assert all(v.get("byteOffset", 0) % 4 == 0 for v in again.json["bufferViews"])


def test_remove_referenced_accessor_raises_and_changes_nothing():
    doc, ids = rigged_doc()
    before = copy.deepcopy(doc.json)
    with pytest.raises(ValueError, match=r"still used by /skins/0/inverseBindMatrices"):
        remove_accessors(doc, [ids["junk0"], ids["ibm"]])
    with pytest.raises(ValueError, match="cannot remove accessor 99"):
        remove_accessors(doc, [99])
    assert doc.json == before and not doc.repack


def test_remove_keeps_shared_buffer_view():
    doc, ids = rigged_doc()
    view = doc.json["accessors"][ids["junk1"]]["bufferView"]
    doc.json["images"].append({"bufferView": view, "mimeType": "image/png"})
    n_views = len(doc.json["bufferViews"])
    remove_accessors(doc, [ids["junk1"]])
    assert len(doc.json["bufferViews"]) == n_views  # the image still uses it
    assert not doc.repack


def test_sparse_index_type_fits_largest_index():
    data = np.zeros((5000, 3))
    data[[2, 255]] = 1.0
    doc = empty_doc()
    i = add_accessor(doc, data, sparse="auto")
    assert doc.json["accessors"][i]["sparse"]["indices"]["componentType"] == UBYTE
    data[4999] = 2.0
    i = add_accessor(doc, data, sparse="auto")
    acc = doc.json["accessors"][i]
    assert acc["sparse"]["indices"]["componentType"] == USHORT


TYPE_SHAPES = {
    "SCALAR": (),
    "VEC2": (2,),
    "VEC3": (3,),
    "VEC4": (4,),
    "MAT2": (2, 2),
    "MAT3": (3, 3),
    "MAT4": (4, 4),
}


@settings(max_examples=80, deadline=None)
@given(
    atype=st.sampled_from(sorted(TYPE_SHAPES)),
    ctype=st.sampled_from([BYTE, UBYTE, SHORT, USHORT, UINT, FLOAT]),
    count=st.integers(1, 40),
    density=st.floats(0.0, 1.0),
    mode=st.sampled_from(["never", "auto", "always"]),
    seed=st.integers(0, 2**16),
)
def test_add_read_round_trip_property(atype, ctype, count, density, mode, seed):
    rng = np.random.default_rng(seed)
    shape = (count, *TYPE_SHAPES[atype])
    if ctype == FLOAT:
        data = rng.normal(size=shape).astype(np.float32).astype(np.float64)
    else:
        info = np.iinfo(COMPONENT_DTYPES[ctype])
        data = rng.integers(info.min, info.max, size=shape, endpoint=True)
    data[rng.random(count) > density] = 0  # whole elements zero, so sparse can pay off
    doc = empty_doc()
    add_accessor(doc, np.zeros(3), component_type=FLOAT)  # something before it in the buffer
    i = add_accessor(doc, data, component_type=ctype, min_max=True, sparse=mode)
    out = read_accessor(doc, i)
    np.testing.assert_array_equal(out, data)
    acc = doc.json["accessors"][i]
    stored = data.transpose(0, 2, 1) if atype.startswith("MAT") else data
    assert acc["min"] == stored.reshape(count, -1).min(axis=0).tolist()
    assert all(v.get("byteOffset", 0) % 4 == 0 for v in doc.json["bufferViews"])
    assert ("sparse" in acc) == (
        mode != "never" and bool(np.any(data)) and (mode == "always" or "bufferView" not in acc)
    )

"""MeshData: concatenation, primitive modes, fills, targets, skins; samples vs pygltflib."""

from __future__ import annotations

import numpy as np
import pygltflib
import pytest
from conftest import sample_files, sample_params
from test_rig_support import DocBuilder

from psdbake.errors import GltfError
from psdbake.gltf.document import load
from psdbake.rig.mesh import _triangles, find_mesh, mesh_nodes, read_mesh


def test_strip_and_fan_per_spec() -> None:
    idx = np.arange(5)
    assert _triangles(5, idx).tolist() == [[0, 1, 2], [1, 3, 2], [2, 3, 4]]
    assert _triangles(6, idx).tolist() == [[1, 2, 0], [2, 3, 0], [3, 4, 0]]
    assert _triangles(4, np.arange(7)).tolist() == [[0, 1, 2], [3, 4, 5]]
    assert _triangles(0, idx).shape == (0, 3)


def _two_prim_doc():
    b = DocBuilder()
    p0 = b.accessor(np.arange(12, dtype=float).reshape(4, 3))
    n0 = b.accessor(np.tile([0.0, 0, 1], (4, 1)))
    j0 = b.accessor(np.array([[0, 1, 0, 0]] * 4), 5121)
    w0 = b.accessor(np.array([[0.5, 0.5, 0, 0]] * 4))
    j1 = b.accessor(np.array([[2, 0, 0, 0]] * 4), 5121)
    w1 = b.accessor(np.array([[0.25, 0, 0, 0]] * 4))
    d0 = b.accessor(np.ones((4, 3)))
    idx = b.accessor(np.array([0, 1, 2, 3], dtype=np.uint16), 5123)
    p1 = b.accessor(np.full((3, 3), 7.0))
    j2 = b.accessor(np.array([[1, 0, 0, 0]] * 3), 5121)
    w2 = b.accessor(np.array([[1.0, 0, 0, 0]] * 3))
    dn = b.accessor(np.full((3, 3), 0.5))
    b.add(
        "meshes",
        {
            "name": "Body",
            "weights": [0.5],
            "extras": {"targetNames": ["smile"]},
            "primitives": [
                {
                    "attributes": {
                        "POSITION": p0,
                        "NORMAL": n0,
                        "JOINTS_0": j0,
                        "WEIGHTS_0": w0,
                        "JOINTS_1": j1,
                        "WEIGHTS_1": w1,
                    },
                    "indices": idx,
                    "mode": 5,
                    "targets": [{"POSITION": d0}],
                },
                {
                    "attributes": {"POSITION": p1, "JOINTS_0": j2, "WEIGHTS_0": w2},
                    "targets": [{"NORMAL": dn}],
                },
            ],
        },
    )
    b.add("meshes", {"name": "Dots", "primitives": [{"attributes": {"POSITION": p1}, "mode": 0}]})
    b.add("nodes", {"mesh": 0, "skin": 0})
    b.add("nodes", {"mesh": 0, "skin": 0})
    b.add("nodes", {"mesh": 1})
    b.add("skins", {"joints": [1, 2, 0]})
    return b


def test_concatenation_fills_and_targets() -> None:
    doc = _two_prim_doc().build()
    m = read_mesh(doc, find_mesh(doc, "Body"))
    assert m.vertex_count == 7 and m.primitive_ranges == [(0, 4), (4, 7)]
    np.testing.assert_array_equal(m.positions[4:], 7.0)
    # Strip (0 1 2 3) -> (0 1 2), (1 3 2) (spec formula); primitive 1: implicit, offset 4.
    assert m.triangles.tolist() == [[0, 1, 2], [1, 3, 2], [4, 5, 6]]
    assert m.normals.shape == (7, 3) and np.all(m.normals[4:] == 0)
    assert m.tangents is None
    assert m.joints.shape == (7, 8) and m.joints.dtype == np.int64
    np.testing.assert_array_equal(m.joints[0], [0, 1, 0, 0, 2, 0, 0, 0])
    np.testing.assert_array_equal(m.weights[0], [0.5, 0.5, 0, 0, 0.25, 0, 0, 0])  # as stored
    np.testing.assert_array_equal(m.weights[4, 4:], 0.0)  # missing JOINTS_1 set: weight 0
    assert set(m.targets[0]) == {"POSITION", "NORMAL"}
    np.testing.assert_array_equal(m.targets[0]["POSITION"][4:], 0.0)
    np.testing.assert_array_equal(m.targets[0]["NORMAL"][:4], 0.0)
    np.testing.assert_array_equal(m.targets[0]["NORMAL"][4:], 0.5)
    assert m.target_names == ["smile"] and m.default_weights.tolist() == [0.5]
    assert m.skin == 0 and m.nodes == [0, 1]
    notes = " | ".join(m.notes)
    assert "NORMAL missing on primitives [1]" in notes and "JOINTS/WEIGHTS" in notes
    dots = read_mesh(doc, 1)
    assert dots.triangles.shape == (0, 3) and dots.skin is None and dots.joints is None
    assert dots.target_names == [] and dots.default_weights.shape == (0,)


def test_find_mesh_errors_and_nodes() -> None:
    doc = _two_prim_doc().build()
    assert find_mesh(doc, 1) == 1 and mesh_nodes(doc, 0) == [0, 1]
    with pytest.raises(GltfError, match=r"mesh 'Head' not found \(meshes: Body, Dots\)"):
        find_mesh(doc, "Head")
    with pytest.raises(GltfError, match="out of range"):
        find_mesh(doc, 2)


def test_disagreeing_skins() -> None:
    b = _two_prim_doc()
    b.json["nodes"][1]["skin"] = 1
    b.add("skins", {"joints": [0, 1, 2]})
    doc = b.build()
    with pytest.raises(GltfError, match="different skins"):
        read_mesh(doc, 0)
    assert read_mesh(doc, 0, node=1).skin == 1
    with pytest.raises(GltfError, match="does not instance"):
        read_mesh(doc, 0, node=2)


def test_target_count_mismatch_is_an_error() -> None:
    b = _two_prim_doc()
    b.json["meshes"][0]["primitives"][1]["targets"] = []
    with pytest.raises(GltfError, match="different morph target counts"):
        read_mesh(b.build(), 0)


def _pygltflib_accessor(gltf: pygltflib.GLTF2, index: int) -> np.ndarray:
    """Independent dense decode (float/uint components, optional byteStride)."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    data = (
        gltf.binary_blob()
        if gltf.buffers[view.buffer].uri is None
        else gltf.get_data_from_buffer_uri(gltf.buffers[view.buffer].uri)
    )
    dtype = {5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "u1"}[acc.componentType]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc.type]
    item = np.dtype(dtype).itemsize * width
    stride = view.byteStride or item
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    rows = [np.frombuffer(data, dtype, width, start + i * stride) for i in range(acc.count)]
    return np.array(rows, dtype=np.float64)


@pytest.mark.parametrize("path", sample_params(p for p in sample_files() if p.suffix == ".glb"))
def test_samples_match_pygltflib(path, samples_dir) -> None:
    doc = load(path)
    gltf = pygltflib.GLTF2().load(str(path))
    for mi, mesh in enumerate(gltf.meshes):
        nodes = mesh_nodes(doc, mi)
        m = read_mesh(doc, mi, node=nodes[0] if nodes else None)
        for pi, prim in enumerate(mesh.primitives):
            a, b = m.primitive_ranges[pi]
            np.testing.assert_array_equal(
                m.positions[a:b], _pygltflib_accessor(gltf, prim.attributes.POSITION)
            )
            if prim.attributes.WEIGHTS_0 is not None:
                np.testing.assert_allclose(
                    m.weights[a:b, :4], _pygltflib_accessor(gltf, prim.attributes.WEIGHTS_0)
                )
            for ti, target in enumerate(prim.targets or []):
                if "POSITION" in target:
                    np.testing.assert_array_equal(
                        m.targets[ti]["POSITION"][a:b],
                        _pygltflib_accessor(gltf, target["POSITION"]),
                    )
            if prim.indices is not None and (prim.mode or 4) == 4:
                idx = _pygltflib_accessor(gltf, prim.indices).reshape(-1, 3) + a
                assert np.isin(idx, m.triangles).all()

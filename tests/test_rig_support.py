"""Helpers for the rig tests: in-memory glTF documents built from numpy arrays.

Kept independent of ``psdbake.gltf.accessors`` (the code under test reads through it): the
builder writes plain little-endian bytes the way the spec lays them out.
"""

from __future__ import annotations

import numpy as np

from psdbake.gltf.document import Document

_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_DTYPES = {5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "u1"}


class DocBuilder:
    """Accumulate accessors in one buffer and return a :class:`Document`."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.json: dict = {"asset": {"version": "2.0"}, "accessors": [], "bufferViews": []}

    def accessor(
        self, array, component_type: int = 5126, *, mat4: bool = False, normalized: bool = False
    ) -> int:
        a = np.asarray(array)
        if mat4:
            # Math-convention (n, 4, 4) -> glTF column-major 16 floats per matrix.
            a = np.transpose(a, (0, 2, 1)).reshape(len(a), 16)
        if a.ndim == 1:
            a = a[:, None]
        count, width = a.shape
        data = a.astype(_DTYPES[component_type]).tobytes()
        while len(self.blob) % 4:
            self.blob.append(0)
        self.json["bufferViews"].append(
            {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        )
        self.blob += data
        acc = {
            "bufferView": len(self.json["bufferViews"]) - 1,
            "componentType": component_type,
            "count": count,
            "type": "MAT4" if mat4 else _TYPES[width],
        }
        if normalized:
            acc["normalized"] = True
        if width == 3 and not mat4 and component_type == 5126:
            acc["min"] = a.min(axis=0).tolist()
            acc["max"] = a.max(axis=0).tolist()
        self.json["accessors"].append(acc)
        return len(self.json["accessors"]) - 1

    def add(self, key: str, obj: dict) -> int:
        self.json.setdefault(key, []).append(obj)
        return len(self.json[key]) - 1

    def build(self) -> Document:
        self.json["buffers"] = [{"byteLength": len(self.blob)}]
        return Document(json=self.json, buffers=[bytearray(self.blob)])


def test_builder_layout() -> None:
    b = DocBuilder()
    i = b.accessor(np.array([[1.0, 2.0, 3.0]]))
    m = b.accessor(np.arange(16, dtype=float).reshape(1, 4, 4), mat4=True)
    doc = b.build()
    assert doc.json["accessors"][i]["type"] == "VEC3"
    view = doc.json["bufferViews"][doc.json["accessors"][m]["bufferView"]]
    raw = np.frombuffer(bytes(doc.buffers[0][view["byteOffset"] : view["byteOffset"] + 64]), "<f4")
    # Column-major: the first four stored numbers are the first column.
    assert raw[:4].tolist() == [0.0, 4.0, 8.0, 12.0]

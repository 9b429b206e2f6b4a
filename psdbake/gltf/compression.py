"""Compressed geometry: decode KHR_draco_mesh_compression and EXT_meshopt_compression on load,
and encode EXT_meshopt_compression on request.

Decoding happens once, in :func:`psdbake.gltf.document.load`, so that every later reader (the
rig, inspect, pose, the bake, diff) sees a plain glTF document and every writer writes it
uncompressed. Both decoders are the packages made for the format, never our own code:
DracoPy (Google's Draco decoder) and ``meshopt`` (meshoptimizer's decoder).

* **Draco** (per primitive): the primitive's ``KHR_draco_mesh_compression.bufferView`` holds
  one Draco mesh; its attribute ``unique_id`` per glTF attribute name is in ``attributes``.
  The decoded attribute values (dequantized floats for float accessors, the stored integers
  otherwise) and the triangle list fill the accessors the primitive already names (they have
  no bufferView in a compressed file); ``count`` must match. Morph targets are never inside
  the Draco stream (the extension leaves them as plain accessors), so they need no decoding.
* **meshopt** (per bufferView): ``EXT_meshopt_compression`` gives the compressed bytes' place
  (buffer, byteOffset, byteLength), ``count`` elements of ``byteStride`` bytes, a ``mode``
  (ATTRIBUTES, TRIANGLES, INDICES) and an optional ``filter``; decoded rows fill the view's
  own range in its (fallback) buffer, which has no bytes in the file.

Afterwards the extensions are removed from the primitives, bufferViews, buffers and the
``extensionsUsed`` / ``extensionsRequired`` lists, and ``doc.repack`` is set so that save()
writes only bytes that bufferViews still use (the compressed streams are dropped).
"""

from __future__ import annotations

import importlib.util

import numpy as np

from psdbake.errors import GltfError
from psdbake.gltf.accessors import COMPONENT_DTYPES, TYPE_SIZES, add_accessor, buffer_view_bytes
from psdbake.gltf.document import Document, is_meshopt_fallback
from psdbake.gltf.extensions import DRACO, MESHOPT
from psdbake.gltf.references import buffer_view_refs

COMPRESSIONS = ("none", "meshopt")


def available() -> dict[str, bool]:
    """Whether each decoder package imports (both are core dependencies)."""
    return {
        DRACO: importlib.util.find_spec("DracoPy") is not None,
        MESHOPT: importlib.util.find_spec("meshopt") is not None,
    }


def decode(doc: Document) -> list[str]:
    """Decode every Draco primitive and meshopt bufferView in place; the extensions decoded."""
    decoded = []
    if _decode_meshopt(doc):
        decoded.append(MESHOPT)
    if _decode_draco(doc):
        decoded.append(DRACO)
    for name in decoded:
        for key in ("extensionsUsed", "extensionsRequired"):
            names = doc.json.get(key)
            if isinstance(names, list) and name in names:
                names.remove(name)
                if not names:
                    del doc.json[key]
    if decoded:
        doc.repack = True
    return decoded


# ------------------------------------------------------------------------------- meshopt


def _decode_meshopt(doc: Document) -> bool:
    views = doc.json.get("bufferViews", [])
    todo = [(i, v) for i, v in enumerate(views) if MESHOPT in v.get("extensions", {})]
    if not todo:
        return False
    import meshopt

    for i, view in todo:
        ext = view["extensions"][MESHOPT]
        try:
            src = doc.buffers[ext["buffer"]]
            start, length = int(ext.get("byteOffset", 0)), int(ext["byteLength"])
            count, stride = int(ext["count"]), int(ext["byteStride"])
            mode, filt = ext.get("mode", "ATTRIBUTES"), ext.get("filter", "NONE")
            data = bytes(src[start : start + length])
            rows = meshopt.decode_gltf_buffer(data, count, stride, mode, filt)
        except (KeyError, TypeError, IndexError, ValueError, RuntimeError) as exc:
            raise GltfError(
                f"bufferView {i}: cannot decode {MESHOPT} ({exc})", path=doc.path
            ) from None
        raw = np.ascontiguousarray(rows).view(np.uint8).reshape(-1).tobytes()
        target = doc.buffers[view["buffer"]]
        offset = int(view.get("byteOffset", 0))
        if len(raw) != view["byteLength"] or offset + len(raw) > len(target):
            raise GltfError(
                f"bufferView {i}: {MESHOPT} decodes to {len(raw)} bytes, "
                f"the view holds {view['byteLength']}",
                path=doc.path,
            )
        target[offset : offset + len(raw)] = raw
        del view["extensions"][MESHOPT]
        if not view["extensions"]:
            del view["extensions"]
    for buffer in doc.json.get("buffers", []):
        if is_meshopt_fallback(buffer):
            del buffer["extensions"][MESHOPT]
            if not buffer["extensions"]:
                del buffer["extensions"]
    return True


# --------------------------------------------------------------------------------- draco


def _decode_draco(doc: Document) -> bool:
    prims = [
        (m, p, prim)
        for m, mesh in enumerate(doc.json.get("meshes", []))
        for p, prim in enumerate(mesh.get("primitives", []))
        if DRACO in prim.get("extensions", {})
    ]
    if not prims:
        return False
    import DracoPy

    streams: set[int] = set()
    for m, p, prim in prims:
        ext = prim["extensions"][DRACO]
        where = f"mesh {m} primitive {p}"
        try:
            streams.add(int(ext["bufferView"]))
            mesh = DracoPy.decode(buffer_view_bytes(doc, int(ext["bufferView"])))
            ids = ext["attributes"].items()
            attrs = {n: mesh.get_attribute_by_unique_id(int(u)) for n, u in ids}
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            raise GltfError(f"{where}: cannot decode {DRACO} ({exc})", path=doc.path) from None
        for name, attr in attrs.items():
            if name not in prim.get("attributes", {}) or attr is None:
                raise GltfError(f"{where}: {DRACO} has no attribute {name}", path=doc.path)
            _fill(doc, prim["attributes"][name], np.asarray(attr["data"]), f"{where} {name}")
        if "indices" in prim:
            faces = np.asarray(mesh.faces).reshape(-1)
            _fill(doc, prim["indices"], faces, f"{where} indices")
        del prim["extensions"][DRACO]
        if not prim["extensions"]:
            del prim["extensions"]
    _drop_views(doc, streams)
    return True


def _fill(doc: Document, index: int, values: np.ndarray, where: str) -> None:
    """Store decoded ``values`` as accessor ``index``'s data (a new bufferView), in place."""
    acc = doc.json["accessors"][index]
    count, width = int(acc["count"]), TYPE_SIZES[acc["type"]]
    if values.size != count * width:
        raise GltfError(
            f"{where}: the Draco stream has {values.size // max(width, 1)} values, the accessor "
            f"{index} says {count}",
            path=doc.path,
        )
    ctype = int(acc["componentType"])
    data = values.reshape(count, width) if width > 1 else values.reshape(count)
    if ctype != 5126:
        data = np.rint(data).astype(np.int64)  # stored integers (normalized or not), as decoded
    target = 34963 if data.ndim == 1 and where.endswith("indices") else 34962
    new = add_accessor(
        doc,
        data.astype(COMPONENT_DTYPES[ctype]) if ctype == 5126 else data,
        accessor_type=acc["type"],
        component_type=ctype,
        normalized=bool(acc.get("normalized", False)),
        target=target,
        min_max="min" in acc or "max" in acc,
    )
    made = doc.json["accessors"].pop(new)
    for key in ("bufferView", "byteOffset", "min", "max"):
        if key in made:
            acc[key] = made[key]


def _drop_views(doc: Document, views: set[int]) -> None:
    """Remove bufferViews ``views`` (nothing refers to them any more) and reindex the rest."""
    refs = list(buffer_view_refs(doc.json))
    used = {container[key] for container, key, _ in refs}
    dropped = np.array(sorted(views - used), dtype=np.int64)
    if not dropped.size:
        return
    for container, key, _ in refs:
        container[key] -= int(np.searchsorted(dropped, container[key]))
    gone = set(dropped.tolist())
    doc.json["bufferViews"] = [v for i, v in enumerate(doc.json["bufferViews"]) if i not in gone]

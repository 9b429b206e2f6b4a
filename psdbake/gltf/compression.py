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
import json
import os
from pathlib import Path

import numpy as np

from psdbake.errors import GltfError
from psdbake.files import Transaction, atomic_write
from psdbake.gltf.accessors import (
    COMPONENT_DTYPES,
    TYPE_SIZES,
    buffer_view_bytes,
    element_layout,
)
from psdbake.gltf.container import build_glb, parse_glb
from psdbake.gltf.document import Document, is_meshopt_fallback, save
from psdbake.gltf.encoding import add_accessor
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
    for name in (MESHOPT, DRACO):  # decoded, or listed but used nowhere: stale either way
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


#: most bytes one byte of a meshopt stream decodes to: the attribute codec spends at least
#: 2 bits per byte channel of a 256-row block (1024x), the index codecs at least 4 bits per
#: triangle; a count past it is refused before the decoder allocates anything
MESHOPT_MAX_RATIO = 1024


def _meshopt_plan(doc: Document, i: int, view: dict) -> tuple[bytes, int, int, str, str]:
    """``(stream, count, stride, mode, filter)`` of meshopt view ``i``, every size checked
    against the stream and the view before anything is allocated."""
    ext = view["extensions"][MESHOPT]
    src = doc.buffers[ext["buffer"]]
    start, length = int(ext.get("byteOffset", 0)), int(ext["byteLength"])
    count, stride = int(ext["count"]), int(ext["byteStride"])
    if min(start, length, count, stride) < 0 or start + length > len(src):
        raise ValueError(f"stream bytes {start}..{start + length} of a {len(src)}-byte buffer")
    size = count * stride
    if size != view.get("byteLength"):
        raise ValueError(f"count {count} x byteStride {stride} is not the view's byteLength")
    if size > MESHOPT_MAX_RATIO * length + 4096:
        raise ValueError(f"count {count} x byteStride {stride} cannot come from {length} bytes")
    mode, filt = ext.get("mode", "ATTRIBUTES"), ext.get("filter", "NONE")
    return bytes(src[start : start + length]), count, stride, mode, filt


def _fallback_sizes(doc: Document, todo: list[tuple[int, dict]]) -> None:
    """Give each fallback buffer the bytes its meshopt views decode into (no more: an unused
    fallback declaring 2^40 bytes costs nothing), charged to the decode budget."""
    ends: dict[int, int] = {}
    for i, view in todo:
        fields = (view.get("buffer"), view.get("byteOffset", 0), view.get("byteLength"))
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in fields):
            raise GltfError(
                f"bufferView {i} has no integer buffer/byteOffset/byteLength", path=doc.path
            )
        b, offset, length = (int(v) for v in fields)  # type: ignore[arg-type]
        if not 0 <= b < len(doc.buffers) or min(offset, length) < 0:
            raise GltfError(f"bufferView {i} refers to missing buffer {b}", path=doc.path)
        ends[b] = max(ends.get(b, 0), offset + length)
    for b, buffer in enumerate(doc.json.get("buffers", [])):
        if is_meshopt_fallback(buffer):
            need = min(ends.get(b, 0), buffer["byteLength"])
            doc.budget.charge(need, f"buffer {b} ({MESHOPT} fallback)")
            doc.buffers[b] = bytearray(need)


def _decode_meshopt(doc: Document) -> bool:
    views = doc.json.get("bufferViews", [])
    todo = [
        (i, v)
        for i, v in enumerate(views if isinstance(views, list) else [])
        if isinstance(v, dict)
        and isinstance(v.get("extensions"), dict)
        and MESHOPT in v["extensions"]
    ]
    plans = []
    for i, view in todo:  # every size checked before the fallbacks or rows are allocated
        try:
            plans.append((i, view, _meshopt_plan(doc, i, view)))
        except (KeyError, TypeError, IndexError, ValueError) as exc:
            raise GltfError(
                f"bufferView {i}: cannot decode {MESHOPT} ({exc})", path=doc.path
            ) from None
    _fallback_sizes(doc, todo)
    if not todo:
        return False
    import meshopt

    for i, view, (data, count, stride, mode, filt) in plans:
        try:
            doc.budget.charge(count * stride, f"bufferView {i} ({MESHOPT})")
            rows = meshopt.decode_gltf_buffer(data, count, stride, mode, filt)
        except (KeyError, TypeError, IndexError, ValueError, RuntimeError, MemoryError) as exc:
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
        except (
            KeyError,
            TypeError,
            ValueError,
            RuntimeError,
            MemoryError,
            DracoPy.FileTypeException,
        ) as exc:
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


#: the command that compresses a file again, per decoded extension (gltf-transform 4)
RECOMPRESS = {
    MESHOPT: "gltf-transform meshopt OUT.glb OUT.glb",
    DRACO: "gltf-transform draco OUT.glb OUT.glb",
}


def decompressed_note(doc: Document) -> list[str]:
    """The one-line note for a bake whose input was compressed (empty when it was not)."""
    if not doc.decoded:
        return []
    commands = " or ".join(f"`{RECOMPRESS[name]}`" for name in doc.decoded)
    return [
        f"the input was compressed ({', '.join(doc.decoded)}); the output is written "
        f"uncompressed: compress it afterwards with {commands}"
        + (" (or set output.compression: meshopt)" if MESHOPT in doc.decoded else "")
    ]


# ------------------------------------------------------------------------ meshopt output


def meshopt_glb(glb: bytes, path: Path | None = None) -> bytes:
    """The GLB file ``glb`` (``path`` names it in errors) with EXT_meshopt_compression on
    every bufferView that can take it.

    Lossless: no filter, no quantization (ATTRIBUTES for vertex, target and animation data,
    INDICES for index buffers), so decoding gives the uncompressed bytes back exactly. A
    view qualifies when only accessors use it, each at byteOffset 0 and not sparse, with one
    element size (the view's byteStride, else the element size) that meshopt accepts: a
    multiple of 4 up to 256 bytes, or 2 / 4 bytes for indices. Others (images, interleaved
    or odd-sized data) stay in the BIN chunk as they were. The compressed streams are in
    buffer 0 (the BIN chunk); buffer 1 is the fallback, with no bytes in the file.
    """
    import meshopt

    gltf_bytes, blob = parse_glb(glb, path)
    gltf = json.loads(gltf_bytes)
    blob = blob or b""
    strides = _meshopt_strides(gltf)
    out, fallback = bytearray(), 0
    for i, view in enumerate(gltf.get("bufferViews", [])):
        start, length = int(view.get("byteOffset", 0)), int(view["byteLength"])
        data = blob[start : start + length]
        plan = strides.get(i)
        if plan is None:
            out.extend(b"\0" * ((start - len(out)) % 8))  # keep each offset's residue mod 8
            view["byteOffset"] = len(out)
            out.extend(data)
            continue
        mode, stride = plan
        rows = np.frombuffer(data, dtype=np.uint8).reshape(-1, stride)
        if mode == "INDICES":
            packed = meshopt.encode_gltf_buffer(rows.view(f"<u{stride}").reshape(-1), mode)
        else:
            packed = meshopt.encode_gltf_buffer(rows, mode)
        out.extend(b"\0" * (-len(out) % 4))
        fallback += (start - fallback) % 8
        ext: dict[str, int | str] = {"buffer": 0, "byteOffset": len(out), "byteLength": len(packed)}
        ext.update({"byteStride": stride, "count": length // stride, "mode": mode})
        out.extend(packed)
        view.update({"buffer": 1, "byteOffset": fallback})
        view.setdefault("extensions", {})[MESHOPT] = ext
        fallback += length
    if strides:
        gltf["buffers"] = [
            {**gltf["buffers"][0], "byteLength": len(out)},
            {"byteLength": fallback, "extensions": {MESHOPT: {"fallback": True}}},
        ]
        for key in ("extensionsUsed", "extensionsRequired"):
            gltf[key] = [*[n for n in gltf.get(key, []) if n != MESHOPT], MESHOPT]
    text = json.dumps(gltf, ensure_ascii=False, separators=(",", ":"), allow_nan=False)
    return build_glb(text.encode("utf-8"), bytes(out) if gltf.get("buffers") else None)


def _meshopt_strides(gltf: dict) -> dict[int, tuple[str, int]]:
    """bufferView -> (mode, element size) for the views :func:`meshopt_glb` compresses."""
    views = gltf.get("bufferViews", [])
    users: dict[int, set[int]] = {}
    for acc in gltf.get("accessors", []):
        if "bufferView" in acc:
            size = element_layout(acc["type"], acc["componentType"])[2]
            if acc.get("byteOffset", 0) or "sparse" in acc:
                size = -1  # not a plain array of rows: leave the view alone
            users.setdefault(acc["bufferView"], set()).add(size)
    indices = {
        gltf["accessors"][p["indices"]].get("bufferView")
        for m in gltf.get("meshes", [])
        for p in m.get("primitives", [])
        if "indices" in p
    }
    other = {c[k] for c, k, _ in buffer_view_refs(gltf) if c is not None and "type" not in c}
    plans = {}
    for i, sizes in users.items():
        if len(sizes) != 1 or i in other or not 0 <= i < len(views):
            continue
        stride = int(views[i].get("byteStride", next(iter(sizes))))
        length = int(views[i]["byteLength"])
        if stride <= 0 or length % stride or not length:
            continue
        if i in indices and stride in (2, 4) and "byteStride" not in views[i]:
            plans[i] = ("INDICES", stride)
        elif i not in indices and stride % 4 == 0 and stride <= 256:
            plans[i] = ("ATTRIBUTES", stride)
    return plans


def save_compressed(
    doc: Document, path: Path, compression: str, *, transaction: Transaction | None = None
) -> None:
    """save() with ``compression`` (:data:`COMPRESSIONS`); meshopt needs a .glb ``path``.
    The files are staged in ``transaction`` when given (see :func:`save`)."""
    if compression == "none":
        save(doc, path, transaction=transaction)
        return
    if path.suffix.lower() != ".glb":
        raise GltfError("output.compression: meshopt needs a .glb output", path=path)
    # save() first, beside the output, so image URIs are rebased for the output's folder
    tmp = path.parent / f".{path.name}.{os.getpid()}.plain.glb"
    try:
        save(doc, tmp)
        data = meshopt_glb(tmp.read_bytes(), path)
    except OSError as exc:
        raise GltfError(f"cannot write: {exc.strerror or exc}", path=path) from None
    finally:
        tmp.unlink(missing_ok=True)
    if transaction is not None:
        transaction.stage(path, data, error=GltfError)
    else:
        atomic_write(path, data, error=GltfError)

"""glTF accessors: typed arrays <-> buffer bytes (glTF 2.0 spec, section 3.6 "Binary Data Storage").

Decoding (:func:`read_accessor`):

* float accessors -> float64; normalized integers -> float64 by the spec's formulas
  ``f = max(c / 127, -1)`` (BYTE), ``c / 255`` (UNSIGNED_BYTE), ``max(c / 32767, -1)`` (SHORT),
  ``c / 65535`` (UNSIGNED_SHORT); other integers -> int64.
* SCALAR -> ``(count,)``, VECn -> ``(count, n)``, MATn -> ``(count, n, n)`` in math convention
  (``M[k][row, col]``); glTF stores matrices column-major and the transpose happens here.
* ``bufferView.byteStride`` (interleaving) is read through a strided numpy view, no loops.
* sparse accessors (base from the bufferView, or zeros when there is none) and accessors with
  no bufferView at all (zeros, spec: "MUST be initialized with zeros").

Data alignment (spec 3.6.2.4): every element starts on a component-size boundary, and MAT2/MAT3
columns with 1- or 2-byte components are padded to 4 bytes (MAT2 byte: 2+2 pad per column;
MAT3 byte: 3+1; MAT3 short: 6+2). :func:`element_layout` encodes that rule.

Encoding (:func:`psdbake.gltf.encoding.add_accessor`, dense or sparse) is in ``encoding.py``;
:func:`remove_accessors` is in ``references.py`` and re-exported here. Component and target
constants are the glTF 2.0 specification's enum values (the same numbers as pygltflib's
names, which a test checks; importing pygltflib for them would cost every command 0.1-0.4 s
of startup).
"""

from __future__ import annotations

import numpy as np

from psdbake.errors import GltfError
from psdbake.gltf.document import Document
from psdbake.gltf.references import remove_accessors

# accessor.componentType and bufferView.target values (glTF 2.0, 5.1.3 and 5.11.4)
BYTE, UNSIGNED_BYTE, SHORT, UNSIGNED_SHORT, UNSIGNED_INT, FLOAT = 5120, 5121, 5122, 5123, 5125, 5126
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963

# componentType -> little-endian numpy dtype of one component.
COMPONENT_DTYPES: dict[int, np.dtype] = {
    BYTE: np.dtype("<i1"),  # 5120
    UNSIGNED_BYTE: np.dtype("<u1"),  # 5121
    SHORT: np.dtype("<i2"),  # 5122
    UNSIGNED_SHORT: np.dtype("<u2"),  # 5123
    UNSIGNED_INT: np.dtype("<u4"),  # 5125
    FLOAT: np.dtype("<f4"),  # 5126
}
# accessor.type -> number of components.
TYPE_SIZES: dict[str, int] = {
    "SCALAR": 1,
    "VEC2": 2,
    "VEC3": 3,
    "VEC4": 4,
    "MAT2": 4,
    "MAT3": 9,
    "MAT4": 16,
}
# MATn -> n (matrices are stored as n columns of n components).
MATRIX_ORDER: dict[str, int] = {"MAT2": 2, "MAT3": 3, "MAT4": 4}
# Normalized integers: float = max(c / NORMALIZED_SCALE, -1). (FLOAT and UNSIGNED_INT cannot be.)
NORMALIZED_SCALE: dict[int, int] = {
    BYTE: 127,
    UNSIGNED_BYTE: 255,
    SHORT: 32767,
    UNSIGNED_SHORT: 65535,
}
# Sparse indices: unsigned, smallest first (add_accessor picks the first that fits).
SPARSE_INDEX_TYPES: tuple[int, ...] = (UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT)
TARGETS = (ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER)  # 34962 vertex data, 34963 indices


def align4(n: int) -> int:
    """``n`` rounded up to a multiple of 4 (glTF's buffer alignment)."""
    return n + (-n % 4)


def element_layout(
    accessor_type: str, component_type: int
) -> tuple[tuple[int, ...], tuple[int, ...], int]:
    """``(shape, strides, nbytes)`` of one element as stored.

    ``shape``/``strides`` (bytes) describe the components inside the element: ``(n,)`` for
    SCALAR/VECn, ``(columns, rows)`` for MATn with the column stride padded to 4 bytes;
    ``nbytes`` is the element's size including that padding (the tightly packed stride).
    """
    size = COMPONENT_DTYPES[component_type].itemsize
    n = MATRIX_ORDER.get(accessor_type)
    if n is None:
        return (TYPE_SIZES[accessor_type],), (size,), TYPE_SIZES[accessor_type] * size
    column = align4(n * size)
    return (n, n), (column, size), n * column


# ------------------------------------------------------------------------------------ lookups


def _item(doc: Document, kind: str, index: object) -> dict:
    """``doc.json[kind][index]`` as a dict, or a GltfError naming what is missing."""
    found = doc.json.get(kind)
    items: list = found if isinstance(found, list) else []
    n = len(items)
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n:
        raise GltfError(f"{kind[:-1]} {index!r} does not exist (the file has {n})", path=doc.path)
    item = items[index]
    if not isinstance(item, dict):
        raise GltfError(f"{kind[:-1]} {index} is not an object", path=doc.path)
    return item


def _uint(value: object, what: str, doc: Document) -> int:
    """``value`` if it is a non-negative JSON integer, else a GltfError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise GltfError(f"{what} is {value!r}, expected a non-negative integer", path=doc.path)
    return value


def _view_range(doc: Document, index: object) -> tuple[bytearray, int, int, int | None]:
    """``(buffer bytes, start, byteLength, byteStride)`` of bufferView ``index``, checked."""
    view = _item(doc, "bufferViews", index)
    b = view.get("buffer")
    if isinstance(b, bool) or not isinstance(b, int) or not 0 <= b < len(doc.buffers):
        raise GltfError(f"bufferView {index} refers to missing buffer {b!r}", path=doc.path)
    start = _uint(view.get("byteOffset", 0), f"bufferView {index} byteOffset", doc)
    length = _uint(view.get("byteLength"), f"bufferView {index} byteLength", doc)
    stride = view.get("byteStride")
    if stride is not None:
        stride = _uint(stride, f"bufferView {index} byteStride", doc)
    size = len(doc.buffers[b])
    if start + length > size:
        raise GltfError(
            f"bufferView {index} spans bytes {start}..{start + length} of buffer {b}, "
            f"which has {size} bytes",
            path=doc.path,
        )
    return doc.buffers[b], start, length, stride


def buffer_view_bytes(doc: Document, index: int) -> bytes:
    """A copy of the bytes of bufferView ``index`` (a copy, so buffers stay resizable)."""
    buf, start, length, _ = _view_range(doc, index)
    return bytes(buf[start : start + length])


# ------------------------------------------------------------------------------------ decoding


def strided(
    buf: bytearray, offset: int, count: int, stride: int, shape, strides, dtype: np.dtype
) -> np.ndarray:
    """Writable ndarray of ``count`` elements over ``buf`` (no copy): shape (count, *shape)."""
    return np.ndarray(
        (count, *shape), dtype=dtype, buffer=buf, offset=offset, strides=(stride, *strides)
    )


def _read_elements(
    doc: Document,
    what: str,
    view_index: object,
    byte_offset: int,
    count: int,
    shape,
    strides,
    nbytes: int,
    dtype: np.dtype,
    *,
    allow_stride: bool = True,
) -> np.ndarray:
    """Copy of ``count`` elements starting ``byte_offset`` bytes into a bufferView."""
    byte_offset = _uint(byte_offset, f"{what} byteOffset", doc)
    buf, start, length, byte_stride = _view_range(doc, view_index)
    stride = byte_stride if (byte_stride and allow_stride) else nbytes
    if stride < nbytes:
        raise GltfError(
            f"{what}: bufferView {view_index} byteStride {stride} is smaller than the "
            f"{nbytes}-byte element",
            path=doc.path,
        )
    end = byte_offset + stride * (count - 1) + nbytes if count else byte_offset
    if end > length:
        raise GltfError(
            f"{what} reads bytes {byte_offset}..{end} of bufferView {view_index}, "
            f"which has {length} bytes",
            path=doc.path,
        )
    if count == 0:
        return np.zeros((0, *shape), dtype)
    return strided(buf, start + byte_offset, count, stride, shape, strides, dtype).copy()


def _accessor_meta(doc: Document, index: int) -> tuple[dict, str, int, int]:
    """``(accessor, type, componentType, count)`` with each field checked."""
    acc = _item(doc, "accessors", index)
    atype, ctype, count = acc.get("type"), acc.get("componentType"), acc.get("count")
    if not isinstance(atype, str) or atype not in TYPE_SIZES:
        raise GltfError(f"accessor {index} has unknown type {atype!r}", path=doc.path)
    if isinstance(ctype, bool) or not isinstance(ctype, int) or ctype not in COMPONENT_DTYPES:
        raise GltfError(f"accessor {index} has unknown componentType {ctype!r}", path=doc.path)
    return acc, atype, ctype, _uint(count, f"accessor {index} count", doc)


def _apply_sparse(doc: Document, index: int, acc: dict, data: np.ndarray, layout, dtype) -> None:
    """Substitute ``accessor.sparse`` values into ``data`` (stored dtype, in place)."""
    sparse = acc["sparse"]
    what = f"accessor {index} sparse"
    ind = sparse.get("indices") if isinstance(sparse, dict) else None
    val = sparse.get("values") if isinstance(sparse, dict) else None
    if not isinstance(ind, dict) or not isinstance(val, dict):
        raise GltfError(f"{what} lacks indices/values objects", path=doc.path)
    n = _uint(sparse.get("count"), f"{what} count", doc)
    if n > len(data):
        raise GltfError(
            f"{what} count is {n}, more than the accessor's count {len(data)}", path=doc.path
        )
    ind_view, val_view = ind.get("bufferView"), val.get("bufferView")
    ind_type = ind.get("componentType")
    if isinstance(ind_type, bool) or ind_type not in SPARSE_INDEX_TYPES:
        raise GltfError(f"{what} indices have componentType {ind_type!r}", path=doc.path)
    itype = COMPONENT_DTYPES[ind_type]
    # Sparse bufferViews are tightly packed (the spec forbids byteStride on them).
    indices = _read_elements(
        doc,
        f"{what} indices",
        ind_view,
        ind.get("byteOffset", 0),
        n,
        (),
        (),
        itype.itemsize,
        itype,
        allow_stride=False,
    )
    shape, strides, nbytes = layout
    values = _read_elements(
        doc,
        f"{what} values",
        val_view,
        val.get("byteOffset", 0),
        n,
        shape,
        strides,
        nbytes,
        dtype,
        allow_stride=False,
    )
    if n and int(indices.max()) >= len(data):
        raise GltfError(
            f"{what} index {int(indices.max())} is out of range (count is {len(data)})",
            path=doc.path,
        )
    data[indices.astype(np.int64)] = values


def read_accessor(doc: Document, index: int) -> np.ndarray:
    """Decode accessor ``index`` (see the module docstring for dtypes, shapes and formulas).

    Raises :class:`GltfError` for a missing accessor/bufferView/buffer, unknown type or
    componentType, or bytes outside the bufferView ("accessor 7 reads bytes 0..4800 of
    bufferView 3, which has 4000 bytes").
    """
    acc, atype, ctype, count = _accessor_meta(doc, index)
    dtype = COMPONENT_DTYPES[ctype]
    layout = element_layout(atype, ctype)
    shape, strides, nbytes = layout
    view_index = acc.get("bufferView")
    # Before any allocation: the float64/int64 result against the decode budget (an accessor
    # with no bufferView is zeros of any declared count; each accessor is charged once).
    doc.budget.charge(count * TYPE_SIZES[atype] * 8, f"accessor {index} count {count}", key=index)
    if view_index is None:
        data = np.zeros((count, *shape), dtype)
    else:
        data = _read_elements(
            doc,
            f"accessor {index}",
            view_index,
            acc.get("byteOffset", 0),
            count,
            shape,
            strides,
            nbytes,
            dtype,
        )
    if acc.get("sparse") is not None:
        _apply_sparse(doc, index, acc, data, layout, dtype)

    if ctype == FLOAT:
        with np.errstate(invalid="ignore"):  # signalling NaNs in the file stay NaN, quietly
            out = data.astype(np.float64)
    elif acc.get("normalized", False):
        if ctype not in NORMALIZED_SCALE:
            raise GltfError(
                f"accessor {index} is normalized with componentType {ctype}, "
                "which the spec does not allow",
                path=doc.path,
            )
        out = np.maximum(data.astype(np.float64) / NORMALIZED_SCALE[ctype], -1.0)
    else:
        out = data.astype(np.int64)
    if atype == "SCALAR":
        return out.reshape(count)
    if atype in MATRIX_ORDER:
        # stored [k, column, row] -> math convention [k, row, column]
        return np.ascontiguousarray(out.transpose(0, 2, 1))
    return out


def read_finite(doc: Document, index: int, what: str) -> np.ndarray:
    """:func:`read_accessor` for data that must be finite (positions, weights, matrices,
    key times and values): a NaN or infinity is a GltfError naming the accessor, ``what``
    it is, and the first bad element (row index)."""
    data = read_accessor(doc, index)
    # min/max propagate NaN and keep +-inf: two flat passes settle the all-finite case
    if data.dtype.kind != "f" or not data.size:
        return data
    if np.isfinite(data.min()) and np.isfinite(data.max()):
        return data
    bad = ~np.isfinite(data.reshape(len(data), -1)).all(axis=1)
    first = int(np.flatnonzero(bad)[0])
    raise GltfError(
        f"accessor {index} ({what}) has {int(bad.sum())} NaN or infinite elements "
        f"(first: element {first})",
        path=doc.path,
    )


__all__ = [
    "ARRAY_BUFFER",
    "ELEMENT_ARRAY_BUFFER",
    "COMPONENT_DTYPES",
    "TYPE_SIZES",
    "MATRIX_ORDER",
    "NORMALIZED_SCALE",
    "SPARSE_INDEX_TYPES",
    "element_layout",
    "buffer_view_bytes",
    "read_accessor",
    "read_finite",
    "remove_accessors",
]

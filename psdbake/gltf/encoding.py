"""Typed arrays -> buffer bytes: :func:`add_accessor` writes a new accessor, dense or sparse.

The inverse of :func:`psdbake.gltf.accessors.read_accessor`, with the same tables and
element layout (spec 3.6.2.4 alignment, column padding of small matrices). Sparse storage
(spec 3.6.2.3) is chosen here: "auto" writes the indices of the non-zero elements and their
values without a base bufferView when that takes fewer bytes than the dense data; morph
target deltas touch a region of a mesh, so they are usually smaller sparse.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from psdbake.gltf.accessors import (
    ARRAY_BUFFER,
    COMPONENT_DTYPES,
    FLOAT,
    MATRIX_ORDER,
    NORMALIZED_SCALE,
    SPARSE_INDEX_TYPES,
    TARGETS,
    TYPE_SIZES,
    align4,
    element_layout,
    strided,
)
from psdbake.gltf.document import Document

SparseMode = Literal["never", "auto", "always"]


def _infer_type(shape: tuple[int, ...]) -> str:
    if len(shape) == 1:
        return "SCALAR"
    if len(shape) == 2 and 2 <= shape[1] <= 4:
        return f"VEC{shape[1]}"
    if len(shape) == 3 and shape[1] == shape[2] and 2 <= shape[1] <= 4:
        return f"MAT{shape[1]}"
    raise ValueError(f"cannot infer an accessor type from array shape {shape}")


def _expected_shape(accessor_type: str, count: int) -> tuple[int, ...]:
    if accessor_type == "SCALAR":
        return (count,)
    if accessor_type in MATRIX_ORDER:
        n = MATRIX_ORDER[accessor_type]
        return (count, n, n)
    return (count, TYPE_SIZES[accessor_type])


def _encode(data: np.ndarray, component_type: int, normalized: bool) -> np.ndarray:
    """Values in the stored component dtype (same shape). Raises ValueError when they don't fit.

    FLOAT: any real array, cast to float32, must be finite. Integer types: integer arrays
    must fit the type's range; with ``normalized`` a float array is quantized by the spec's
    inverse formulas ``c = round(f * scale)`` (f in [0, 1] unsigned, [-1, 1] signed).
    """
    dtype = COMPONENT_DTYPES[component_type]
    if component_type == FLOAT:
        if normalized:
            raise ValueError("FLOAT accessors cannot be normalized")
        if not (np.issubdtype(data.dtype, np.floating) or np.issubdtype(data.dtype, np.integer)):
            raise ValueError(f"FLOAT accessor needs a real array, got {data.dtype}")
        with np.errstate(over="ignore"):  # overflow becomes inf, reported just below
            out = data.astype(dtype, copy=False)  # read only: the bytes are copied out
        if not np.all(np.isfinite(out)):
            raise ValueError("FLOAT accessor data has NaN or values beyond float32 range")
        return out
    info = np.iinfo(dtype)
    if np.issubdtype(data.dtype, np.floating):
        if not normalized or component_type not in NORMALIZED_SCALE:
            raise ValueError(
                f"componentType {component_type} needs integer data (or normalized=True)"
            )
        lo = -1.0 if info.min < 0 else 0.0
        if data.size and (data.min() < lo or data.max() > 1.0 or not np.all(np.isfinite(data))):
            raise ValueError(f"normalized data must lie in [{lo:g}, 1]")
        return np.round(data * NORMALIZED_SCALE[component_type]).astype(dtype)
    if not (np.issubdtype(data.dtype, np.integer) or data.dtype == np.bool_):
        raise ValueError(f"componentType {component_type} needs integer data, got {data.dtype}")
    if normalized and component_type not in NORMALIZED_SCALE:
        raise ValueError(f"componentType {component_type} cannot be normalized")
    if data.size and (data.min() < info.min or data.max() > info.max):
        raise ValueError(
            f"values {data.min()}..{data.max()} do not fit componentType {component_type} "
            f"({info.min}..{info.max})"
        )
    return data.astype(dtype)


def _pack(stored: np.ndarray, shape, strides, nbytes: int, stride: int) -> bytearray:
    """Bytes of ``stored`` (count, *shape) laid out with element ``stride`` and column padding."""
    count = len(stored)
    out = bytearray(count * stride)  # zero padding between columns/elements
    if count:
        strided(out, 0, count, stride, shape, strides, stored.dtype)[...] = stored
    return out  # not bytes(out): that would copy it once more


def _append_view(
    doc: Document,
    data: bytes | bytearray,
    *,
    target: int | None = None,
    byte_stride: int | None = None,
) -> int:
    """Append ``data`` to buffer 0 at a 4-byte aligned offset as a new bufferView; its index."""
    if not doc.json.get("buffers"):
        doc.json["buffers"] = [{"byteLength": 0}]
        doc.buffers = [bytearray()]
    if not isinstance(doc.buffers[0], bytearray):
        doc.buffers[0] = bytearray(doc.buffers[0])
    buf = doc.buffers[0]
    buf.extend(b"\0" * (-len(buf) % 4))
    view: dict = {"buffer": 0, "byteOffset": len(buf), "byteLength": len(data)}
    buf.extend(data)
    doc.json["buffers"][0]["byteLength"] = len(buf)
    if byte_stride is not None:
        view["byteStride"] = byte_stride
    if target is not None:
        view["target"] = target
    views = doc.json.setdefault("bufferViews", [])
    views.append(view)
    return len(views) - 1


def add_accessor(
    doc: Document,
    array: np.ndarray,
    *,
    accessor_type: str | None = None,
    component_type: int = FLOAT,
    normalized: bool = False,
    target: int | None = None,
    min_max: bool = False,
    sparse: SparseMode = "never",
    name: str | None = None,
) -> int:
    """Append ``array`` as a new accessor (and its bufferViews); return the accessor index.

    ``array``: ``(count,)`` SCALAR, ``(count, n)`` VECn, ``(count, n, n)`` MATn in math
    convention (stored column-major); ``accessor_type`` is inferred from the shape when None.
    Data is encoded per :func:`_encode`. ``target``: ARRAY_BUFFER (34962) for vertex
    attributes, ELEMENT_ARRAY_BUFFER (34963) for indices; vertex attributes are tightly packed
    (no byteStride) unless an element is not a multiple of 4 bytes (e.g. VEC3 UNSIGNED_BYTE),
    where the spec's 4-byte vertex alignment forces a padded byteStride. ``min_max``: write
    per-component min/max of the stored values (required for POSITION and animation inputs;
    raw stored values for normalized types, as the spec says; after sparse substitution).

    ``sparse``: "never" writes dense data; "always" writes a sparse accessor without a base
    bufferView (indices of the non-zero elements, the smallest unsigned index type that
    fits); "auto" does that only when it takes fewer bytes. All-zero data with "auto" or
    "always" becomes an accessor with no bufferView and no sparse (the spec requires
    sparse.count >= 1; a missing bufferView means zeros).

    Raises ValueError for a shape, dtype or value range that does not fit (a caller bug).
    """
    return append_accessor(
        doc,
        encode_accessor(
            array,
            accessor_type=accessor_type,
            component_type=component_type,
            normalized=normalized,
            target=target,
            min_max=min_max,
            sparse=sparse,
            name=name,
        ),
    )


@dataclass(frozen=True)
class Encoded:
    """An accessor ready to append (:func:`encode_accessor`): its JSON fields but the
    bufferView references, and the bytes of its views. ``layout``: "dense" (one view,
    ``target`` and ``byte_stride`` its own), "sparse" (indices then values) or "zeros"."""

    layout: Literal["dense", "sparse", "zeros"]
    fields: dict
    views: tuple[bytes | bytearray, ...]
    target: int | None = None
    byte_stride: int | None = None
    sparse_count: int = 0
    index_type: int = 0
    name: str | None = None

    @property
    def nbytes(self) -> int:
        return sum(len(v) for v in self.views)


def encode_accessor(
    array: np.ndarray,
    *,
    accessor_type: str | None = None,
    component_type: int = FLOAT,
    normalized: bool = False,
    target: int | None = None,
    min_max: bool = False,
    sparse: SparseMode = "never",
    name: str | None = None,
) -> Encoded:
    """What :func:`add_accessor` appends, computed without a document (no shared state:
    threads may encode accessors in parallel and append them in order)."""
    data = np.asarray(array)
    accessor_type = _check_add(data, accessor_type, component_type, target, sparse)
    count = len(data)
    stored = _encode(data, component_type, normalized)
    if accessor_type in MATRIX_ORDER:
        stored = stored.transpose(0, 2, 1)  # math [k, row, col] -> stored [k, col, row]
    elif accessor_type == "SCALAR":
        stored = stored.reshape(count, 1)
    shape, strides, nbytes = element_layout(accessor_type, component_type)
    components = stored.reshape(count, -1)  # storage order, for min/max and zero tests

    nonzero = np.flatnonzero(nonzero_rows(components))
    dense_stride = nbytes if (target != ARRAY_BUFFER or nbytes % 4 == 0) else align4(nbytes)
    index_type = _sparse_index_type(sparse, nonzero, nbytes, count * dense_stride)
    fields: dict = {"componentType": component_type}
    if normalized:
        fields["normalized"] = True
    fields["count"] = count
    fields["type"] = accessor_type
    if min_max:
        # tolist() turns float32 into the exactly equal Python float, as the spec asks.
        fields["max"] = _column_extreme(components, np.max).tolist()
        fields["min"] = _column_extreme(components, np.min).tolist()
    if index_type is not None and len(nonzero):
        indices = nonzero.astype(COMPONENT_DTYPES[index_type]).tobytes()
        values = _pack(stored[nonzero], shape, strides, nbytes, nbytes)
        return Encoded(
            "sparse",
            fields,
            (indices, values),
            sparse_count=len(nonzero),
            index_type=index_type,
            name=name,
        )
    if index_type is None:
        data_bytes = _pack(stored, shape, strides, nbytes, dense_stride)
        return Encoded(
            "dense",
            fields,
            (data_bytes,),
            target=target,
            byte_stride=dense_stride if dense_stride != nbytes else None,
            name=name,
        )
    return Encoded("zeros", fields, (), name=name)  # no bufferView, no sparse: zeros


def append_accessor(doc: Document, encoded: Encoded) -> int:
    """Append an :class:`Encoded` accessor and its views to buffer 0; its index (the JSON
    :func:`add_accessor` writes, key for key)."""
    acc: dict = {}
    acc_sparse = None
    if encoded.layout == "sparse":
        ind_view = _append_view(doc, encoded.views[0])
        val_view = _append_view(doc, encoded.views[1])
        acc_sparse = {
            "count": encoded.sparse_count,
            "indices": {"bufferView": ind_view, "componentType": encoded.index_type},
            "values": {"bufferView": val_view},
        }
    elif encoded.layout == "dense":
        acc["bufferView"] = _append_view(
            doc, encoded.views[0], target=encoded.target, byte_stride=encoded.byte_stride
        )
    acc.update(encoded.fields)
    if acc_sparse is not None:
        acc["sparse"] = acc_sparse
    if encoded.name is not None:
        acc["name"] = encoded.name
    accessors = doc.json.setdefault("accessors", [])
    accessors.append(acc)
    return len(accessors) - 1


def _check_add(
    data: np.ndarray,
    accessor_type: str | None,
    component_type: int,
    target: int | None,
    sparse: str,
) -> str:
    """The accessor type (inferred from the shape when None); ValueError for arguments
    that do not fit (a caller bug)."""
    accessor_type = accessor_type or _infer_type(data.shape)
    if accessor_type not in TYPE_SIZES:
        raise ValueError(f"unknown accessor type {accessor_type!r}")
    if component_type not in COMPONENT_DTYPES:
        raise ValueError(f"unknown componentType {component_type!r}")
    if target is not None and target not in TARGETS:
        raise ValueError(f"unknown bufferView target {target!r}")
    if sparse not in ("never", "auto", "always"):
        raise ValueError(f"sparse must be 'never', 'auto' or 'always', not {sparse!r}")
    count = len(data) if data.ndim else 0
    if data.shape != _expected_shape(accessor_type, count) or count == 0:
        raise ValueError(
            f"{accessor_type} accessor needs shape {_expected_shape(accessor_type, max(count, 1))}"
            f" with count >= 1, got {data.shape}"
        )
    return accessor_type


def nonzero_rows(components: np.ndarray) -> np.ndarray:
    """(count,) bool: rows of (count, k) with any component != 0 (the values of
    ``np.any(c != 0, axis=1)``, one column at a time: a reduction over 3 elements per
    row is ~4x slower)."""
    rows = components[:, 0] != 0
    for j in range(1, components.shape[1]):
        rows |= components[:, j] != 0
    return rows


def _column_extreme(components: np.ndarray, fn: Callable[..., Any]) -> np.ndarray:
    """``fn(components, axis=0)`` (np.max or np.min) of (count, k), one column at a time
    (~10x faster for k = 3). An extreme is one number in any order except where it is a
    zero (+0.0 and -0.0 compare equal, and which one a reduction keeps depends on its
    order) or NaN (its payload): there the axis reduction itself decides."""
    out = np.array([fn(components[:, j]) for j in range(components.shape[1])], components.dtype)
    if out.dtype.kind == "f" and (np.any(out == 0) or np.any(np.isnan(out))):
        return np.asarray(fn(components, axis=0))
    return out


def _sparse_index_type(
    sparse: str, nonzero: np.ndarray, nbytes: int, dense_bytes: int
) -> int | None:
    """The sparse index componentType to write with, or None for dense storage: "always",
    or "auto" when indices (the smallest unsigned type that fits) plus values take fewer
    bytes than the dense data."""
    if sparse == "never":
        return None
    max_index = int(nonzero[-1]) if len(nonzero) else 0
    index_type = next(
        t for t in SPARSE_INDEX_TYPES if max_index <= np.iinfo(COMPONENT_DTYPES[t]).max
    )
    isize = COMPONENT_DTYPES[index_type].itemsize
    sparse_bytes = align4(len(nonzero) * isize) + len(nonzero) * nbytes
    return index_type if sparse == "always" or sparse_bytes < dense_bytes else None


__all__ = [
    "Encoded",
    "SparseMode",
    "add_accessor",
    "append_accessor",
    "encode_accessor",
    "nonzero_rows",
]

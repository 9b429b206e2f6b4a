"""Merge a document's buffers into the single binary blob that save() writes.

Two modes, both returning new ``buffers``/``bufferViews`` JSON lists (the input is not touched):

* **merge** (the default): every source buffer is copied whole, byte for byte, each starting at
  a multiple of ``ALIGN`` (8) inside the blob; ``bufferView.buffer`` becomes 0 and
  ``bufferView.byteOffset`` becomes ``start(buffer) + byteOffset``.
* **repack** (after bufferViews were removed, ``Document.repack``): only the byte range of each
  bufferView is copied, so bytes no view uses any more are dropped. Each view is placed at the
  next offset congruent to its old offset modulo ``ALIGN``, so every accessor keeps the
  alignment it had (accessor alignment depends on ``view.byteOffset + accessor.byteOffset``).

Because ALIGN is a multiple of every glTF component size (at most 4), both modes keep every
offset's alignment modulo 4 and 8 exactly as it was.
"""

from __future__ import annotations

from collections.abc import Sequence

from psdbake.errors import GltfError

ALIGN = 8


def _view_range(view: object, index: int, sizes: list[int], path) -> tuple[int, int, int]:
    """(buffer, start, end) of bufferView ``index``, checked against its buffer's size."""
    if not isinstance(view, dict):
        raise GltfError(f"bufferView {index} is not an object", path=path)
    buf, start, length = view.get("buffer"), view.get("byteOffset", 0), view.get("byteLength")
    for name, value in (("buffer", buf), ("byteOffset", start), ("byteLength", length)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise GltfError(
                f"bufferView {index} {name} is {value!r}, expected a non-negative integer",
                path=path,
            )
    assert isinstance(buf, int) and isinstance(start, int) and isinstance(length, int)
    if buf >= len(sizes):
        raise GltfError(f"bufferView {index} refers to missing buffer {buf}", path=path)
    end = start + length
    if end > sizes[buf]:
        raise GltfError(
            f"bufferView {index} spans bytes {start}..{end} of buffer {buf}, "
            f"which has {sizes[buf]} bytes",
            path=path,
        )
    return buf, start, end


def _set_offset(view: dict, offset: int) -> dict:
    """Copy of ``view`` on buffer 0 at ``offset``; an absent byteOffset stays absent if 0."""
    out = dict(view)
    out["buffer"] = 0
    if offset or "byteOffset" in view:
        out["byteOffset"] = offset
    return out


def pack(
    views_json: list[dict],
    buffers: Sequence[bytes | bytearray],
    *,
    repack: bool = False,
    path=None,
) -> tuple[list[dict], bytes]:
    """Return ``(new_bufferViews, blob)``: all data moved into one blob (see module doc).

    The caller builds the new buffer object (byteLength = len(blob)). ``path`` names the
    document in errors.
    """
    views, parts = pack_parts(views_json, buffers, repack=repack, path=path)
    return views, b"".join(parts)


def pack_parts(
    views_json: list[dict],
    buffers: Sequence[bytes | bytearray],
    *,
    repack: bool = False,
    path=None,
) -> tuple[list[dict], list[bytes | memoryview]]:
    """:func:`pack` without building the blob: the pieces that, written one after another,
    are the blob (zero-copy views of ``buffers`` and padding), so a writer can stream them.
    """
    sizes = [len(b) for b in buffers]
    if not isinstance(views_json, list):
        raise GltfError("bufferViews is not a list", path=path)
    parts: list[bytes | memoryview] = []
    cursor = 0
    new_views: list[dict] = []
    if not repack:
        starts = []
        for data in buffers:
            pad = -cursor % ALIGN
            parts.append(b"\0" * pad)
            starts.append(cursor + pad)
            parts.append(memoryview(data))
            cursor += pad + len(data)
        for i, view in enumerate(views_json):
            buf, start, _ = _view_range(view, i, sizes, path)
            new_views.append(_set_offset(view, starts[buf] + start))
    else:
        for i, view in enumerate(views_json):
            buf, start, end = _view_range(view, i, sizes, path)
            pad = (start - cursor) % ALIGN
            parts.append(b"\0" * pad)
            parts.append(memoryview(buffers[buf])[start:end])
            new_views.append(_set_offset(view, cursor + pad))
            cursor += pad + end - start
    return new_views, parts

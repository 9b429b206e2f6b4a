"""The glTF document model, lossless load and save of .gltf and .glb.

The model is the raw glTF JSON (``json.loads`` of the file, key order preserved) plus the
resolved bytes of every buffer. Untouched content therefore survives load/save by
construction. pygltflib is deliberately not used here: its ``save()`` drops
``asset.copyright``/``asset.extras``, rewrites ``asset.generator`` and adds default fields.

What save() rewrites, and nothing else:

* **Buffers.** All buffers are merged into one (``packing.pack``: each source buffer starts
  at a multiple of 8 bytes; ``bufferView.buffer``/``byteOffset`` rewritten). It is the GLB
  BIN chunk, or ``<stem>.<hash>.bin`` beside a ``.gltf`` (:func:`bin_name`: named by its
  content, so the previous .gltf keeps its own .bin until the new .gltf replaces it; the
  previous content-named .bin is removed after that). Buffer 0's other fields (name, extras,
  extensions) are kept; the other buffer objects disappear. When ``Document.repack`` is set
  (by ``accessors.remove_accessors``) only bytes that bufferViews still use are written.
* **Image URIs.** A relative image URI is rewritten relative to the output's folder so it
  still names the same file (images are not copied). ``data:`` URIs and absolute URIs are
  kept as they are. Images stored in bufferViews follow their bufferView.

JSON is written compactly (no spaces), UTF-8 without escaping (``ensure_ascii=False``), keys
in their loaded order: the same document always gives the same bytes. Writes are atomic: a
temporary file in the target folder is renamed over the target (for .gltf the .bin first),
as one :class:`~psdbake.files.Transaction` with the caller's other outputs.
The binary data is streamed: the file is written piece by piece from views of the buffers
(``packing.pack_parts``, ``container.glb_parts``), never joined into one copy in memory.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from urllib.parse import quote

import numpy as np

from psdbake.errors import GltfError
from psdbake.files import Transaction
from psdbake.gltf import uris
from psdbake.gltf.container import MAGIC, glb_parts, parse_glb
from psdbake.gltf.extensions import MESHOPT, check_required
from psdbake.gltf.packing import pack_parts
from psdbake.reading import Budget, check_inside, read_regular

_VERSION = re.compile(r"2\.\d+")


@dataclass
class Document:
    """A glTF asset: its JSON (the single source of truth) and its buffers' bytes.

    ``json``: the glTF JSON as read. ``buffers[i]``: bytes of ``json["buffers"][i]``, exactly
    ``byteLength`` long. ``path``: the file it was loaded from; relative URIs (images) are
    relative to its folder (None for a document built in memory: URIs are then written as
    they are). ``resources``: every file read (the .gltf/.glb, .bin files, images found on
    disk), for depfiles. ``repack``: set when bufferViews were removed, so save() writes only
    the bytes bufferViews still reference. ``decoded``: the compression extensions load()
    decoded (see :mod:`psdbake.gltf.compression`); the document no longer uses them.
    """

    json: dict
    buffers: list[bytearray] = field(default_factory=list)
    path: Path | None = None
    resources: list[Path] = field(default_factory=list)
    repack: bool = False
    decoded: list[str] = field(default_factory=list)
    #: what decoding this document may still allocate (:class:`psdbake.reading.Budget`);
    #: a document built in memory is psdbake's own: no limit
    budget: Budget = field(default_factory=Budget.unlimited, repr=False, compare=False)


# ---------------------------------------------------------------------------------- load


def _read(path: Path, what: str, doc_path: Path, budget: Budget, size: int | None = None) -> bytes:
    """A regular file's bytes, at most ``size`` (:func:`psdbake.reading.read_regular`)."""
    return read_regular(path, what, size=size, error=GltfError, path=doc_path, budget=budget)


def _parse_json(raw: bytes, path: Path, what: str) -> dict:
    """The glTF JSON object, checked to be a glTF 2.x asset."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise GltfError(f"{what} is not UTF-8 text (byte {exc.start})", path=path) from None
    text = text.removeprefix("\ufeff")  # a BOM is invalid glTF, but harmless to skip

    def _no_constants(name: str):
        raise ValueError(f"{name} is not valid JSON")

    try:
        gltf = json.loads(text, parse_constant=_no_constants)
    except json.JSONDecodeError as exc:
        raise GltfError(
            f"{what} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
            path=path,
        ) from None
    except (ValueError, RecursionError) as exc:
        raise GltfError(f"{what} is not valid JSON: {exc}", path=path) from None
    if not isinstance(gltf, dict):
        raise GltfError(f"not a glTF file: {what} is a JSON {type(gltf).__name__}", path=path)
    asset = gltf.get("asset")
    if not isinstance(asset, dict) or "version" not in asset:
        raise GltfError("not a glTF file: no asset.version", path=path)
    version = asset["version"]
    if not isinstance(version, str) or not _VERSION.fullmatch(version):
        raise GltfError(f"not a glTF 2.x file: asset.version is {version!r}", path=path)
    return gltf


def is_meshopt_fallback(buffer: object) -> bool:
    """A buffer that exists only as EXT_meshopt_compression's decode target (no bytes)."""
    ext = buffer.get("extensions", {}) if isinstance(buffer, dict) else {}
    return (
        isinstance(ext, dict)
        and isinstance(ext.get(MESHOPT), dict)
        and bool(ext[MESHOPT].get("fallback"))
    )


def _buffer_bytes(
    i: int, buf: object, bin_chunk: bytes | None, path: Path, resources: list[Path], budget: Budget
) -> bytearray:
    """Resolve buffer ``i``: GLB BIN chunk, data: URI or a file relative to ``path``, read
    inside the reading policy (:mod:`psdbake.reading`) and no further than byteLength."""
    length = buf.get("byteLength") if isinstance(buf, dict) else None
    if isinstance(length, bool) or not isinstance(length, int) or length < 0:
        raise GltfError(f"buffer {i} has no non-negative integer byteLength", path=path)
    assert isinstance(buf, dict)
    uri = buf.get("uri")
    if uri is None and is_meshopt_fallback(buf):
        return bytearray()  # no bytes in the file: compression.decode sizes and fills it
    if uri is None:
        if i != 0 or bin_chunk is None:
            where = "and the GLB has no BIN chunk" if i == 0 else "(only buffer 0 may use GLB BIN)"
            raise GltfError(f"buffer {i} has no uri {where}", path=path)
        data, source = bin_chunk, "the GLB BIN chunk"
    elif not isinstance(uri, str):
        raise GltfError(f"buffer {i} uri is not a string", path=path)
    elif uris.is_data_uri(uri):
        try:
            data = uris.decode_data_uri(uri)
        except ValueError as exc:
            raise GltfError(f"buffer {i}: {exc}", path=path) from None
        source = "its data: URI"
    elif uris.is_relative_reference(uri):
        try:
            file = uris.resolve(uri, path.parent)
        except ValueError as exc:
            raise GltfError(f"buffer {i}: {exc}; only relative paths are read", path=path) from None
        check_inside(file, path.parent, f"buffer {i} uri", error=GltfError, path=path)
        data = _read(file, f"buffer {i}", path, budget, size=length)
        resources.append(file)
        source = repr(str(file))
    else:
        raise GltfError(
            f"buffer {i} uri {uri[:60]!r} is neither a relative path nor a data: URI", path=path
        )
    if len(data) < length:
        raise GltfError(
            f"buffer {i}: byteLength is {length} but {source} has only {len(data)} bytes",
            path=path,
        )
    # The BIN chunk carries up to 3 bytes of padding; a .bin may be longer: keep byteLength.
    return bytearray(data[:length])


def load(path: str | PathLike[str]) -> Document:
    """Load a .gltf (external .bin files, data: URIs) or .glb file.

    The format is recognized by the GLB magic, so a misnamed file still loads. Draco and
    meshopt compression are decoded here (``Document.decoded`` says which). Raises
    :class:`GltfError` naming the file for unreadable, truncated or non-glTF input, for a
    missing or short buffer file, and for a required extension psdbake does not decode
    (:class:`~psdbake.gltf.extensions.UnsupportedExtensionError`). Missing images are not an
    error (they are not recorded in ``resources``).
    """
    path = Path(path)
    budget = Budget.from_policy(path, GltfError)
    data = _read(path, "glTF", path, budget)
    if data[:4] == MAGIC or path.suffix.lower() == ".glb":
        json_raw, bin_chunk = parse_glb(data, path)
        # Some exporters pad the JSON chunk with NULs instead of spaces: tolerate it on read.
        json_raw = json_raw.rstrip(b"\0")
        gltf = _parse_json(json_raw, path, "GLB JSON chunk")
    else:
        bin_chunk = None
        gltf = _parse_json(data, path, "file")
    from psdbake.gltf import compression  # it builds on Document

    check_required(gltf, path, compression.available())
    resources = [path]
    buffers_json = gltf.get("buffers", [])
    if not isinstance(buffers_json, list):
        raise GltfError("buffers is not a list", path=path)
    buffers = [
        _buffer_bytes(i, b, bin_chunk, path, resources, budget) for i, b in enumerate(buffers_json)
    ]
    resources += _image_files(gltf, path)
    doc = Document(json=gltf, buffers=buffers, path=path, resources=resources, budget=budget)
    doc.decoded = compression.decode(doc)
    return doc


def _image_files(gltf: dict, path: Path) -> list[Path]:
    """The image files a glTF names that exist, for depfiles: images are never opened (only
    stat'ed), so the reading policy's folder rule does not apply to them."""
    found = []
    for image in gltf.get("images", []) if isinstance(gltf.get("images"), list) else []:
        uri = image.get("uri") if isinstance(image, dict) else None
        if isinstance(uri, str) and uris.is_relative_reference(uri):
            try:
                file = uris.resolve(uri, path.parent)
            except ValueError:  # an encoded absolute path: not a relative reference
                continue
            if file.is_file():
                found.append(file)
    return found


# ---------------------------------------------------------------------------------- save


def _json_default(obj: object) -> object:
    # numpy scalars slip into JSON easily (min/max, counts); write them as plain numbers.
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _dump_json(gltf: dict, path: Path | None) -> bytes:
    try:
        text = json.dumps(
            gltf, ensure_ascii=False, separators=(",", ":"), allow_nan=False, default=_json_default
        )
    except (TypeError, ValueError) as exc:
        raise GltfError(f"cannot write the document JSON: {exc}", path=path) from None
    return text.encode("utf-8")


def _output_json(
    doc: Document, out_dir: Path | None, bin_uri: str | None
) -> tuple[dict, list[bytes | memoryview]]:
    """A rewritten shallow copy of ``doc.json`` for writing, and the pieces of the merged
    binary blob (``packing.pack_parts``: views of the buffers, not copies).

    Only the lists that change (buffers, bufferViews, images) are copied; doc.json is not
    touched. ``bin_uri`` None means GLB (buffer 0 without uri).
    """
    src = doc.json
    if len(src.get("buffers", [])) != len(doc.buffers):
        raise GltfError(
            f"document has {len(src.get('buffers', []))} buffers in its JSON but "
            f"{len(doc.buffers)} in memory",
            path=doc.path,
        )
    out = dict(src)
    views, parts = pack_parts(
        src.get("bufferViews", []), doc.buffers, repack=doc.repack, path=doc.path
    )
    size = sum(len(p) for p in parts)
    if "bufferViews" in src:
        out["bufferViews"] = views
    if src.get("buffers"):
        if size or views:
            first = src["buffers"][0]
            buffer: dict = {} if bin_uri is None or "uri" in first else {"uri": bin_uri}
            for key, value in first.items():
                if key == "uri":
                    if bin_uri is not None:
                        buffer["uri"] = bin_uri
                elif key == "byteLength":
                    buffer["byteLength"] = size
                else:
                    buffer[key] = value
            buffer.setdefault("byteLength", size)
            out["buffers"] = [buffer]
        else:
            del out["buffers"]  # nothing left to store
    if isinstance(src.get("images"), list):
        src_dir = doc.path.parent if doc.path is not None else None
        images = []
        for image in src["images"]:
            uri = image.get("uri") if isinstance(image, dict) else None
            if isinstance(uri, str):
                image = {**image, "uri": uris.rebase(uri, src_dir, out_dir)}
            images.append(image)
        out["images"] = images
    return out, parts


def to_glb_bytes(doc: Document) -> bytes:
    """The document as GLB bytes (image URIs stay relative to ``doc.path``'s folder)."""
    out_dir = doc.path.parent if doc.path is not None else None
    gltf, blob = _output_json(doc, out_dir, bin_uri=None)
    return b"".join(glb_parts(_dump_json(gltf, doc.path), blob if gltf.get("buffers") else None))


def _write_glb(doc: Document, path: Path, tx: Transaction) -> None:
    gltf, blob = _output_json(doc, path.parent, bin_uri=None)
    tx.stage(path, glb_parts(_dump_json(gltf, doc.path), blob if gltf.get("buffers") else None))


def bin_name(gltf_path: Path, digest: str) -> str:
    """The .bin of a .gltf output, named by its content: ``<stem>.<16 hex of sha256>.bin``.
    A new .bin never replaces the one the previous .gltf names, so a reader (or a process
    killed between the two renames) never sees a .gltf with a .bin it does not describe."""
    return f"{gltf_path.stem}.{digest[:16]}.bin"


def _old_bin(path: Path) -> Path | None:
    """The content-named .bin (:func:`bin_name`) the .gltf now at ``path`` names, if any."""
    try:
        if not path.is_file() or path.stat().st_size > 64 * 2**20:
            return None
        uri = json.loads(path.read_bytes()).get("buffers", [{}])[0].get("uri")
    except (OSError, ValueError, AttributeError, IndexError, TypeError):
        return None
    if not isinstance(uri, str) or not _BIN_NAME.fullmatch(uri):
        return None
    old = path.parent / uri
    return old if old.name.startswith(path.stem + ".") else None


_BIN_NAME = re.compile(r"[^/\\%]+\.[0-9a-f]{16}\.bin")


def _write_gltf(doc: Document, path: Path, tx: Transaction) -> None:
    gltf, blob = _output_json(doc, path.parent, bin_uri="")
    if gltf.get("buffers"):  # the .bin first, under its content's name, then the .gltf
        bin_path = tx.stage_named(
            path.parent, blob, lambda digest: bin_name(path, digest), error=GltfError
        )
        gltf["buffers"][0]["uri"] = quote(bin_path.name)
        # read at commit, under its lock: the .bin of the .gltf then in place goes
        tx.obsolete.append(lambda: _old_bin(path))
    tx.stage(path, _dump_json(gltf, doc.path), error=GltfError)


WRITERS: dict[str, Callable[[Document, Path, Transaction], None]] = {
    ".glb": _write_glb,
    ".gltf": _write_gltf,
}


def save(
    doc: Document, path: str | PathLike[str], *, transaction: Transaction | None = None
) -> None:
    """Write ``doc`` to ``path``, format chosen by extension (:data:`WRITERS`).

    See the module docstring for what is rewritten. ``doc`` is not modified. The files are
    staged in ``transaction`` (committed by its owner with the bake's other outputs), or in
    one of their own, committed here. Raises :class:`GltfError` for an unknown extension or
    a failed write.
    """
    path = Path(path)
    writer = WRITERS.get(path.suffix.lower())
    if writer is None:
        known = ", ".join(WRITERS)
        raise GltfError(f"cannot write {path.suffix or 'no extension'!r}: use {known}", path=path)
    if transaction is not None:
        writer(doc, path, transaction)
        return
    with Transaction(GltfError) as tx:
        writer(doc, path, tx)
        tx.commit()

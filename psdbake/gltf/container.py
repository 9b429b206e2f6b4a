"""GLB container: split a .glb into its JSON and BIN chunks, and build one.

Layout (glTF 2.0, "GLB File Format Specification"), all integers uint32 little-endian:

    header   magic 0x46546C67 ("glTF") | version (2) | length (whole file, bytes)
    chunk    chunkLength | chunkType | chunkData[chunkLength]
             chunk 0 is JSON (0x4E4F534A), padded with spaces (0x20) to 4 bytes;
             an optional chunk 1 is BIN (0x004E4942), padded with zeros to 4 bytes.

Chunks of other types are ignored on read, as the spec requires of loaders. Written by hand
(not pygltflib) so that every malformation gets one precise message naming the file.
"""

from __future__ import annotations

import struct
from os import PathLike

from psdbake.errors import GltfError

MAGIC = b"glTF"
VERSION = 2
HEADER_SIZE = 12
CHUNK_HEADER_SIZE = 8
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
_CHUNK_NAMES = {CHUNK_JSON: "JSON", CHUNK_BIN: "BIN"}


def _pad4(n: int) -> int:
    """Bytes of padding that bring ``n`` to a multiple of 4."""
    return -n % 4


def parse_glb(data: bytes, path: str | PathLike[str] | None = None) -> tuple[bytes, bytes | None]:
    """Return ``(json_chunk, bin_chunk_or_None)`` of a GLB file's bytes.

    The JSON chunk is returned with its padding (trailing spaces are valid JSON whitespace);
    the BIN chunk with its zero padding (the caller cuts it to ``buffers[0].byteLength``).
    Raises :class:`GltfError` naming ``path`` for a short file, wrong magic or version, a
    header length that disagrees with the file size, a chunk running past the end, a first
    chunk that is not JSON, or a second BIN chunk.
    """
    size = len(data)
    if size < HEADER_SIZE:
        raise GltfError(
            f"truncated GLB: {size} bytes, shorter than the {HEADER_SIZE}-byte header", path=path
        )
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != MAGIC:
        raise GltfError(f"not a GLB file: magic is {magic!r}, expected b'glTF'", path=path)
    if version != VERSION:
        raise GltfError(f"unsupported GLB version {version} (only 2 is supported)", path=path)
    if length > size:
        raise GltfError(f"truncated GLB: header says {length} bytes, file has {size}", path=path)
    if length < size:
        raise GltfError(
            f"GLB header says {length} bytes, but the file has {size} (trailing data)", path=path
        )

    json_chunk: bytes | None = None
    bin_chunk: bytes | None = None
    offset, index = HEADER_SIZE, 0
    # A loop over chunks (a handful per file), not over data.
    while offset < length:
        if length - offset < CHUNK_HEADER_SIZE:
            raise GltfError(
                f"truncated GLB: chunk {index} header at byte {offset} needs "
                f"{CHUNK_HEADER_SIZE} bytes, {length - offset} remain",
                path=path,
            )
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        start = offset + CHUNK_HEADER_SIZE
        name = _CHUNK_NAMES.get(chunk_type, f"0x{chunk_type:08X}")
        if start + chunk_length > length:
            raise GltfError(
                f"truncated GLB: chunk {index} ({name}) declares {chunk_length} bytes at byte "
                f"{start}, but only {length - start} remain",
                path=path,
            )
        body = data[start : start + chunk_length]
        if index == 0:
            if chunk_type != CHUNK_JSON:
                raise GltfError(f"GLB chunk 0 is {name}, expected JSON", path=path)
            json_chunk = body
        elif chunk_type == CHUNK_JSON:
            raise GltfError(f"GLB chunk {index} is a second JSON chunk", path=path)
        elif chunk_type == CHUNK_BIN:
            if bin_chunk is not None:
                raise GltfError(f"GLB chunk {index} is a second BIN chunk", path=path)
            bin_chunk = body
        # Unknown chunk types are skipped: the spec tells loaders to ignore them.
        offset = start + chunk_length
        index += 1

    if json_chunk is None:
        raise GltfError("GLB has no JSON chunk", path=path)
    return json_chunk, bin_chunk


def build_glb(json_bytes: bytes, bin_bytes: bytes | None) -> bytes:
    """GLB bytes from a JSON text (UTF-8) and an optional binary blob.

    JSON is padded with spaces and BIN with zeros to 4 bytes; the BIN chunk is omitted when
    ``bin_bytes`` is None (an empty blob still gets a zero-length chunk only if given as b"").
    """
    return b"".join(glb_parts(json_bytes, None if bin_bytes is None else [bin_bytes]))


def glb_parts(json_bytes: bytes, bin_parts: list | None) -> list:
    """:func:`build_glb` as pieces to write one after another; ``bin_parts`` are the pieces
    of the blob (bytes or memoryviews, not copied), or None for no BIN chunk."""
    json_body = json_bytes + b" " * _pad4(len(json_bytes))
    parts: list = [b"", struct.pack("<II", len(json_body), CHUNK_JSON), json_body]
    total = HEADER_SIZE + CHUNK_HEADER_SIZE + len(json_body)
    if bin_parts is not None:
        size = sum(len(p) for p in bin_parts)
        pad = _pad4(size)
        parts += [struct.pack("<II", size + pad, CHUNK_BIN), *bin_parts, b"\0" * pad]
        total += CHUNK_HEADER_SIZE + size + pad
    parts[0] = struct.pack("<4sII", MAGIC, VERSION, total)
    return parts

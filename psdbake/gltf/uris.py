"""URIs inside a glTF: data: URIs, relative file references, and rewriting them for a new folder.

glTF URIs are RFC 3986 URI references: a relative one is percent-encoded and resolved against
the folder of the .gltf/.glb; a ``data:`` URI carries base64 bytes inline.
"""

from __future__ import annotations

import base64
import binascii
import os
from pathlib import Path
from urllib.parse import quote, unquote, urlsplit


def is_data_uri(uri: str) -> bool:
    """True for an inline ``data:`` URI."""
    return uri[:5].lower() == "data:"


def is_relative_reference(uri: str) -> bool:
    """True for a relative file reference (no scheme such as data:, http:, file:)."""
    # A one-letter "scheme" is a Windows drive ("C:/x.bin"): treat as not relative either.
    return not urlsplit(uri).scheme and not uri.startswith(("/", "\\"))


def decode_data_uri(uri: str) -> bytes:
    """Bytes of a base64 ``data:`` URI. Raises ValueError for a non-base64 or garbled one."""
    header, sep, payload = uri.partition(",")
    if not sep:
        raise ValueError("data: URI has no ',' before its payload")
    if not header.lower().endswith(";base64"):
        raise ValueError("data: URI is not base64 (glTF requires ';base64')")
    try:
        return base64.b64decode(payload, validate=True)
    except binascii.Error as exc:
        raise ValueError(f"data: URI has invalid base64 ({exc})") from None


def resolve(uri: str, base_dir: Path) -> Path:
    """Filesystem path of a relative URI reference, resolved against ``base_dir``.

    The URI is percent-decoded first and checked after decoding: ``%2Ftmp%2Fx.bin`` is the
    absolute path ``/tmp/x.bin``, refused like ``/tmp/x.bin`` (ValueError), as is a NUL or a
    drive letter. Whether the result stays in ``base_dir`` (``../``) is the reading policy's
    question (:func:`psdbake.reading.check_inside`).
    """
    decoded = unquote(uri)
    if "\0" in decoded:
        raise ValueError(f"uri {uri[:60]!r} decodes to a path with a NUL byte")
    if decoded.startswith(("/", "\\")) or urlsplit(decoded).scheme or Path(decoded).is_absolute():
        raise ValueError(f"uri {uri[:60]!r} decodes to the absolute path {decoded[:60]!r}")
    return base_dir / decoded


def to_relative_uri(target: Path, out_dir: Path) -> str:
    """Percent-encoded URI reference to ``target`` from a file in ``out_dir``.

    Uses forward slashes on every platform; falls back to a file: URI when no relative path
    exists (different Windows drives).
    """
    try:
        rel = os.path.relpath(os.path.abspath(target), os.path.abspath(out_dir))
    except ValueError:
        return Path(os.path.abspath(target)).as_uri()
    return quote(Path(rel).as_posix(), safe="/")


def rebase(uri: str, src_dir: Path | None, out_dir: Path | None) -> str:
    """``uri`` (relative to ``src_dir``) rewritten so it still names the same file from ``out_dir``.

    Unchanged when it is not a relative reference, when either folder is unknown, or when both
    folders are the same (so the original spelling of the URI is kept byte for byte).
    """
    if src_dir is None or out_dir is None or not is_relative_reference(uri):
        return uri
    if os.path.abspath(src_dir) == os.path.abspath(out_dir):
        return uri
    try:
        return to_relative_uri(resolve(uri, src_dir), out_dir)
    except ValueError:  # an encoded absolute path: not a file psdbake reads, kept as written
        return uri

"""Writing files the way every psdbake output is written: atomically, with the user's umask.

One writer for the .glb/.gltf/.bin, sculpts, reports, depfiles and starter specs:

* the data goes to a temporary file beside ``path`` (same folder, so the rename cannot
  cross file systems), is flushed and fsynced, then renamed over ``path`` with
  ``os.replace``: a reader (or a build system) sees the old file or the new one, never half
  of one, and a failed or interrupted write leaves no output behind;
* the temporary file is created with ``os.open(..., 0o666)`` so the umask applies as for a
  file made by ``open()`` (``tempfile.mkstemp`` would leave it 0600);
* an ``OSError`` becomes one input error naming the file (exit 2), raised as ``error``
  (:class:`~psdbake.errors.GltfError` for glTF output, for instance).

Data is bytes, text (written as UTF-8 with ``\\n`` line ends), or an iterable of byte
pieces written one after another, so a large GLB is streamed from views of its buffers
without being joined in memory.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterable
from os import PathLike
from pathlib import Path

from psdbake.errors import InputError

Data = bytes | bytearray | memoryview | str | Iterable[bytes | bytearray | memoryview]


def atomic_write(
    path: str | PathLike[str], data: Data, *, error: type[InputError] = InputError
) -> Path:
    """Write ``data`` to ``path`` atomically (see the module docstring); returns ``path``."""
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise error(f"cannot write: the output folder does not exist ({str(folder)!r})", path=path)
    tmp = folder / f".{path.name}.{secrets.token_hex(6)}.tmp"
    pieces = [data.encode("utf-8")] if isinstance(data, str) else data
    if isinstance(pieces, bytes | bytearray | memoryview):
        pieces = [pieces]
    done = False
    try:
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
        with os.fdopen(os.open(tmp, flags, 0o666), "wb") as fh:
            for piece in pieces:
                fh.write(piece)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        done = True
    except OSError as exc:
        raise error(f"cannot write: {exc.strerror or exc}", path=path) from None
    finally:
        if not done:  # whatever stopped the write, no temporary file stays behind
            tmp.unlink(missing_ok=True)
    return path


__all__ = ["atomic_write"]

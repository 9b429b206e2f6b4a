"""Arrays moved out of memory into an unnamed temporary file, in the background.

The WPSD encoder keeps its exact field (float32, 1.7 GB on the 500k chain) for the
verification at the end of the bake; the stages in between (normal deltas of every
target) need the memory more. :class:`Spill` writes the arrays to a file on a background
thread, dropping each from memory once it is written, while the caller goes on; reading
them back (in order) waits for the writer. The file is unnamed (``TemporaryFile``): it is
gone when closed, whatever happens. If writing fails (no room), the arrays not written
stay in memory and are read from there: the values are the same either way.
"""

from __future__ import annotations

import tempfile
import threading
from collections.abc import Iterator

import numpy as np


class Spill:
    """``arrays`` (C-contiguous) written to a temporary file on a background thread."""

    def __init__(self, arrays: list[np.ndarray]) -> None:
        self._shapes = [(a.shape, a.dtype) for a in arrays]
        self._pending = list(arrays)  # the writer drops each once it is on file
        self._written = 0
        self._file = tempfile.TemporaryFile()
        self._writer = threading.Thread(target=self._write, name="psdbake-spill", daemon=True)
        self._writer.start()

    def _write(self) -> None:
        try:
            while self._pending:
                self._file.write(np.ascontiguousarray(self._pending[0]).data.cast("B"))
                self._pending.pop(0)
                self._written += 1
            self._file.flush()
        except OSError:  # no room: what is not written stays in memory
            pass

    def __iter__(self) -> Iterator[np.ndarray]:
        """The arrays in order (new arrays read from the file, or the ones kept)."""
        self._writer.join()
        self._file.seek(0)
        for i, (shape, dtype) in enumerate(self._shapes):
            if i >= self._written:
                yield self._pending[i - self._written]
                continue
            out = np.empty(shape, dtype=dtype)
            if self._file.readinto(out.data.cast("B")) != out.nbytes:
                raise OSError(f"a spilled array was cut short ({self._file.name})")
            yield out

    def close(self) -> None:
        self._writer.join()
        self._file.close()

"""Reading sculpt files safely: regular files only, headers checked before anything is
mapped, OBJ streamed line by line (:mod:`psdbake.bake.sculpts.formats` is the registry).

Memory: an OBJ costs 24 bytes per vertex (float64 x, y, z) and 8 bytes per face corner
plus 8 per face while it is read, then 16 bytes per polygon edge (48 per triangle); the
text is never held whole. A ``.npy`` is checked from its header (shape, dtype, the bytes it
declares against the file's size, the row count against the mesh) before it is mapped.
"""

from __future__ import annotations

import os
import stat
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psdbake.errors import SculptError
from psdbake.reading import read_regular, regular_size


@dataclass(frozen=True)
class SculptFile:
    """A sculpt as read: ``positions`` (V, 3) float64 and, for an OBJ with faces, its
    polygon ``edges`` (E, 2) int64 0-based (each polygon's boundary), else None."""

    path: Path
    positions: np.ndarray
    edges: np.ndarray | None


def regular(path: Path) -> int:
    """The size of sculpt ``path``, a regular file (a FIFO or a device is refused before it
    is opened: reading ``/dev/zero`` never ends)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise SculptError("no such file", path=path) from None
    except OSError as error:
        raise SculptError(f"cannot read ({error.strerror or error})", path=path) from None
    if stat.S_ISDIR(st.st_mode):
        raise SculptError("is a directory, not a file", path=path)
    return regular_size(path, "sculpt", error=SculptError, path=path)


def read_bytes(path: Path, size: int | None = None) -> bytes:
    regular(path)
    return read_regular(path, "sculpt", size=size, error=SculptError, path=path)


def npy_header(
    path: Path, max_vertices: int | None = None
) -> tuple[tuple[int, ...], np.dtype, bool, int]:
    """``(shape, dtype, fortran_order, data_offset)`` of a ``.npy`` file, read from its
    header alone and checked before anything is mapped or allocated: a real (V, 3) array
    (no objects, so nothing is unpickled), V at most ``max_vertices``, and the data the
    header declares present in the file (a 128-byte file saying (2^40, 3) is refused)."""
    size = regular(path)
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                read = np.lib.format._read_array_header  # type: ignore[attr-defined]
                shape, fortran, dtype = read(fh, version)
            offset = fh.tell()
    except (ValueError, OSError, EOFError, SyntaxError) as error:
        raise SculptError(f"not a readable .npy array ({error})", path=path) from None
    if dtype.hasobject or dtype.kind not in "fiu" or dtype.subdtype is not None:
        raise SculptError(f"expected a real (V, 3) array, got {dtype}", path=path)
    if len(shape) != 2 or shape[1] != 3:
        raise SculptError(f"expected shape (V, 3), got {shape}", path=path)
    if max_vertices is not None and shape[0] > max_vertices:
        raise SculptError(
            f"header says {shape[0]} vertices, more than the {max_vertices} a sculpt of this "
            "mesh may have",
            path=path,
        )
    need = offset + shape[0] * 3 * dtype.itemsize
    if need > size:
        raise SculptError(
            f"header says shape {shape} ({need:,} bytes), but the file has {size:,} bytes",
            path=path,
        )
    return shape, dtype, fortran, offset


#: an OBJ may have at most this many face corners per vertex the mesh has (a triangle mesh
#: has about 6; quads 4): more is not a sculpt of it, and is refused while reading
MAX_CORNERS_PER_VERTEX = 64


def _obj_edges(corners: np.ndarray, sizes: np.ndarray, count: int, path: Path) -> np.ndarray | None:
    """Boundary edges (E, 2) of the OBJ's polygons: ``corners`` every face's vertex indices
    as written (1-based, or negative: from the end of the ``count`` vertices), ``sizes`` the
    corners per face. Each corner's edge goes to the next corner of its face, the last back
    to the first: one vectorized pass."""
    if not corners.size:
        return None
    idx = np.where(corners > 0, corners - 1, count + corners)
    nxt = np.arange(1, len(idx) + 1, dtype=np.int64)
    ends = np.cumsum(sizes)
    nxt[ends - 1] = ends - sizes  # the last corner of each face closes it
    out = np.stack([idx, idx[nxt]], axis=1)
    if out.min() < 0 or out.max() >= count:
        raise SculptError(f"a face refers to a vertex past the {count} 'v' lines", path=path)
    return out


def read_obj(path: Path, max_vertices: int | None = None) -> SculptFile:
    """Stream an OBJ's ``v`` and ``f`` lines (the text is never held whole): 24 bytes per
    vertex (float64 x, y, z) and 8 bytes per face corner plus 8 per face while reading,
    then 16 bytes per edge (a triangle: 48). ``max_vertices``: more ``v`` lines than this
    (or more than :data:`MAX_CORNERS_PER_VERTEX` corners per vertex) is refused as soon as
    it is read."""
    regular(path)
    coords, corners, sizes = array("d"), array("q"), array("q")
    most_corners = None if max_vertices is None else MAX_CORNERS_PER_VERTEX * max_vertices + 64
    try:
        with open(path, "rb") as fh:
            for number, raw in enumerate(fh, start=1):
                head = raw[:2]
                if head not in (b"v ", b"v\t", b"f ", b"f\t"):
                    head = raw.lstrip()[:2]  # the rare indented line
                    if head not in (b"v ", b"v\t", b"f ", b"f\t"):
                        continue
                parts = raw.split()
                if head[:1] == b"f":
                    _obj_face(parts, corners, sizes, raw, path)
                    if most_corners is not None and len(corners) > most_corners:
                        raise SculptError(
                            f"line {number}: more face corners than a sculpt of a "
                            f"{max_vertices}-vertex mesh can have",
                            path=path,
                        )
                    continue
                xyz = parts[1:4]
                try:
                    coords.extend(float(x) for x in xyz)
                except ValueError:
                    del coords[len(coords) - len(coords) % 3 :]
                    line = raw.decode("utf-8", "replace").strip()
                    raise SculptError(f"line {number}: bad vertex {line!r}", path=path) from None
                if len(xyz) != 3:
                    line = raw.decode("utf-8", "replace").strip()
                    raise SculptError(f"line {number}: vertex needs x y z, got {line!r}", path=path)
                if max_vertices is not None and len(coords) > 3 * max_vertices:
                    raise SculptError(
                        f"line {number}: more 'v' lines than the {max_vertices} a sculpt of "
                        "this mesh may have",
                        path=path,
                    )
    except OSError as error:
        raise SculptError(f"cannot read ({error.strerror or error})", path=path) from None
    if not coords:
        raise SculptError("no vertices ('v' lines); is this an OBJ file?", path=path)
    positions = np.frombuffer(coords, dtype=np.float64).reshape(-1, 3).copy()
    del coords
    c = np.frombuffer(corners, dtype=np.int64)
    edges = _obj_edges(c, np.frombuffer(sizes, dtype=np.int64), len(positions), path)
    return SculptFile(path, positions, edges)


def _obj_face(parts: list[bytes], corners: array, sizes: array, raw: bytes, path: Path) -> None:
    """Append one ``f`` line's vertex indices (``v``, ``v/vt``, ``v//vn``, ``v/vt/vn``)."""
    try:
        idx = [int(corner.split(b"/")[0]) for corner in parts[1:]]
    except ValueError:
        face = raw.decode("utf-8", "replace").split()[1:]
        raise SculptError(f"bad face {' '.join(face)!r}", path=path) from None
    if idx:
        corners.extend(idx)
        sizes.append(len(idx))

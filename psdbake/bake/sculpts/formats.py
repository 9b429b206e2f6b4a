"""Vertex-position files: sculpts read back into psdbake, posed meshes written out.

A registry by file extension (lower-cased suffix):

========  ==========================================  ==========================================
suffix    read (``read_positions``)                   write (``write_posed``)
========  ==========================================  ==========================================
``.obj``  ``v`` lines in file order (extra columns     ``v`` (+ ``vt`` UVs, ``vn``) lines and
          such as vertex colours ignored; ``f``       1-based ``f`` faces, a ``#`` header
          faces give the edges for the vertex-order  naming the source
          check, ``read_sculpt``)
``.npy``  a real (V, 3) array (``allow_pickle`` off)   float32 (V, 3)
``.glb``  POSITION of the first mesh, primitives      a static mesh: POSITION (+ NORMAL) and
          concatenated (psdbake's vertex order)       uint16/uint32 triangle indices
``.gltf`` same as ``.glb`` (read only)
========  ==========================================  ==========================================

Vertex order is the contract: a sculpt must keep the vertex order of the file ``psdbake pose``
wrote (in Blender, import OBJ with "Keep Vertex Order"/split off; most sculpting tools keep
it). glTF positions are mesh-space POSITION values; the node transform is not applied.

Reading errors (missing or unreadable file, malformed line, wrong shape, wrong vertex count,
NaN or infinite values) raise :class:`~psdbake.errors.SculptError` naming the file; an
unsupported extension raises :class:`~psdbake.errors.InputError` listing the supported ones.
Writes are atomic (a temporary file in the target folder renamed over the target).
"""

from __future__ import annotations

import io
import mmap
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from psdbake.bake.sculpts.readers import SculptFile, npy_header, read_bytes, read_obj
from psdbake.bake.sculpts.suffixes import SUFFIXES, readable_suffixes, writable_suffixes
from psdbake.errors import InputError, PsdbakeError, SculptError
from psdbake.files import atomic_write
from psdbake.gltf.accessors import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, UNSIGNED_INT, UNSIGNED_SHORT
from psdbake.gltf.document import Document, to_glb_bytes
from psdbake.gltf.encoding import add_accessor

PathArg = str | PathLike[str]


@dataclass(frozen=True)
class MeshFormat:
    """One registered file format: what it is and how to read / write it."""

    suffix: str
    description: str
    reader: Callable[[Path], np.ndarray] | None
    writer: Callable[..., bytes] | None


# ----------------------------------------------------------------------------- readers
def _read_obj(path: Path) -> np.ndarray:
    return read_obj(path).positions


def _read_npy(path: Path, max_vertices: int | None = None) -> np.ndarray:
    shape, dtype, _, offset = npy_header(path, max_vertices)
    data = read_bytes(path, offset + shape[0] * 3 * dtype.itemsize)  # no trailing bytes
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as error:
        raise SculptError(f"not a readable .npy array ({error})", path=path) from None
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu":
        kind = getattr(array, "dtype", type(array))
        raise SculptError(f"expected a real (V, 3) array, got {kind}", path=path)
    if array.ndim != 2 or array.shape[1] != 3:
        raise SculptError(f"expected shape (V, 3), got {array.shape}", path=path)
    return array.astype(np.float64)


def _read_gltf(path: Path) -> np.ndarray:
    from psdbake.gltf.document import load
    from psdbake.rig.mesh import read_mesh

    try:
        doc = load(path)
        if not doc.json.get("meshes"):
            raise SculptError("has no meshes", path=path)
        return read_mesh(doc, 0).positions
    except SculptError:
        raise
    except PsdbakeError as error:
        raise SculptError(error.message, path=error.path or path) from error


# ----------------------------------------------------------------------------- writers
def _write_obj(
    positions: np.ndarray,
    triangles: np.ndarray,
    normals: np.ndarray | None,
    header: str,
    uvs: np.ndarray | None = None,
) -> bytes:
    """OBJ with one ``v`` (and ``vt``/``vn``) per vertex, so every index is the vertex's own:
    ``f a/a/a``. ``uvs`` are glTF TEXCOORD_0 (origin top left); OBJ's ``vt`` has its origin
    bottom left, so ``vt = (u, 1 - v)``."""
    out = io.StringIO()
    for line in header.splitlines() or [""]:
        out.write(f"# {line}\n".replace("# \n", "#\n"))
    out.write(f"# {len(positions)} vertices, {len(triangles)} triangles\n")
    np.savetxt(out, positions, fmt="v %.9g %.9g %.9g")
    if uvs is not None:
        np.savetxt(out, np.column_stack([uvs[:, 0], 1.0 - uvs[:, 1]]), fmt="vt %.7g %.7g")
    if normals is not None:
        np.savetxt(out, normals, fmt="vn %.6g %.6g %.6g")
    corner = {(False, False): "%d", (True, False): "%d/%d", (False, True): "%d//%d"}.get(
        (uvs is not None, normals is not None), "%d/%d/%d"
    )
    repeats = corner.count("%d")
    if len(triangles):
        np.savetxt(
            out, np.repeat(triangles + 1, repeats, axis=1), fmt="f " + " ".join([corner] * 3)
        )
    return out.getvalue().encode("utf-8")


def _write_npy(
    positions: np.ndarray,
    triangles: np.ndarray,
    normals: np.ndarray | None,
    header: str,
    uvs: np.ndarray | None = None,
) -> bytes:
    out = io.BytesIO()
    np.save(out, positions.astype(np.float32), allow_pickle=False)
    return out.getvalue()


def _write_glb(
    positions: np.ndarray,
    triangles: np.ndarray,
    normals: np.ndarray | None,
    header: str,
    uvs: np.ndarray | None = None,
) -> bytes:
    """A static one-mesh GLB through the same document writer as the bake."""
    from psdbake import __version__

    doc = Document(json={"asset": {"version": "2.0", "generator": f"psdbake {__version__}"}})
    attributes = {"POSITION": add_accessor(doc, positions, target=ARRAY_BUFFER, min_max=True)}
    if normals is not None:
        n = normals.astype(np.float64)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.divide(n, length, out=np.tile([0.0, 0.0, 1.0], (len(n), 1)), where=length > 0)
        attributes["NORMAL"] = add_accessor(doc, n, target=ARRAY_BUFFER)
    small = len(positions) < 65535
    indices = add_accessor(
        doc,
        triangles.reshape(-1),
        component_type=UNSIGNED_SHORT if small else UNSIGNED_INT,
        target=ELEMENT_ARRAY_BUFFER,
    )
    name = header.splitlines()[0] if header else "posed"
    primitive = {"attributes": attributes, "indices": indices, "mode": 4}
    doc.json.update(
        scene=0,
        scenes=[{"nodes": [0]}],
        nodes=[{"name": "posed", "mesh": 0}],
        meshes=[{"name": "posed", "primitives": [primitive], "extras": {"psdbake": name}}],
    )
    return to_glb_bytes(doc)


_READERS: dict[str, Callable[[Path], np.ndarray]] = {
    ".obj": _read_obj,
    ".npy": _read_npy,
    ".glb": _read_gltf,
    ".gltf": _read_gltf,
}
_WRITERS: dict[str, Callable[..., bytes]] = {
    ".obj": _write_obj,
    ".npy": _write_npy,
    ".glb": _write_glb,
}
#: the registry: every suffix of :data:`~psdbake.bake.sculpts.suffixes.SUFFIXES` with its codecs
FORMATS: dict[str, MeshFormat] = {
    suffix: MeshFormat(
        suffix, what, _READERS[suffix] if reads else None, _WRITERS[suffix] if writes else None
    )
    for suffix, (what, reads, writes) in SUFFIXES.items()
}


def _format(path: Path, write: bool) -> MeshFormat:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None or (fmt.writer if write else fmt.reader) is None:
        allowed = ", ".join(writable_suffixes() if write else readable_suffixes())
        verb = "write" if write else "read"
        shown = path.suffix or "(no extension)"
        raise InputError(f"cannot {verb} {shown} files; use one of {allowed}", path=path)
    return fmt


# ----------------------------------------------------------------------------- public API
def read_positions(path: PathArg, expected_vertices: int | None = None) -> np.ndarray:
    """Vertex positions (V, 3) float64 of a sculpt file, format by extension.

    ``expected_vertices``: the mesh's vertex count; a different count is a SculptError.
    """
    path = Path(path)
    fmt = _format(path, write=False)
    assert fmt.reader is not None
    return _checked(fmt.reader(path), path, expected_vertices)


def map_positions(
    path: PathArg, expected_vertices: int | None = None, *, max_vertices: int | None = None
) -> np.ndarray:
    """:func:`read_positions`, but a ``.npy`` file is memory-mapped and returned in its own
    float dtype (float32 or float64, read-only): nothing is copied, and a caller converting
    slices to float64 gets the same values ``read_positions`` gives. The header is checked
    first (:func:`npy_header`; at most ``max_vertices`` rows, data present in the file)."""
    path = Path(path)
    if path.suffix.lower() != ".npy":
        return read_positions(path, expected_vertices)
    npy_header(path, max_vertices)
    try:
        array = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError):
        array = None
    if not isinstance(array, np.ndarray) or array.dtype.kind != "f" or array.ndim != 2:
        return read_positions(path, expected_vertices)  # its errors, or integer conversion
    if array.shape[1] != 3:
        raise SculptError(f"expected shape (V, 3), got {array.shape}", path=path)
    return _checked(array, path, expected_vertices)


def release_pages(array: np.ndarray, start: int = 0, stop: int | None = None) -> None:
    """Drop rows ``start:stop`` of a memory-mapped sculpt (:func:`map_positions`) from this
    process's resident memory; anything else is left alone. The pages are clean and
    read-only, so ``MADV_DONTNEED`` only unmaps them: a later read faults the same bytes
    back from the page cache. The bake holds every sculpt to the end (32 x 6 MB at 500k
    vertices), but reads each one in a few passes."""
    mm = getattr(array, "_mmap", None)
    if mm is None or not hasattr(mmap, "MADV_DONTNEED") or array.ndim != 2:
        return
    if not array.flags.c_contiguous:
        return
    stop = len(array) if stop is None else min(stop, len(array))
    if stop <= start:
        return
    try:
        view = np.frombuffer(mm, dtype=np.uint8)
        origin = view.__array_interface__["data"][0]
        del view  # (an exported buffer would keep the mapping from closing)
        row = array.strides[0]
        first = array.__array_interface__["data"][0] - origin + start * row
        lo = first - first % mmap.PAGESIZE
        hi = min(-(-(first + (stop - start) * row) // mmap.PAGESIZE) * mmap.PAGESIZE, len(mm))
        if 0 <= lo < hi:
            mm.madvise(mmap.MADV_DONTNEED, lo, hi - lo)
    except (ValueError, OSError, BufferError):  # a closed map, or no madvise: keep them
        return


def _checked(positions: np.ndarray, path: Path, expected_vertices: int | None) -> np.ndarray:
    if expected_vertices is not None and len(positions) != expected_vertices:
        raise SculptError(
            f"has {len(positions)} vertices, the mesh has {expected_vertices} "
            "(was the vertex order or count changed?)",
            path=path,
        )
    _check_finite(positions, path)
    return positions


def read_sculpt(path: PathArg, *, max_vertices: int | None = None) -> SculptFile:
    """A sculpt file with what it says about topology (OBJ faces), format by extension;
    the vertex count is not checked here (see :mod:`psdbake.bake.sculpts.checks`), beyond
    ``max_vertices``: an OBJ with more ``v`` lines is refused while it is read."""
    path = Path(path)
    if path.suffix.lower() == ".obj":
        sculpt = read_obj(path, max_vertices)
        _check_finite(sculpt.positions, path)
        return sculpt
    return SculptFile(path, read_positions(path), None)


def _check_finite(positions: np.ndarray, path: Path) -> None:
    # min and max propagate NaN and keep +-inf: two flat passes settle the common case
    # (all finite) ten times faster than the per-row test (0.3 s for 32 x 500k sculpts)
    if not positions.size or (np.isfinite(positions.min()) and np.isfinite(positions.max())):
        return
    bad = ~np.isfinite(positions).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise SculptError(
            f"{int(bad.sum())} vertices are NaN or infinite (first: vertex {first})", path=path
        )


def write_posed(
    path: PathArg,
    positions: np.ndarray,
    triangles: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    header: str = "",
    uvs: np.ndarray | None = None,
) -> Path:
    """Write a posed mesh, format by extension (see the module table); returns the path.

    ``positions`` (V, 3); ``triangles`` (F, 3) 0-based into ``positions``; ``normals`` (V, 3)
    or None (OBJ and GLB store them, NPY ignores them); ``header``: text naming the source
    (OBJ comment lines, the GLB mesh's ``extras.psdbake``).
    """
    path = Path(path)
    fmt = _format(path, write=True)
    assert fmt.writer is not None
    positions = np.asarray(positions, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must be (V, 3), got {positions.shape}")
    if triangles.size and (triangles.min() < 0 or triangles.max() >= len(positions)):
        raise ValueError("triangle index out of range")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != positions.shape:
            raise ValueError(f"normals must be {positions.shape}, got {normals.shape}")
    if uvs is not None:
        uvs = np.asarray(uvs, dtype=np.float64)
        if uvs.shape != (len(positions), 2):
            raise ValueError(f"uvs must be ({len(positions)}, 2), got {uvs.shape}")
    data = fmt.writer(positions, triangles, normals, header, uvs)
    atomic_write(path, data)
    return path

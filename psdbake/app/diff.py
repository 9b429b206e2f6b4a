"""Semantic comparison of two glTF documents: what a viewer or engine would see, not bytes.

:func:`diff_documents` (``psdbake diff A B``) compares:

* **Accessor data through its users.** Every accessor reference (mesh attributes, indices,
  morph targets, skin inverse binds, EXT_mesh_gpu_instancing attributes; see
  :func:`psdbake.gltf.references.accessor_refs`) is decoded with
  :func:`~psdbake.gltf.accessors.read_accessor` and compared as an array. So sparse and
  dense encodings of the same values, different component types decoding to the same
  numbers, and any order of accessors/bufferViews in the file are equal.
* **Animations, sampled.** Channels are matched by (target node, path) and both are sampled
  with :func:`psdbake.rig.clips.sample_channel` at the union of both files' key times plus
  the midpoint of every interval between them (so LINEAR vs STEP between keys is seen,
  while the same curve stored with more or fewer keys is equal). Rotations are compared up
  to the sign of the quaternion (q and -q are the same rotation).
* **Images** by content (SHA-256 of the bytes, from a bufferView, a data: URI or a file
  relative to each document), so a URI rewritten for another output folder is equal.
* **Everything else** (nodes, skins' joint lists, materials, extras, extensions, asset...)
  structurally: objects by key (order ignored), lists by position, numbers within the
  tolerance (integers and floats alike), strings and booleans exactly. Lists of numbers are
  compared as arrays (one entry per list, with the worst element).

Ignored as layout only: ``buffers``, ``bufferViews``, ``accessors`` (seen through their
users; an accessor nobody references is not compared), accessor ``min``/``max``/
``byteOffset``/``componentType``, ``sparse``, sampler indices, image ``uri``/``bufferView``.

Tolerance: absolute, ``|a - b| <= tol`` on every number, :data:`DEFAULT_TOLERANCE` = 1e-6
(model units for positions; about 8 float32 ulps at 1.0, below one ulp for values above 8).
NaN equals NaN. ``ignore`` takes fnmatch patterns on the JSON-pointer paths of the report
(``/asset/generator``, ``/meshes/*/extras/psdbake/generator``) for members to skip.

The result (:class:`DiffResult`) lists each difference with its path, kind, a message, the
max absolute difference and where it occurs; ``to_json()`` is the ``--json`` document
(``psdbake_diff: 1``).
"""

from __future__ import annotations

import copy
import fnmatch
import hashlib
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from psdbake.app.option_defaults import DEFAULT_TOLERANCE
from psdbake.errors import GltfError, InputError
from psdbake.gltf import uris
from psdbake.gltf.accessors import buffer_view_bytes, read_accessor
from psdbake.gltf.document import Document, load
from psdbake.gltf.references import accessor_refs
from psdbake.rig.clips import Channel, read_clips, sample_channel

DIFF_VERSION = 1
#: top-level members that only describe the binary layout
LAYOUT_MEMBERS = ("buffers", "bufferViews", "accessors")


@dataclass
class Difference:
    """One difference. ``path``: JSON pointer in the documents (``/meshes/0/primitives/0/
    attributes/POSITION``; clips: ``/animations/0/channels/node 3 rotation``). ``kind``:
    ``value`` (numbers over the tolerance), ``shape``, ``missing`` (only in one file),
    ``type`` or ``text`` (strings/booleans/other exact values differ). ``max_abs``: the
    largest absolute difference (value kind), ``where``: its location (element index,
    or time and component for channels), ``count``/``total``: values over the tolerance
    out of those compared."""

    path: str
    kind: str
    message: str
    max_abs: float | None = None
    where: str | None = None
    count: int | None = None
    total: int | None = None


@dataclass
class DiffResult:
    """The comparison of ``a`` and ``b``: ``differences`` (empty when equal) and counts of
    what was compared (``arrays``, ``values`` in them, ``channels``, ``json_values``)."""

    a: str
    b: str
    tolerance: float
    differences: list[Difference] = field(default_factory=list)
    compared: dict[str, int] = field(
        default_factory=lambda: {
            "arrays": 0,
            "array_values": 0,
            "channels": 0,
            "channel_samples": 0,
            "images": 0,
            "json_values": 0,
        }
    )

    @property
    def equal(self) -> bool:
        return not self.differences

    def to_json(self) -> dict:
        """The ``--json`` document (format ``psdbake_diff: 1``)."""
        return {
            "psdbake_diff": DIFF_VERSION,
            "a": self.a,
            "b": self.b,
            "tolerance": self.tolerance,
            "equal": self.equal,
            "compared": dict(self.compared),
            "differences": [asdict(d) for d in self.differences],
        }

    def summary_lines(self, limit: int = 40) -> list[str]:
        """Readable lines: one per difference (at most ``limit``), then a total line."""
        lines = []
        for d in self.differences[:limit]:
            line = f"{d.path}: {d.message}"
            if d.max_abs is not None:
                line += f" (max abs diff {d.max_abs:.3g}"
                line += f" at {d.where}" if d.where else ""
                if d.count is not None and d.total is not None:
                    line += f"; {d.count} of {d.total} values over tolerance"
                line += ")"
            lines.append(line)
        if len(self.differences) > limit:
            lines.append(f"... and {len(self.differences) - limit} more differences")
        c = self.compared
        what = (
            f"{c['arrays']} arrays ({c['array_values']} values), {c['channels']} "
            f"channels ({c['channel_samples']} samples), {c['images']} images, "
            f"{c['json_values']} other JSON values"
        )
        if self.equal:
            lines.append(f"equal within {self.tolerance:g}: {what}")
        else:
            lines.append(
                f"{len(self.differences)} differences over tolerance "
                f"{self.tolerance:g}; compared {what}"
            )
        return lines


# ------------------------------------------------------------------------ normalized tree


@dataclass(frozen=True)
class _Array:
    """Decoded accessor data standing in for an accessor index."""

    data: np.ndarray


@dataclass(frozen=True)
class _Blob:
    """Image content (SHA-256) standing in for an image's uri or bufferView."""

    digest: str
    size: int


def _image_blob(doc: Document, image: dict, i: int) -> _Blob | str:
    """The image's bytes digest, or a description when they cannot be read."""
    data: bytes | None = None
    if isinstance(image.get("bufferView"), int):
        data = buffer_view_bytes(doc, image["bufferView"])
    elif isinstance(image.get("uri"), str):
        uri = image["uri"]
        if uris.is_data_uri(uri):
            try:
                data = uris.decode_data_uri(uri)
            except ValueError as exc:
                raise GltfError(f"image {i}: {exc}", path=doc.path) from None
        elif uris.is_relative_reference(uri) and doc.path is not None:
            file = uris.resolve(uri, doc.path.parent)
            try:
                data = file.read_bytes()
            except OSError:
                return f"missing file {file.resolve()}"
        else:
            return f"uri {uri}"
    if data is None:
        return "no data"
    return _Blob(hashlib.sha256(data).hexdigest(), len(data))


def _normalized(doc: Document) -> dict:
    """A copy of the JSON with layout removed and accessor indices replaced by their data."""
    tree = copy.deepcopy(doc.json)
    for anim in tree.get("animations", []) if isinstance(tree.get("animations"), list) else []:
        if isinstance(anim, dict):  # compared by sampling (see _Comparer.clips)
            anim.pop("samplers", None)
            anim.pop("channels", None)
    for container, key, _ in list(accessor_refs(tree)):
        index = container[key]
        if isinstance(index, int) and not isinstance(index, bool):
            container[key] = _Array(read_accessor(doc, index))
    for member in LAYOUT_MEMBERS:
        tree.pop(member, None)
    images = tree.get("images")
    if isinstance(images, list):
        for i, image in enumerate(images):
            if isinstance(image, dict):
                blob = _image_blob(doc, image, i)
                image.pop("uri", None)
                image.pop("bufferView", None)
                image["data"] = blob
    return tree


# ------------------------------------------------------------------------------ compare


class _Comparer:
    def __init__(self, result: DiffResult, ignore: Sequence[str]) -> None:
        self.result = result
        self.tol = result.tolerance
        self.ignore = list(ignore)

    def ignored(self, path: str) -> bool:
        return any(fnmatch.fnmatchcase(path, p) for p in self.ignore)

    def add(self, path: str, kind: str, message: str, **extra: Any) -> None:
        self.result.differences.append(Difference(path, kind, message, **extra))

    # ---------------------------------------------------------------- arrays

    def arrays(
        self, path: str, a: np.ndarray, b: np.ndarray, *, where_of=None, count_as: str = "arrays"
    ) -> None:
        """Compare two numeric arrays elementwise within the tolerance."""
        if count_as == "arrays":
            self.result.compared["arrays"] += 1
            self.result.compared["array_values"] += int(a.size)
        if a.shape != b.shape:
            self.add(path, "shape", f"shape {list(a.shape)} in A, {list(b.shape)} in B")
            return
        if a.size == 0:
            return
        fa, fb = a.astype(np.float64), b.astype(np.float64)
        both_nan = np.isnan(fa) & np.isnan(fb)
        with np.errstate(invalid="ignore"):
            diff = np.abs(fa - fb)
        diff = np.where(both_nan, 0.0, diff)
        diff = np.where(np.isnan(diff), np.inf, diff)  # NaN against a number
        over = diff > self.tol
        if not over.any():
            return
        flat = int(np.argmax(diff))
        loc = np.unravel_index(flat, a.shape)
        where = where_of(loc) if where_of else _location(loc)
        va, vb = fa[loc], fb[loc]
        self.add(
            path,
            "value",
            f"values differ (A {va:.9g}, B {vb:.9g} there)",
            max_abs=float(diff[loc]),
            where=where,
            count=int(over.sum()),
            total=int(a.size),
        )

    # ---------------------------------------------------------------- JSON

    def tree(self, path: str, a: object, b: object) -> None:
        """Structural comparison of two normalized JSON values."""
        if self.ignored(path):
            return
        if isinstance(a, _Array) and isinstance(b, _Array):
            self.arrays(path, a.data, b.data)
            return
        if isinstance(a, _Blob) or isinstance(b, _Blob):
            self.result.compared["images"] += 1
            if a != b:
                self.add(path, "text", f"image content differs ({_show(a)} vs {_show(b)})")
            return
        if isinstance(a, dict) and isinstance(b, dict):
            for key in list(a) + [k for k in b if k not in a]:
                sub = f"{path}/{_escape(str(key))}"
                if key not in b:
                    if not self.ignored(sub):
                        self.add(sub, "missing", f"only in A ({_show(a[key])})")
                elif key not in a:
                    if not self.ignored(sub):
                        self.add(sub, "missing", f"only in B ({_show(b[key])})")
                else:
                    self.tree(sub, a[key], b[key])
            return
        if isinstance(a, list) and isinstance(b, list):
            na, nb = _numeric_array(a), _numeric_array(b)
            if na is not None and nb is not None:
                self.result.compared["json_values"] += int(na.size)
                self.arrays(path, na, nb, count_as="json")
                return
            if len(a) != len(b):
                self.add(path, "shape", f"{len(a)} items in A, {len(b)} in B")
            for i, (x, y) in enumerate(zip(a, b, strict=False)):
                self.tree(f"{path}/{i}", x, y)
            return
        self.result.compared["json_values"] += 1
        if _is_number(a) and _is_number(b):
            fa, fb = float(a), float(b)  # type: ignore[arg-type]
            if math.isnan(fa) and math.isnan(fb):
                return
            d = abs(fa - fb)
            if not d <= self.tol:
                self.add(path, "value", f"A {a!r}, B {b!r}", max_abs=d)
            return
        if type(a) is not type(b):
            self.add(path, "type", f"A {_show(a)}, B {_show(b)}")
        elif a != b:
            self.add(path, "text", f"A {_show(a)}, B {_show(b)}")

    # ---------------------------------------------------------------- clips

    def clips(self, doc_a: Document, doc_b: Document) -> None:
        clips_a, clips_b = read_clips(doc_a), read_clips(doc_b)
        for ai, (ca, cb) in enumerate(zip(clips_a, clips_b, strict=False)):
            base = f"/animations/{ai}/channels"
            if self.ignored(base):
                continue
            ka, kb = _channels_by_key(ca.channels), _channels_by_key(cb.channels)
            for key in list(ka) + [k for k in kb if k not in ka]:
                node, target, n = key
                path = f"{base}/node {node} {target}" + (f" #{n}" if n else "")
                if self.ignored(path):
                    continue
                if key not in kb:
                    self.add(path, "missing", "channel only in A")
                elif key not in ka:
                    self.add(path, "missing", "channel only in B")
                else:
                    self.channel(path, ka[key], kb[key])
            if ca.notes != cb.notes:
                self.add(base, "text", f"skipped channels differ: {ca.notes} vs {cb.notes}")
        # a different number of animations is reported by the JSON comparison

    def channel(self, path: str, a: Channel, b: Channel) -> None:
        self.result.compared["channels"] += 1
        keys = np.union1d(a.input, b.input)
        mids = 0.5 * (keys[:-1] + keys[1:])
        times = np.union1d(keys, mids)
        va, vb = sample_channel(a, times), sample_channel(b, times)
        self.result.compared["channel_samples"] += int(times.size)
        if va.shape != vb.shape:
            self.add(path, "shape", f"{va.shape[1]} values per key in A, {vb.shape[1]} in B")
            return
        if a.path == "rotation":  # q and -q are the same rotation
            flip = np.sum(va * vb, axis=1) < 0
            vb = np.where(flip[:, None], -vb, vb)

        def where(loc: tuple) -> str:
            return f"t={times[loc[0]]:.6g}s, component {int(loc[1])}"

        self.arrays(path, va, vb, where_of=where, count_as="channel")


def _channels_by_key(channels: list[Channel]) -> dict[tuple[int, str, int], Channel]:
    out: dict[tuple[int, str, int], Channel] = {}
    for ch in channels:
        n = 0
        while (ch.node, ch.path, n) in out:  # duplicate targets (invalid, but keep them)
            n += 1
        out[(ch.node, ch.path, n)] = ch
    return out


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _numeric_array(x: list) -> np.ndarray | None:
    """A non-empty rectangular list (of lists) of numbers as a float array, else None."""
    if not x:
        return None
    stack: list[object] = list(x)
    while stack:
        item = stack.pop()
        if isinstance(item, list):
            stack.extend(item)
        elif not _is_number(item):
            return None
    try:
        arr = np.asarray(x, dtype=np.float64)
    except ValueError:  # ragged
        return None
    return arr


def _location(loc: tuple) -> str:
    """``element 12, component 2`` (2-D), ``element 3`` (1-D), ``index [i, j, k]``."""
    idx = [int(i) for i in loc]
    if len(idx) == 1:
        return f"element {idx[0]}"
    if len(idx) == 2:
        return f"element {idx[0]}, component {idx[1]}"
    return f"index {idx}"


def _escape(key: str) -> str:
    return key.replace("~", "~0").replace("/", "~1")


def _show(x: object, limit: int = 60) -> str:
    if isinstance(x, _Blob):
        text = f"{x.size} bytes sha256 {x.digest[:12]}"
    elif isinstance(x, _Array):
        text = f"array {list(x.data.shape)}"
    elif isinstance(x, dict):
        text = f"object with {', '.join(map(str, x)) or 'no members'}"
    elif isinstance(x, list):
        text = f"list of {len(x)}"
    else:
        text = repr(x)
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ----------------------------------------------------------------------------- entry


def diff_documents(
    a: Document,
    b: Document,
    *,
    tol: float = DEFAULT_TOLERANCE,
    ignore: Sequence[str] = (),
    names: tuple[str, str] | None = None,
) -> DiffResult:
    """Compare two loaded documents by meaning (see the module docstring)."""
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol >= 0):
        raise InputError(f"tolerance must be a finite number >= 0, got {tol!r}")
    label_a, label_b = names or (str(a.path), str(b.path))
    result = DiffResult(label_a, label_b, float(tol))
    comparer = _Comparer(result, ignore)
    comparer.tree("", _normalized(a), _normalized(b))
    comparer.clips(a, b)
    return result


def diff_files(
    a: str | Path, b: str | Path, *, tol: float = DEFAULT_TOLERANCE, ignore: Sequence[str] = ()
) -> DiffResult:
    """Load and compare two .gltf/.glb files (GltfError, exit 2, if one cannot be read)."""
    return diff_documents(load(a), load(b), tol=tol, ignore=ignore, names=(str(a), str(b)))

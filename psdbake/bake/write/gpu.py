"""``output.live: gpu``: what a vertex shader needs for exact live WPSD, in the file.

The block ``mesh.extras.psdbake.gpu`` (docs/drivers-format.md, "Exact WPSD on the GPU")
names four or five float32 accessors that nothing else in the file uses, so every loader ignores
them and plays the baked targets (the Khronos validator reports each as an unused object,
an info):

- ``vertex`` VEC2 x V: per vertex (the mesh's vertex order: primitives concatenated) its
  unique weight row u(i) (an integer stored as a float, exact below 2^24) and its bound
  limit b_i = max_k |L_i(x_k) d_ik| (model units; 0: no bound);
- ``positions`` VEC3 x (V K): d_ik, vertex-major (entry i K + j, j the stored examples:
  every example but the rest one, ``rest_index``, whose corrective is zero; K = N - 1),
  bind space, model units;
- ``normals`` VEC3 x (V K) (when the mesh has normals): the NORMAL delta of each example's
  corrective alone, as the bake's morph targets carry them;
- ``lengths`` SCALAR x (V K) (with ``length_factor``, below): each example's posed
  corrective length b_ik = |L_i(x_k) d_ik| (model units), vertex-major as ``positions``;
- ``rows`` VEC2 x (U L): per unique row its record of L = C + 1 + N^2 + 4 N float64
  numbers [w_u (C), sigma_u, A_u (N x N, row-major), b_u (N), h_u (N), width_u (N),
  mode_u (N)], each split as (float32 part, float32 rest): their sum is the float64 to ~1e-14
  relative. ``mode`` 0: radius h; 1: covers every pose (+inf); 2: covers none (-inf, the
  rest example); the falloff radii and widths are 0 when ``falloff`` is false.

With the bound on and a falloff, Gaussian rows (:data:`psdbake.psd.bound.BETWEEN_KERNELS`)
add ``between_factor`` F and ``between_share`` s: the limit at a pose is b_i (1 + (F - 1)
n_u(x)), n_u the row's between share (:func:`psdbake.psd.bound.between_share`: the
coverage's product fade with inner radius s h_uk and width (1 - s) h_uk, no rest share).
A block without them (or baked before them) keeps the plain b_i. With them the block
also carries ``length_factor`` G and ``length_floor`` R and the ``lengths`` accessor: deep
between the examples the limit follows the interpolant of the examples' posed lengths,
b_i(x) = B_i(x) + n_u min(max(G l_i(x), R b_i) - B_i(x), 0), B_i(x) the limit above and
l_i(x) = sum_k c_{u(i),k} b_ik (:func:`psdbake.psd.bound.between_limit`); a block with the
between fields but not these (baked before them) keeps B_i(x).

Each accessor's name (``psdbake_gpu_<mesh>_<key>``, :func:`accessor_names`, recorded in the
block's ``names``) is the reference, the recorded index a hint (:func:`gpu_accessor`;
gltf-transform renumbers accessors).
The examples are the drivers block's, in its order (rest included), and the controls are
its ``controls``: a runtime computes the per-control distances (C, N) as the drivers do,
then the (U, N) table of :mod:`psdbake.psd.wpsd.live`, then per vertex the sum.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from psdbake.errors import GltfError
from psdbake.gltf.accessors import read_accessor
from psdbake.gltf.document import Document
from psdbake.gltf.encoding import add_accessor
from psdbake.psd.falloff import DEFAULT_REST_SHARE
from psdbake.psd.wpsd.live import LiveTables

#: the gpu block's own format version (docs/drivers-format.md)
GPU_VERSION = 1
#: accessor names (readers check them: a tool that renumbered accessors is detected)
KEYS = ("vertex", "positions", "normals", "lengths", "rows")


def accessor_names(mesh: int, keys: list[str]) -> dict[str, str]:
    """The accessors' names, ``psdbake_gpu_<mesh>_<key>`` with the mesh's index at the
    bake: two baked meshes of one file (a body and a head) keep their data apart."""
    return {key: f"psdbake_gpu_{mesh}_{key}" for key in keys}


def row_records(tables: LiveTables) -> np.ndarray:
    """(U, L) float64: each row's record (see the module docstring)."""
    u, n, c = tables.shape
    radii = np.zeros((u, n)) if tables.radii is None else tables.radii
    widths = np.zeros((u, n)) if tables.widths is None else tables.widths
    mode = np.where(radii == np.inf, 1.0, np.where(radii == -np.inf, 2.0, 0.0))
    finite = np.isfinite(radii)
    return np.concatenate(
        [
            tables.rows,
            tables.sigma[:, None],
            tables.a.reshape(u, n * n),
            tables.b,
            np.where(finite, radii, 0.0),
            np.where(np.isfinite(widths), widths, 0.0),
            mode,
        ],
        axis=1,
    )


def split32(values: np.ndarray) -> np.ndarray:
    """(..., 2) float32: x ~ hi + lo with hi = float32(x), lo = float32(x - hi)."""
    hi = values.astype(np.float32)
    lo = (values - hi.astype(np.float64)).astype(np.float32)
    return np.stack([hi, lo], axis=-1)


def write_gpu(
    doc: Document,
    tables: LiveTables,
    correctives: np.ndarray,
    normals: np.ndarray | None,
    limit: np.ndarray | None,
    falloff: bool,
    rest_index: int | None = None,
    mesh_index: int = 0,
    lengths: np.ndarray | None = None,
) -> dict[str, Any]:
    """Append the accessors and return the block (``extras.psdbake.gpu``).

    ``correctives`` (N, V, 3) bind-space d_ik in the drivers' example order (rest
    included), ``normals`` (N, V, 3) their NORMAL deltas or None, ``limit`` (V,) the
    bound's b_i or None (bound off), ``falloff``: whether the tables carry one. The rest
    example's row (``rest_index``, all zeros) is not stored: K = N - 1 entries a vertex
    (K = N when its corrective is not zero, or there is none). ``mesh_index`` names the
    accessors (:func:`accessor_names`). ``lengths`` (N, V) the examples' posed lengths
    b_ik (rest included), stored with ``tables.lengths`` and a between bound only.
    """
    u, n, c = tables.shape
    v = tables.row_index.shape[0]
    rest = -1 if rest_index is None or np.any(correctives[rest_index]) else int(rest_index)
    follow = limit is not None and falloff and tables.between is not None
    follow = follow and tables.lengths is not None and lengths is not None
    if rest >= 0:
        correctives = np.delete(correctives, rest, axis=0)
        normals = None if normals is None else np.delete(normals, rest, axis=0)
        lengths = None if lengths is None else np.delete(lengths, rest, axis=0)
    vertex = np.stack(
        [tables.row_index.astype(np.float64), np.zeros(v) if limit is None else limit], axis=1
    )
    stored = {"normals": normals is not None, "lengths": follow}
    names = accessor_names(mesh_index, [k for k in KEYS if stored.get(k, True)])
    acc = {
        "vertex": add_accessor(doc, vertex.astype(np.float32), name=names["vertex"]),
        "positions": add_accessor(
            doc, _vertex_major(correctives), accessor_type="VEC3", name=names["positions"]
        ),
        "rows": add_accessor(doc, split32(row_records(tables)).reshape(-1, 2), name=names["rows"]),
    }
    if normals is not None:
        acc["normals"] = add_accessor(
            doc, _vertex_major(normals), accessor_type="VEC3", name=names["normals"]
        )
    if follow and lengths is not None:
        per = np.ascontiguousarray(np.asarray(lengths, dtype=np.float64).T.reshape(-1))
        acc["lengths"] = add_accessor(doc, per.astype(np.float32), name=names["lengths"])
    block: dict[str, Any] = {
        "version": GPU_VERSION,
        "example_count": n,
        "control_count": c,
        "row_count": u,
        "vertex_count": v,
        "rest_index": rest,
        "kernel": tables.kernel,
        "normalize": tables.normalize,
        "clamp": tables.clamp,
        "falloff": bool(falloff),
        "bound": limit is not None,
        "accessors": acc,
        "names": names,
    }
    if limit is not None and falloff and tables.between is not None:
        block["between_factor"], block["between_share"] = (float(x) for x in tables.between)
        if follow and tables.lengths is not None:
            block["length_factor"], block["length_floor"] = (float(x) for x in tables.lengths)
    if falloff:
        a, b, p = tables.rest_share  # the kernel's (psdbake.psd.falloff.KERNEL_FALLOFF)
        block["rest_share"] = [a, b]
        block["rest_power"] = p
    return block


def _rest_share(gpu: dict) -> tuple[float, float, float]:
    """The block's rest share (a, b, p); absent (no falloff): the library default."""
    if "rest_share" not in gpu:
        return DEFAULT_REST_SHARE
    a, b = (float(x) for x in gpu["rest_share"])
    return a, b, float(gpu["rest_power"])


def _between(doc: Document, gpu: dict) -> tuple[float, float] | None:
    """The block's (between_factor, between_share), checked; None when absent (the plain
    bound: a block baked before them, or a kernel without it)."""
    if "between_factor" not in gpu and "between_share" not in gpu:
        return None
    f, s = (_number(gpu.get(k)) for k in ("between_factor", "between_share"))
    if f is None or s is None or not (np.isfinite(f) and f >= 1.0 and 0.0 <= s < 1.0):
        raise GltfError(
            "extras.psdbake.gpu: between_factor must be a number >= 1 and between_share one "
            "in [0, 1), both or neither (got "
            f"{gpu.get('between_factor')!r}, {gpu.get('between_share')!r}); re-bake with "
            "output.live: gpu",
            path=doc.path,
        )
    if gpu.get("falloff") is not True or gpu.get("bound") is not True:
        raise GltfError(
            "extras.psdbake.gpu: between_factor needs falloff and bound true (the between "
            "share is measured on the falloff's radii); re-bake with output.live: gpu",
            path=doc.path,
        )
    return f, s


def _lengths(doc: Document, gpu: dict, between: tuple[float, float] | None) -> tuple | None:
    """The block's (length_factor, length_floor), checked; None when absent (the limit
    between the examples does not follow the posed lengths: a block baked before them)."""
    if "length_factor" not in gpu and "length_floor" not in gpu:
        return None
    g, r = (_number(gpu.get(k)) for k in ("length_factor", "length_floor"))
    if g is None or r is None or not (np.isfinite(g) and g > 0.0 and 0.0 <= r <= 1.0):
        raise GltfError(
            "extras.psdbake.gpu: length_factor must be a number > 0 and length_floor one "
            "in [0, 1], both or neither (got "
            f"{gpu.get('length_factor')!r}, {gpu.get('length_floor')!r}); re-bake with "
            "output.live: gpu",
            path=doc.path,
        )
    accessors = gpu.get("accessors")
    if between is None or not isinstance(accessors, dict) or "lengths" not in accessors:
        raise GltfError(
            "extras.psdbake.gpu: length_factor needs between_factor and a lengths accessor "
            "(the examples' posed lengths); re-bake with output.live: gpu",
            path=doc.path,
        )
    return g, r


def _number(value: Any) -> float | None:
    """``value`` as a float when it is a JSON number (not a bool), else None."""
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    return float(value) if ok else None


def _vertex_major(per_example: np.ndarray) -> np.ndarray:
    """(K, V, 3) -> (V K, 3) float32, entry i K + j = stored example j of vertex i."""
    d = np.asarray(per_example, dtype=np.float64)
    return np.ascontiguousarray(d.transpose(1, 0, 2).reshape(-1, 3), dtype=np.float32)


def _name(gpu: dict, key: str) -> str:
    names = gpu.get("names")
    name = names.get(key) if isinstance(names, dict) else None
    return name if isinstance(name, str) else f"psdbake_gpu_{key}"


def gpu_accessors(doc: Document, meta: Any) -> list[int]:
    """The accessors a previous bake's gpu block names, found by name (for the strip of a
    re-bake: a renumbered copy's hints may point at other data; every copy of a name goes)."""
    gpu = meta.get("gpu") if isinstance(meta, dict) else None
    if not isinstance(gpu, dict) or not isinstance(gpu.get("accessors"), dict):
        return []
    names = {_name(gpu, key) for key in gpu["accessors"]}
    return [i for i, a in enumerate(doc.json.get("accessors", [])) if a.get("name") in names]


def read_gpu(doc: Document, block: dict) -> tuple[LiveTables, np.ndarray, np.ndarray | None]:
    """The file's gpu block back: (tables as stored, positions (N, V, 3), limit (V,) or
    None), float64 from the stored float32 (the rows' part + rest). For tests and tools
    that evaluate the GPU path on the CPU (the limit at a pose:
    :func:`psdbake.psd.wpsd.live.vertex_limits`); the normals are read like the positions."""
    gpu = block["gpu"]
    n, c, u, v = (
        int(gpu[k]) for k in ("example_count", "control_count", "row_count", "vertex_count")
    )
    acc = {key: gpu_accessor(doc, gpu, key) for key in gpu["accessors"]}
    vertex = read_accessor(doc, acc["vertex"])
    pairs = read_accessor(doc, acc["rows"])
    rec = (pairs[:, 0] + pairs[:, 1]).reshape(u, -1)
    o = c + 1 + n * n
    mode = rec[:, o + 3 * n : o + 4 * n]
    radii = np.where(mode == 1, np.inf, np.where(mode == 2, -np.inf, rec[:, o + n : o + 2 * n]))
    falloff = bool(gpu["falloff"])
    tables = LiveTables(
        rows=rec[:, :c],
        sigma=rec[:, c],
        a=rec[:, c + 1 : o].reshape(u, n, n),
        b=rec[:, o : o + n],
        radii=radii if falloff else None,
        widths=rec[:, o + 2 * n : o + 3 * n] if falloff else None,
        row_index=np.rint(vertex[:, 0]).astype(np.int64),
        kernel=str(gpu["kernel"]),
        normalize=str(gpu["normalize"]),
        clamp=bool(gpu["clamp"]),
        rest_share=_rest_share(gpu),
        between=(between := _between(doc, gpu)),
        lengths=_lengths(doc, gpu, between),
    )
    positions = _per_example(read_accessor(doc, acc["positions"]), gpu)
    return tables, positions, vertex[:, 1] if gpu["bound"] else None


def _per_example(stored: np.ndarray, gpu: dict) -> np.ndarray:
    """(V K, 3) as stored -> (N, V, 3), the rest example's zeros put back."""
    n, v, rest = int(gpu["example_count"]), int(gpu["vertex_count"]), int(gpu.get("rest_index", -1))
    k = n - (rest >= 0)
    out = stored.reshape(v, k, 3).transpose(1, 0, 2)
    return np.insert(out, rest, 0.0, axis=0) if rest >= 0 else out


def read_gpu_lengths(doc: Document, block: dict) -> np.ndarray | None:
    """The gpu block's posed lengths b_ik (N, V) as stored (rest: 0), or None (absent)."""
    gpu = block["gpu"]
    if "lengths" not in gpu["accessors"]:
        return None
    stored = read_accessor(doc, gpu_accessor(doc, gpu, "lengths")).reshape(-1, 1)
    return _per_example(np.repeat(stored, 3, axis=1), gpu)[..., 0]


def read_gpu_normals(doc: Document, block: dict) -> np.ndarray | None:
    """The gpu block's NORMAL deltas (N, V, 3) as stored, or None (a mesh without normals)."""
    gpu = block["gpu"]
    if "normals" not in gpu["accessors"]:
        return None
    return _per_example(read_accessor(doc, gpu_accessor(doc, gpu, "normals")), gpu)


def gpu_accessor(doc: Document, gpu: dict, key: str) -> int:
    """The accessor of the block's ``key``: found by its name, the recorded index a hint (a
    tool that rewrote the file may have renumbered the accessors); :class:`GltfError`
    when no single accessor has the name (removed, or copied)."""
    name, hint = _name(gpu, key), gpu["accessors"][key]
    every = doc.json.get("accessors", [])
    if isinstance(hint, int) and 0 <= hint < len(every) and every[hint].get("name") == name:
        return hint
    found = [i for i, a in enumerate(every) if a.get("name") == name]
    if len(found) != 1:
        raise GltfError(
            f"extras.psdbake.gpu: {'several accessors are' if found else 'no accessor is'} "
            f"named {name} (another tool removed or copied psdbake's {key} data); re-bake "
            "with output.live: gpu",
            path=doc.path,
        )
    return found[0]

"""Who refers to which accessor and bufferView, and removing accessors with reindexing.

Accessor references known here (core glTF 2.0 plus one extension):
``meshes[].primitives[].attributes/indices/targets[]``, ``skins[].inverseBindMatrices``,
``animations[].samplers[].input/output`` and
``nodes[].extensions.EXT_mesh_gpu_instancing.attributes``. An extension not listed here that
stores accessor indices would not be reindexed.

BufferView references are found structurally: every integer ``"bufferView"`` member of any
object in the document (accessors, sparse indices/values, images, and extensions such as
KHR_draco_mesh_compression that use the same name), except inside ``extras`` (user data).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from psdbake.errors import GltfError

# (container, key, JSON pointer for messages); the container is a JSON dict or list, indexed by
# its key, so it is typed Any: mypy cannot tie the key type to the container type.
Ref = tuple[Any, str | int, str]


def accessor_refs(gltf: dict) -> Iterator[Ref]:
    """Every place that holds an accessor index, as (container, key, JSON pointer)."""
    for m, mesh in enumerate(gltf.get("meshes", [])):
        for p, prim in enumerate(mesh.get("primitives", [])):
            base = f"/meshes/{m}/primitives/{p}"
            for name in prim.get("attributes", {}):
                yield prim["attributes"], name, f"{base}/attributes/{name}"
            if "indices" in prim:
                yield prim, "indices", f"{base}/indices"
            for t, target in enumerate(prim.get("targets", [])):
                for name in target:
                    yield target, name, f"{base}/targets/{t}/{name}"
    for s, skin in enumerate(gltf.get("skins", [])):
        if "inverseBindMatrices" in skin:
            yield skin, "inverseBindMatrices", f"/skins/{s}/inverseBindMatrices"
    for a, anim in enumerate(gltf.get("animations", [])):
        for s, sampler in enumerate(anim.get("samplers", [])):
            for key in ("input", "output"):
                if key in sampler:
                    yield sampler, key, f"/animations/{a}/samplers/{s}/{key}"
    for n, node in enumerate(gltf.get("nodes", [])):
        inst = node.get("extensions", {}).get("EXT_mesh_gpu_instancing", {})
        for name in inst.get("attributes", {}):
            yield (
                inst["attributes"],
                name,
                (f"/nodes/{n}/extensions/EXT_mesh_gpu_instancing/attributes/{name}"),
            )


def buffer_view_refs(node: object, pointer: str = "") -> Iterator[Ref]:
    """Every integer ``"bufferView"`` member in the JSON tree below ``node`` (not in extras)."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "extras":
                continue
            if key == "bufferView" and isinstance(value, int):
                yield node, key, f"{pointer}/bufferView"
            elif isinstance(value, dict | list):
                yield from buffer_view_refs(value, f"{pointer}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            if isinstance(value, dict | list):
                yield from buffer_view_refs(value, f"{pointer}/{i}")


def _remap(refs: Iterable[Ref], removed: np.ndarray) -> None:
    """Rewrite every reference: new index = old index - number of removed indices below it."""
    for container, key, _ in refs:
        old = container[key]
        container[key] = old - int(np.searchsorted(removed, old))


def remove_accessors(doc, indices: Iterable[int]) -> None:
    """Delete accessors ``indices`` and the bufferViews only they used; reindex all references.

    Raises ValueError (a caller bug) for an index that does not exist or an accessor that is
    still referenced (the message gives the JSON pointer of the reference), before changing
    anything. When bufferViews are dropped, ``doc.repack`` is set so that save() writes only
    the bytes still in use.
    """
    gltf = doc.json
    accessors = gltf.get("accessors", [])
    removed = np.unique(np.fromiter(indices, dtype=np.int64))
    if removed.size == 0:
        return
    if removed[0] < 0 or removed[-1] >= len(accessors):
        raise ValueError(
            f"cannot remove accessor {int(removed[-1] if removed[0] >= 0 else removed[0])}: "
            f"the document has {len(accessors)}"
        )
    gone = set(removed.tolist())
    for container, key, pointer in accessor_refs(gltf):
        if container[key] in gone:
            raise ValueError(f"accessor {container[key]} is still used by {pointer}")

    candidates = {ref[0][ref[1]] for i in gone for ref in buffer_view_refs(accessors[i])}
    n_views = len(gltf.get("bufferViews", []))
    missing = sorted(v for v in candidates if not 0 <= v < n_views)
    if missing:
        raise GltfError(f"an accessor refers to missing bufferView {missing[0]}", path=doc.path)
    _remap(accessor_refs(gltf), removed)
    gltf["accessors"] = [a for i, a in enumerate(accessors) if i not in gone]
    if not gltf["accessors"]:
        del gltf["accessors"]

    refs = list(buffer_view_refs(gltf))
    used = {container[key] for container, key, _ in refs}
    dropped = np.array(sorted(candidates - used), dtype=np.int64)
    if dropped.size:
        views = gltf["bufferViews"]
        _remap(refs, dropped)
        drop = set(dropped.tolist())
        gltf["bufferViews"] = [v for i, v in enumerate(views) if i not in drop]
        if not gltf["bufferViews"]:
            del gltf["bufferViews"]
        doc.repack = True

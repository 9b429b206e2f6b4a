"""Helper joints into a glTF document, and exactly out again on a re-bake.

What :func:`write_helpers` adds (everything recorded in ``mesh.extras.psdbake.helpers``):

- one node per helper, ``{prefix}helper_{h}``, appended at the end of ``nodes``, a child of
  its parent joint, rest translation = its pivot (no rotation, unit scale);
- the helpers appended to the skin's ``joints``, with a new inverseBindMatrices accessor
  (``T(-pivot) IBM_parent`` for a helper; the old rows unchanged); the old accessor index
  is recorded;
- per primitive new ``JOINTS_n``/``WEIGHTS_n`` accessors: every vertex's influences, the
  parent weights reduced by what the helpers took, sorted by weight, float32 weights that
  sum to 1 (the residual rounding goes to the largest); as many sets of four as the widest
  vertex needs (helpers use free slots first). The original accessors stay in the file,
  unreferenced, so a strip restores them bit for bit;
- per baked clip a LINEAR ``translation``, ``rotation`` and ``scale`` channel per helper.

:func:`strip_helpers` undoes all of it: channels (and their samplers), attributes, skin
joints and inverse binds, nodes (references to later nodes renumbered), and the accessors
only the bake used.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from psdbake.gltf.accessors import ARRAY_BUFFER
from psdbake.gltf.document import Document
from psdbake.gltf.encoding import add_accessor
from psdbake.gltf.references import accessor_refs, remove_accessors

UNSIGNED_BYTE, UNSIGNED_SHORT = 5121, 5123


def add_helper_nodes(
    doc: Document, parents: Iterable[int], pivots: np.ndarray, prefix: str
) -> list[int]:
    """Append the helper nodes (children of the glTF nodes ``parents``); return their indices."""
    nodes = doc.json.setdefault("nodes", [])
    out = []
    for h, (parent, pivot) in enumerate(zip(parents, pivots, strict=True)):
        out.append(len(nodes))
        nodes.append({"name": f"{prefix}helper_{h}", "translation": [float(v) for v in pivot]})
        nodes[int(parent)].setdefault("children", []).append(out[-1])
    return out


def extend_skin(
    doc: Document,
    skin_index: int,
    inverse_binds: np.ndarray,
    helpers: list[int],
    helper_ibm: np.ndarray,
) -> dict:
    """Append the helpers to the skin with their inverse bind matrices; the undo record."""
    skin = doc.json["skins"][skin_index]
    record = {"joints_before": len(skin["joints"]), "ibm_before": skin.get("inverseBindMatrices")}
    ibm = np.concatenate([inverse_binds, helper_ibm]).astype(np.float32)
    skin["joints"] = [*skin["joints"], *helpers]
    skin["inverseBindMatrices"] = add_accessor(doc, ibm)
    record["ibm"] = skin["inverseBindMatrices"]
    return record


def influence_table(joints: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort each row's influences by weight (zeros last, joint 0), drop all-zero columns down
    to a multiple of four, normalize in float32 so each row sums to 1 within rounding.
    ``joints`` / ``weights`` (V, W) -> (V, 4n) int64, float32."""
    order = np.argsort(-weights, axis=1, kind="stable")
    w = np.take_along_axis(weights, order, axis=1)
    j = np.where(w > 0, np.take_along_axis(joints, order, axis=1), 0)
    width = max(4, -(-int((w > 0).sum(axis=1).max(initial=1)) // 4) * 4)
    if width > w.shape[1]:
        pad = width - w.shape[1]
        w, j = np.pad(w, ((0, 0), (0, pad))), np.pad(j, ((0, 0), (0, pad)))
    w, j = w[:, :width], j[:, :width]
    total = w.sum(axis=1, keepdims=True)
    w32 = (w / np.where(total > 0, total, 1.0)).astype(np.float32)
    # put the float32 rounding of the sum into the largest weight (the validator's 2e-7 rule)
    w32[:, 0] += (np.float32(1) - w32.sum(axis=1, dtype=np.float32)).astype(np.float32)
    return j.astype(np.int64), w32


def write_influences(
    doc: Document,
    mesh_index: int,
    ranges: list[tuple[int, int]],
    joints: np.ndarray,
    weights: np.ndarray,
    joint_count: int,
) -> list[dict]:
    """Replace every primitive's JOINTS_n/WEIGHTS_n; return per primitive the attributes it
    had before (name -> accessor) for the strip."""
    component = UNSIGNED_BYTE if joint_count <= 256 else UNSIGNED_SHORT
    dtype = np.uint8 if component == UNSIGNED_BYTE else np.uint16
    records = []
    for prim, (start, stop) in zip(
        doc.json["meshes"][mesh_index]["primitives"], ranges, strict=True
    ):
        attrs = prim["attributes"]
        before = {k: v for k, v in attrs.items() if k.startswith(("JOINTS_", "WEIGHTS_"))}
        for k in before:
            del attrs[k]
        for s in range(joints.shape[1] // 4):
            cols = slice(4 * s, 4 * s + 4)
            attrs[f"JOINTS_{s}"] = add_accessor(
                doc,
                joints[start:stop, cols].astype(dtype),
                component_type=component,
                target=ARRAY_BUFFER,
            )
            attrs[f"WEIGHTS_{s}"] = add_accessor(
                doc, weights[start:stop, cols], target=ARRAY_BUFFER
            )
        records.append(
            {"before": before, "after": [k for k in attrs if k.startswith(("JOINTS_", "WEIGHTS_"))]}
        )
    return records


def write_channels(
    doc: Document,
    animation: int,
    nodes: list[int],
    times: np.ndarray,
    translations: np.ndarray,
    rotations: np.ndarray,
    scales: np.ndarray,
) -> None:
    """LINEAR translation (T, K, 3), rotation (T, K, 4 xyzw) and scale (T, K) -> [s, s, s]
    channels for every helper."""
    anim = doc.json["animations"][animation]
    inp = add_accessor(doc, np.asarray(times, dtype=np.float32), min_max=True)
    for h, node in enumerate(nodes):
        for path, values in (
            ("translation", translations[:, h]),
            ("rotation", rotations[:, h]),
            ("scale", np.repeat(scales[:, h, None], 3, axis=1)),
        ):
            out = add_accessor(doc, np.asarray(values, dtype=np.float32))
            anim["samplers"].append({"input": inp, "interpolation": "LINEAR", "output": out})
            anim["channels"].append(
                {"sampler": len(anim["samplers"]) - 1, "target": {"node": node, "path": path}}
            )


# --------------------------------------------------------------------------- strip


def strip_helpers(doc: Document, mesh_index: int, record: dict) -> list[int]:
    """Undo :func:`write_helpers` given its record; return accessors that may now be unused."""
    helpers = [int(n) for n in record["nodes"]]
    dead = _strip_channels(doc, set(helpers))
    prims = doc.json["meshes"][mesh_index]["primitives"]
    for prim, prec in zip(prims, record["primitives"], strict=True):
        attrs = prim["attributes"]
        dead += [attrs.pop(k) for k in prec["after"] if k in attrs]
        attrs.update({k: int(v) for k, v in prec["before"].items()})
    skin = doc.json["skins"][int(record["skin"]["index"])]
    del skin["joints"][int(record["skin"]["joints_before"]) :]
    dead.append(skin.pop("inverseBindMatrices"))
    if record["skin"]["ibm_before"] is not None:
        skin["inverseBindMatrices"] = int(record["skin"]["ibm_before"])
    _remove_nodes(doc, helpers)
    return dead


def _strip_channels(doc: Document, nodes: set[int]) -> list[int]:
    dead: list[int] = []
    for anim in doc.json.get("animations", []):
        keep = [c for c in anim["channels"] if c.get("target", {}).get("node") not in nodes]
        gone = {c["sampler"] for c in anim["channels"]} - {c["sampler"] for c in keep}
        dead += [
            a for s in gone for a in (anim["samplers"][s]["input"], anim["samplers"][s]["output"])
        ]
        remap = np.cumsum([s not in gone for s in range(len(anim["samplers"]))]) - 1
        anim["samplers"] = [s for i, s in enumerate(anim["samplers"]) if i not in gone]
        for c in keep:
            c["sampler"] = int(remap[c["sampler"]])
        anim["channels"] = keep
    return dead


def _remove_nodes(doc: Document, removed: list[int]) -> None:
    """Delete nodes and renumber every node reference (scenes, children, skins, channels)."""
    gone = set(removed)
    nodes = doc.json["nodes"]
    remap = np.cumsum([i not in gone for i in range(len(nodes))]) - 1
    new = lambda i: int(remap[i])  # noqa: E731
    for node in nodes:
        if "children" in node:
            kept = [new(c) for c in node["children"] if c not in gone]
            if kept or len(kept) == len(node["children"]):
                node["children"] = kept
            else:  # the bake created this list
                del node["children"]
    doc.json["nodes"] = [n for i, n in enumerate(nodes) if i not in gone]
    for scene in doc.json.get("scenes", []):
        if "nodes" in scene:
            scene["nodes"] = [new(n) for n in scene["nodes"] if n not in gone]
    for skin in doc.json.get("skins", []):
        skin["joints"] = [new(j) for j in skin["joints"]]
        if "skeleton" in skin:
            skin["skeleton"] = new(skin["skeleton"])
    for anim in doc.json.get("animations", []):
        for c in anim["channels"]:
            if "node" in c.get("target", {}):
                c["target"]["node"] = new(c["target"]["node"])


def drop_unused(doc: Document, candidates: Iterable[int]) -> None:
    used = {container[key] for container, key, _ in accessor_refs(doc.json)}
    remove_accessors(doc, sorted(set(candidates) - used))


def strip_joints_bake(doc: Document, mesh_index: int, meta: object) -> int | None:
    """Take a whole ``joints`` bake out of the mesh (None: ``meta`` is not one); returns the
    number of helpers it had."""
    if not isinstance(meta, dict) or meta.get("encoding") != "joints":
        return None
    record = meta["helpers"]
    dead = strip_helpers(doc, mesh_index, record)
    mesh = doc.json["meshes"][mesh_index]
    del mesh["extras"]["psdbake"]
    if meta.get("created", {}).get("extras") and not mesh["extras"]:
        del mesh["extras"]
    drop_unused(doc, dead)
    return len(record["nodes"])

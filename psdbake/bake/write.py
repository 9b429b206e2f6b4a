"""Writing a bake into a glTF document, and taking a previous bake out of it.

Everything psdbake adds to a mesh is recorded in ``mesh.extras.psdbake`` (see
:mod:`psdbake.bake.metadata`): the targets it appended, the weights channels it created or
widened (with what :func:`psdbake.bake.drivers.narrow` needs to restore a widened one), and
which containers it created (``extras``, ``targetNames``, ``mesh.weights``). A re-bake first
calls :func:`strip_bake`, which returns the document to what it was before psdbake touched
it, then bakes again, so baking twice never duplicates anything.

glTF rules followed here: every primitive of a mesh gets the same targets in the same order;
a target's POSITION accessor has min/max; ``mesh.extras.targetNames``, ``mesh.weights`` and
each instancing ``node.weights`` stay as long as the target list; a ``weights`` channel's
output holds keyframes x targets values (x3 for CUBICSPLINE).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from psdbake.bake.drivers import ExistingChannel, MergedChannel, merge_weights, narrow
from psdbake.gltf.accessors import ARRAY_BUFFER, read_accessor
from psdbake.gltf.document import Document
from psdbake.gltf.encoding import add_accessor
from psdbake.gltf.references import accessor_refs, remove_accessors

META_KEY = "psdbake"


@dataclass(frozen=True)
class TargetData:
    """One new morph target over the whole mesh: name and attribute -> (V, 3) deltas."""

    name: str
    attributes: dict[str, np.ndarray]


def add_targets(
    doc: Document,
    mesh_index: int,
    primitive_ranges: list[tuple[int, int]],
    targets: list[TargetData],
    *,
    sparse: str = "auto",
) -> int:
    """Append ``targets`` to every primitive of the mesh; return the first new target index.

    A primitive gets only the attributes it has (NORMAL / TANGENT deltas where the primitive
    has NORMAL / TANGENT); POSITION always, with min/max. Zero deltas become accessors with
    no bufferView (the spec's zeros), non-zero ones sparse where that is smaller.
    """
    mesh = doc.json["meshes"][mesh_index]
    prims = mesh["primitives"]
    first = len(prims[0].get("targets", []))
    for prim, (start, stop) in zip(prims, primitive_ranges, strict=True):
        prim_targets = prim.setdefault("targets", [])
        for target in targets:
            entry: dict[str, int] = {}
            for attr, delta in target.attributes.items():
                if attr != "POSITION" and attr not in prim["attributes"]:
                    continue
                entry[attr] = add_accessor(
                    doc,
                    np.asarray(delta[start:stop], dtype=np.float32),
                    target=ARRAY_BUFFER,
                    min_max=attr == "POSITION",
                    sparse=sparse,
                )
            prim_targets.append(entry)
    return first


def extend_target_lists(
    doc: Document,
    mesh_index: int,
    nodes: Iterable[int],
    old_names: list[str],
    new_names: list[str],
) -> dict[str, bool]:
    """Extend targetNames, mesh.weights and node.weights with the new targets (weight 0).

    Returns which of those containers this call created (so a strip can delete them).
    """
    mesh = doc.json["meshes"][mesh_index]
    created = {"extras": "extras" not in mesh}
    extras = mesh.setdefault("extras", {})
    created["targetNames"] = "targetNames" not in extras
    extras["targetNames"] = [*extras.get("targetNames", old_names), *new_names]
    created["weights"] = "weights" not in mesh
    mesh["weights"] = [*mesh.get("weights", [0.0] * len(old_names)), *[0.0] * len(new_names)]
    for n in nodes:
        node = doc.json["nodes"][n]
        if "weights" in node:
            node["weights"] = [*node["weights"], *[0.0] * len(new_names)]
    return created


# --------------------------------------------------------------------------- channels


def find_weights_channel(doc: Document, animation: int, node: int) -> int | None:
    """Index of the animation's channel that targets ``node``'s weights, if any."""
    for c, channel in enumerate(doc.json["animations"][animation].get("channels", [])):
        target = channel.get("target", {})
        if target.get("node") == node and target.get("path") == "weights":
            return c
    return None


def read_channel(doc: Document, animation: int, channel: int) -> ExistingChannel:
    """The stored keys of a weights channel, shaped per its interpolation."""
    anim = doc.json["animations"][animation]
    sampler = anim["samplers"][anim["channels"][channel]["sampler"]]
    times = np.asarray(read_accessor(doc, sampler["input"]), dtype=np.float32)
    flat = np.asarray(read_accessor(doc, sampler["output"]), dtype=np.float32).reshape(-1)
    interp = sampler.get("interpolation", "LINEAR")
    per_key = 3 if interp == "CUBICSPLINE" else 1
    width = flat.size // (len(times) * per_key)
    shape = (len(times), 3, width) if per_key == 3 else (len(times), width)
    return ExistingChannel(times, flat.reshape(shape), interp)


def _sampler_users(anim: dict, sampler: int) -> int:
    return sum(1 for ch in anim.get("channels", []) if ch.get("sampler") == sampler)


def write_channel(
    doc: Document,
    animation: int,
    node: int,
    times: np.ndarray,
    values: np.ndarray,
    interpolation: str,
    channel: int | None,
) -> list[int]:
    """Store a weights channel for ``node`` (new, or replacing ``channel``'s sampler data).

    Returns the accessors the channel used before, for the caller to drop once unused.
    """
    anim = doc.json["animations"][animation]
    inp = add_accessor(doc, np.asarray(times, dtype=np.float32), min_max=True)
    out = add_accessor(doc, np.asarray(values, dtype=np.float32).reshape(-1))
    sampler = {"input": inp, "interpolation": interpolation, "output": out}
    if channel is None:
        anim["samplers"].append(sampler)
        anim["channels"].append(
            {"sampler": len(anim["samplers"]) - 1, "target": {"node": node, "path": "weights"}}
        )
        return []
    ch = anim["channels"][channel]
    old = anim["samplers"][ch["sampler"]]
    previous = [old["input"], old["output"]]
    if _sampler_users(anim, ch["sampler"]) == 1:
        # Keep the sampler object (and any extras on it); only its data changes, and an
        # implicit LINEAR stays implicit so that a strip restores the JSON as it was.
        old["input"], old["output"] = inp, out
        if interpolation != old.get("interpolation", "LINEAR"):
            old["interpolation"] = interpolation
    else:
        anim["samplers"].append(sampler)
        ch["sampler"] = len(anim["samplers"]) - 1
    return previous


def widen_channel(
    doc: Document,
    animation: int,
    node: int,
    new_times: np.ndarray,
    new_values: np.ndarray,
    n_existing: int,
    default_existing: np.ndarray,
) -> tuple[dict, list[int]]:
    """Merge new driver curves into ``node``'s weights channel of ``animation``.

    Returns (the metadata record that lets a strip undo it, accessors now maybe unused).
    """
    channel = find_weights_channel(doc, animation, node)
    existing = read_channel(doc, animation, channel) if channel is not None else None
    merged = merge_weights(existing, new_times, new_values, n_existing, default_existing)
    previous = write_channel(
        doc, animation, node, merged.times, merged.values, merged.interpolation, channel
    )
    record = {
        "animation": animation,
        "node": node,
        "created": existing is None,
        "targets_before": n_existing,
    }
    if existing is not None:
        record["original_interpolation"] = merged.original_interpolation
        record["original_keys"] = [int(k) for k in merged.original_keys]
    return record, previous


def drop_unused_accessors(doc: Document, candidates: Iterable[int]) -> None:
    """Remove those of ``candidates`` that nothing references any more."""
    used = {container[key] for container, key, _ in accessor_refs(doc.json)}
    remove_accessors(doc, sorted(set(candidates) - used))


# --------------------------------------------------------------------------- strip


def strip_bake(doc: Document, mesh_index: int) -> int:
    """Take a previous psdbake bake out of the mesh; return how many targets it had (0: none).

    Restores widened channels with :func:`~psdbake.bake.drivers.narrow`, deletes created
    channels, removes psdbake's targets from every primitive and from targetNames /
    mesh.weights / node.weights, and deletes the containers psdbake created.
    """
    mesh = doc.json["meshes"][mesh_index]
    extras = mesh.get("extras")
    meta = extras.get(META_KEY) if isinstance(extras, dict) else None
    if not isinstance(meta, dict) or "targets" not in meta:
        return 0
    first, count = int(meta["targets"]["first"]), int(meta["targets"]["count"])
    dead: list[int] = []
    for record in sorted(meta.get("channels", []), key=lambda r: -r["animation"]):
        dead += _restore_channel(doc, record, first)
    for prim in mesh["primitives"]:
        removed = prim["targets"][first : first + count]
        del prim["targets"][first : first + count]
        dead += [acc for target in removed for acc in target.values()]
        if not prim["targets"]:
            del prim["targets"]
    created = meta.get("created", {})
    extras = mesh["extras"]
    del extras[META_KEY]
    if created.get("targetNames"):
        extras.pop("targetNames", None)
    elif "targetNames" in extras:
        del extras["targetNames"][first : first + count]
    if created.get("weights"):
        mesh.pop("weights", None)
    elif "weights" in mesh:
        del mesh["weights"][first : first + count]
    if created.get("extras") and not extras:
        del mesh["extras"]
    for n in meta.get("nodes", []):
        node = doc.json["nodes"][n]
        if "weights" in node:
            del node["weights"][first : first + count]
    drop_unused_accessors(doc, dead)
    return count


def _restore_channel(doc: Document, record: dict, first: int) -> list[int]:
    a, node = int(record["animation"]), int(record["node"])
    channel = find_weights_channel(doc, a, node)
    if channel is None:
        return []
    anim = doc.json["animations"][a]
    if record.get("created"):
        s = anim["channels"][channel]["sampler"]
        sampler = anim["samplers"][s]
        del anim["channels"][channel]
        if _sampler_users(anim, s) == 0:
            del anim["samplers"][s]
            for ch in anim["channels"]:
                if ch["sampler"] > s:
                    ch["sampler"] -= 1
        return [sampler["input"], sampler["output"]]
    stored = read_channel(doc, a, channel)
    merged = MergedChannel(
        stored.times,
        stored.values,
        stored.interpolation,
        np.asarray(record["original_keys"], dtype=np.int64),
        int(record["targets_before"]),
        record["original_interpolation"],
    )
    original = narrow(merged)
    assert original is not None
    return write_channel(
        doc, a, node, original.times, original.values, original.interpolation, channel
    )

"""Writing a bake into a glTF document, and taking a previous bake out of it.

Everything psdbake adds to a mesh is recorded in ``mesh.extras.psdbake`` (see
:mod:`psdbake.bake.write.metadata`): the targets it appended, the weights channels it created or
widened (with what :func:`psdbake.bake.write.channels.narrow` needs to restore a widened one), and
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

from psdbake.bake.write.channels import (
    INTERPOLATIONS,
    ExistingChannel,
    merge_weights,
    sample_existing,
)
from psdbake.bake.write.gpu import gpu_accessors
from psdbake.bake.write.interactivity import strip_live
from psdbake.bake.write.joints import strip_joints_bake
from psdbake.bake.write.refs import channel_refs, flag
from psdbake.errors import GltfError
from psdbake.gltf.accessors import read_accessor
from psdbake.gltf.document import Document
from psdbake.gltf.encoding import Encoded, add_accessor, append_accessor
from psdbake.gltf.references import accessor_refs, remove_accessors

META_KEY = "psdbake"


def append_targets(
    doc: Document, mesh_index: int, targets: Iterable[list[list[tuple[str, Encoded]]]]
) -> int:
    """Append new targets to every primitive of the mesh; return the first new index.

    ``targets`` yields, per target in order, per primitive its ``(attribute, accessor)``
    pairs (:func:`psdbake.gltf.encoding.encode_accessor`). The accessors are appended in
    the order of one pass per primitive over the targets (every primitive gets the same
    targets in the same order): the first primitive's as each target arrives, the others'
    once the last has, each dropped when copied into the buffer.
    """
    prims = doc.json["meshes"][mesh_index]["primitives"]
    first = len(prims[0].get("targets", []))
    lists = [prim.setdefault("targets", []) for prim in prims]
    later: list[list[list[tuple[str, Encoded]] | None]] = []
    for per_prim in targets:
        lists[0].append({attr: append_accessor(doc, acc) for attr, acc in per_prim[0]})
        later.append(list(per_prim[1:]))
    for p in range(1, len(prims)):
        for rest in later:
            pairs = rest[p - 1]
            assert pairs is not None
            lists[p].append({attr: append_accessor(doc, acc) for attr, acc in pairs})
            rest[p - 1] = None  # its bytes are in the buffer now
    return first


def extend_target_lists(
    doc: Document,
    mesh_index: int,
    nodes: Iterable[int],
    old_names: list[str],
    new_names: list[str],
    defaults: np.ndarray | None = None,
) -> dict[str, bool]:
    """Extend targetNames, mesh.weights and node.weights with the new targets, at their
    ``defaults`` (the rest pose; None: 0, what a signed bake has).

    Returns which of those containers this call created (so a strip can delete them).
    """
    mesh = doc.json["meshes"][mesh_index]
    created = {"extras": "extras" not in mesh}
    extras = mesh.setdefault("extras", {})
    created["targetNames"] = "targetNames" not in extras
    extras["targetNames"] = [*extras.get("targetNames", old_names), *new_names]
    created["weights"] = "weights" not in mesh
    new = [0.0] * len(new_names) if defaults is None else [float(v) for v in defaults]
    mesh["weights"] = [*mesh.get("weights", [0.0] * len(old_names)), *new]
    for n in nodes:
        node = doc.json["nodes"][n]
        if "weights" in node:
            node["weights"] = [*node["weights"], *new]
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
    record: dict[str, object] = {
        "animation": animation,
        "animation_name": doc.json["animations"][animation].get("name") or "",
        "node": node,
        "node_name": doc.json["nodes"][node].get("name") or "",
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
#
# A re-bake may get a file that other tools rewrote since psdbake wrote it (gltf-transform
# resample, reorder, dedup, prune, meshopt...): keys resampled, accessors merged, indices
# renumbered. So the strip trusts only what such tools keep: psdbake's target *names*
# (mesh.extras.targetNames) and the glTF rule that a weights channel has one column per
# target. Every check runs before the first change (plan, then apply): a file whose
# metadata no longer matches fails whole, never half-stripped.


@dataclass(frozen=True)
class _ChannelPlan:
    animation: int
    channel: int
    node: int
    values: ExistingChannel | None  # None: delete the channel


def strip_bake(doc: Document, mesh_index: int) -> int:
    """Take a previous psdbake bake out of the mesh; return how many targets it had (0: none).

    psdbake's targets are found by their recorded names in ``mesh.extras.targetNames``; they
    leave every primitive, targetNames, mesh.weights and node.weights. Every weights channel
    of a node using the mesh loses those columns, whatever its keys now are (a channel left
    with no column is deleted). Where the channel still has the keys psdbake wrote, the
    original keys come back bit for bit (see :func:`_narrowed`). Raises :class:`GltfError`
    naming what is missing when the metadata no longer matches the file.
    """
    strip_live(doc.json)  # psdbake's KHR_interactivity graph and its clip copies
    mesh = doc.json["meshes"][mesh_index]
    extras = mesh.get("extras")
    meta = extras.get(META_KEY) if isinstance(extras, dict) else None
    if (helpers := strip_joints_bake(doc, mesh_index, meta)) is not None:
        return helpers
    if not isinstance(meta, dict) or "targets" not in meta:
        return 0
    columns = _psdbake_columns(doc, mesh_index, meta)
    plans = _plan_channels(doc, mesh_index, meta, columns)
    dead = _apply_channels(doc, plans)
    drop = set(columns)
    for prim in mesh["primitives"]:
        targets = prim["targets"]
        dead += [acc for t in columns for acc in targets[t].values()]
        prim["targets"] = [t for i, t in enumerate(targets) if i not in drop]
        if not prim["targets"]:
            del prim["targets"]
    dead += gpu_accessors(doc, meta)  # output.live: gpu (its accessors only the block names)
    created = meta.get("created", {}) if isinstance(meta.get("created"), dict) else {}
    del extras[META_KEY]
    if flag(created.get("targetNames")):
        extras.pop("targetNames", None)
    else:
        extras["targetNames"] = [v for i, v in enumerate(extras["targetNames"]) if i not in drop]
    if flag(created.get("weights")):
        mesh.pop("weights", None)
    elif isinstance(mesh.get("weights"), list):
        mesh["weights"] = [v for i, v in enumerate(mesh["weights"]) if i not in drop]
    if flag(created.get("extras")) and not extras:
        del mesh["extras"]
    width = len(mesh["primitives"][0].get("targets", [])) + len(columns)
    for n in _mesh_nodes(doc, mesh_index):
        node = doc.json["nodes"][n]
        if isinstance(node.get("weights"), list) and len(node["weights"]) == width:
            node["weights"] = [v for i, v in enumerate(node["weights"]) if i not in drop]
    drop_unused_accessors(doc, dead)
    return len(columns)


def _mesh_nodes(doc: Document, mesh_index: int) -> list[int]:
    return [i for i, n in enumerate(doc.json.get("nodes", [])) if n.get("mesh") == mesh_index]


def _metadata_error(doc: Document, mesh_index: int, problem: str) -> GltfError:
    return GltfError(
        f"mesh {mesh_index}: the previous psdbake bake recorded in extras.psdbake no longer "
        f"matches the file: {problem}; re-bake from the file psdbake baked first (or restore "
        "what another tool renamed or removed)",
        path=doc.path,
    )


def _psdbake_columns(doc: Document, mesh_index: int, meta: dict) -> list[int]:
    """Indices of psdbake's targets, found by name; every mismatch is an error."""
    mesh = doc.json["meshes"][mesh_index]
    names = meta["targets"].get("names") if isinstance(meta["targets"], dict) else None
    if not isinstance(names, list) or not names:
        raise _metadata_error(doc, mesh_index, "it records no target names")
    current = mesh.get("extras", {}).get("targetNames")
    if not isinstance(current, list):
        raise _metadata_error(
            doc, mesh_index, f"extras.targetNames is gone, so targets {names} cannot be found"
        )
    counts = {len(p.get("targets", [])) for p in mesh["primitives"]}
    if counts != {len(current)}:
        raise _metadata_error(
            doc, mesh_index, f"{len(current)} targetNames but {sorted(counts)} targets"
        )
    missing = [n for n in names if n not in current]
    if missing:
        raise _metadata_error(
            doc, mesh_index, f"target(s) {', '.join(map(repr, missing))} not in targetNames"
        )
    twice = [n for n in names if current.count(n) > 1]
    if twice:
        raise _metadata_error(doc, mesh_index, f"target {twice[0]!r} appears twice")
    return sorted(current.index(n) for n in names)


def _plan_channels(
    doc: Document, mesh_index: int, meta: dict, columns: list[int]
) -> list[_ChannelPlan]:
    """The new content of every weights channel on the mesh's nodes (reads everything)."""
    width = len(doc.json["meshes"][mesh_index]["primitives"][0].get("targets", []))
    nodes = set(_mesh_nodes(doc, mesh_index))
    records = {(a, n): r for a, n, r in channel_refs(doc.json, meta, mesh_index, strict=False)}
    plans = []
    for a, anim in enumerate(doc.json.get("animations", [])):
        for c, channel in enumerate(anim.get("channels", [])):
            target = channel.get("target", {})
            if target.get("path") != "weights" or target.get("node") not in nodes:
                continue
            stored = read_channel(doc, a, c)
            if stored.values.shape[-1] != width:
                raise _metadata_error(
                    doc,
                    mesh_index,
                    f"animation {a} channel {c} has {stored.values.shape[-1]} weights per key "
                    f"for {width} targets",
                )
            record = records.get((a, target["node"]), {})
            values = _narrowed(stored, columns, record)
            if values is not None and flag(record.get("created")):
                values = _unless_default(doc, mesh_index, target["node"], values, columns)
            plans.append(_ChannelPlan(a, c, target["node"], values))
    return plans


def _narrowed(stored: ExistingChannel, columns: list[int], record: dict) -> ExistingChannel | None:
    """``stored`` without ``columns``, or None when nothing is left.

    When the channel still holds the keys psdbake wrote, its recorded ``original_keys`` are
    exactly the original channel (psdbake only inserted keys lying on the original curve), so
    they are used when sampling them at every stored key gives the narrowed values (to 1e-6,
    float32 rounding): the pre-bake channel comes back bit for bit. Otherwise (a tool
    resampled the keys) every stored key is kept: the same curve, more keys.
    """
    keep = np.setdiff1d(np.arange(stored.values.shape[-1]), columns)
    if keep.size == 0:
        return None
    narrowed = ExistingChannel(stored.times, stored.values[..., keep], stored.interpolation)
    keys = np.asarray(record.get("original_keys", []), dtype=np.int64)
    interp = record.get("original_interpolation")
    if keys.size == 0 or keys.max() >= len(stored.times) or interp not in INTERPOLATIONS:
        return narrowed
    if int(record.get("targets_before", -1)) != keep.size:
        return narrowed
    original = ExistingChannel(stored.times[keys].copy(), narrowed.values[keys].copy(), interp)
    t = np.asarray(stored.times, dtype=np.float64)
    gap = np.abs(sample_existing(original, t) - sample_existing(narrowed, t)).max()
    return original if gap <= 1e-6 else narrowed


def _unless_default(
    doc: Document, mesh_index: int, node: int, values: ExistingChannel, columns: list[int]
) -> ExistingChannel | None:
    """None (delete) for a channel psdbake created that now only holds the default weights of
    the other targets at every key: deleting it plays the same, and restores the file."""
    weights = doc.json["nodes"][node].get("weights")
    if not isinstance(weights, list):
        weights = doc.json["meshes"][mesh_index].get("weights")
    if not isinstance(weights, list):
        return values
    keep = np.delete(np.asarray(weights, dtype=np.float32), columns)
    v = np.asarray(values.values)
    rows = v[:, 1] if values.interpolation == "CUBICSPLINE" else v
    flat = values.interpolation != "CUBICSPLINE" or not np.any(v[:, [0, 2]])
    return None if flat and keep.shape == rows.shape[1:] and np.all(rows == keep) else values


def _apply_channels(doc: Document, plans: list[_ChannelPlan]) -> list[int]:
    """Write the planned channels (deletions last to first); the accessors now maybe unused."""
    dead: list[int] = []
    for plan in plans:
        if plan.values is not None:
            v = plan.values
            dead += write_channel(
                doc, plan.animation, plan.node, v.times, v.values, v.interpolation, plan.channel
            )
    for plan in sorted(plans, key=lambda p: (-p.animation, -p.channel)):
        if plan.values is None:
            dead += _delete_channel(doc, plan.animation, plan.channel)
    return dead


def _delete_channel(doc: Document, animation: int, channel: int) -> list[int]:
    anim = doc.json["animations"][animation]
    s = anim["channels"][channel]["sampler"]
    sampler = anim["samplers"][s]
    del anim["channels"][channel]
    if _sampler_users(anim, s) == 0:
        del anim["samplers"][s]
        for ch in anim["channels"]:
            if ch["sampler"] > s:
                ch["sampler"] -= 1
    return [sampler["input"], sampler["output"]]

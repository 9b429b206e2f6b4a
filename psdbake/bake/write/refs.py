"""What a ``mesh.extras.psdbake`` block refers to, found again in a file other tools rewrote.

Format 2 (:mod:`psdbake.bake.metadata`) names every node and clip it refers to and keeps the
index only as a hint: Blender reorders clips (Survey, Walk, Run comes back Run, Survey,
Walk) and nodes, gltf-transform ``reorder``/``prune`` renumber them. On read, the hint is
used when the object there has the recorded name, else the one object with that name;
none or several is a :class:`StaleReference` naming it. Format 1 recorded indices only:
they are used as they are.

Also here the loose reading of plain values that survive DCCs: Blender custom properties
give booleans back as ints and ints mixed with floats as floats, so flags are read with
``bool`` and indices with ``int``. No numpy, no pydantic (``inspect`` imports this).
"""

from __future__ import annotations

from typing import Any


class StaleReference(ValueError):
    """A node or clip the block names is not in the file (or is there twice)."""


def version_of(block: dict) -> int:
    """The block's format version (1 when absent, as psdbake 0.1 wrote it)."""
    try:
        return int(block.get("version", 1))
    except (TypeError, ValueError):
        return 1


def flag(value: Any) -> bool:
    """A recorded boolean, also when a DCC gave it back as 0/1."""
    if isinstance(value, str):
        return value.strip().lower() in ("1", "true", "yes")
    return bool(value)


def _find(items: list, kind: str, name: object, hint: object) -> int:
    """Index of the item called ``name`` (the ``hint`` first); see the module docstring.
    An unnamed item (recorded name "") can only be found by its index."""
    h = int(hint) if isinstance(hint, (int, float)) and not isinstance(hint, bool) else -1
    if 0 <= h < len(items) and (items[h].get("name") == name or name in ("", None)):
        return h
    matches = [i for i, item in enumerate(items) if item.get("name") == name]
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise StaleReference(f"{kind} {name!r} (recorded at index {hint}) is not in the file")
    raise StaleReference(f"{kind} name {name!r} is used by {len(matches)} {kind}s {matches}")


def node_index(gltf: dict, name: object, hint: object, mesh: int | None = None) -> int:
    """The node called ``name`` (index ``hint`` first); with ``mesh``, among the nodes that
    instance that mesh only, and the one such node when none has the name (Blender renames
    a mesh object whose name the armature took: "Arm" comes back "Arm.001")."""
    nodes = gltf.get("nodes", [])
    if mesh is None:
        return _find(nodes, "node", name, hint)
    users = [i for i, n in enumerate(nodes) if n.get("mesh") == mesh]
    named = [i for i in users if nodes[i].get("name") == name]
    h = int(hint) if isinstance(hint, (int, float)) and not isinstance(hint, bool) else -1
    if h in users and (nodes[h].get("name") == name or name in ("", None)):
        return h
    if len(named) == 1:
        return named[0]
    if not named and len(users) == 1:
        return users[0]
    raise StaleReference(
        f"node {name!r} (recorded at index {hint}) is not one of the "
        f"{len(users)} nodes instancing mesh {mesh}"
    )


def animation_index(gltf: dict, name: object, hint: object) -> int:
    """The animation (clip) called ``name`` (index ``hint`` first)."""
    return _find(gltf.get("animations", []), "animation", name, hint)


def channel_refs(
    gltf: dict, block: dict, mesh: int | None = None, strict: bool = True
) -> list[tuple[int, int, dict]]:
    """Per recorded weights channel: (animation index, node index, record) in this file.
    ``strict``: a channel whose clip or node is gone raises :class:`StaleReference`; else
    it is left out (a strip needs the records only to restore keys bit for bit)."""
    out = []
    v2 = version_of(block) >= 2
    for record in block.get("channels", []):
        if not isinstance(record, dict):
            continue
        try:
            if v2:
                a = animation_index(gltf, record.get("animation_name"), record.get("animation"))
                n = node_index(gltf, record.get("node_name"), record.get("node"), mesh)
            else:
                a, n = int(record["animation"]), int(record["node"])
        except StaleReference:
            if strict:
                raise
            continue
        out.append((a, n, record))
    return out


def target_names(block: dict) -> list[str]:
    """psdbake's target names, in order (the unit constant target included)."""
    return [str(n) for n in block["targets"]["names"]]

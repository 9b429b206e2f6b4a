"""What ``psdbake inspect`` reports: a summary of a glTF rig, as JSON and as rich tables.

:func:`summarize` reads a loaded :class:`~psdbake.gltf.document.Document` through
``psdbake.rig`` (so vertex counts, triangle counts and target names are exactly what the rest
of psdbake sees, and broken accessors fail here as everywhere else) into a :class:`Summary`;
:meth:`Summary.to_json` gives the stable JSON object and :func:`render` the human view.

JSON schema, version 1 (``psdbake inspect FILE --json``). Keys are always present (``null``
when not applicable); new keys may be added in later versions without bumping the version,
removals or meaning changes bump ``psdbake_inspect``::

    {
      "psdbake_inspect": 1,                 # schema version
      "file": str,                          # the path as given
      "format": "glb" | "gltf",
      "asset": {"version": str, "generator": str|null, "copyright": str|null},
      "counts": {"scenes", "nodes", "meshes", "skins", "animations", "materials",
                 "textures", "images", "accessors", "buffers": int},
      "extensions_used": [str], "extensions_required": [str],
      "meshes": [{
        "index": int, "name": str,          # name falls back to "mesh_<index>"
        "vertices": int, "triangles": int,  # primitives concatenated (psdbake vertex order)
        "nodes": [str],                     # names of the nodes instancing the mesh
        "skins": [int],                     # skins those nodes use (sorted; [] = unskinned)
        "primitives": [{
          "index": int, "vertices": int, "triangles": int,
          "first_vertex": int,              # offset in the concatenated vertex order
          "mode": "TRIANGLES"|"TRIANGLE_STRIP"|"TRIANGLE_FAN"|"POINTS"|"LINES"|...,
          "indexed": bool, "material": str|null,
          "attributes": [str],              # sorted, e.g. ["JOINTS_0", "NORMAL", ...]
          "target_attributes": [[str]]      # per morph target, sorted
        }],
        "morph_targets": [{"index": int, "name": str, "default_weight": float}],
        "target_names_from_file": bool,     # false: names are "target_<i>" fallbacks
        "psdbake": null | {                 # a psdbake bake of this mesh (mesh.extras.psdbake)
          "method": "psd"|"wpsd", "generator": str, "first_target": int, "targets": int,
          "wpsd_encoding": null|"svd"|"weighted_svd",   # the WPSD basis the bake chose
          "weights": "unit"|"signed",   # output.weights (unit: every stored weight in [0, 1])
          "controls": [str], "examples": [str], "kernel": str, "sigma": float,
          "channels": int                   # weights channels it created or widened
        }
      }],
      "skins": [{
        "index": int, "name": str, "joint_count": int,
        "inverse_bind_matrices": bool, "skeleton": str|null,
        "joints": [{"name": str, "node": int, "children": [<joint>...],      # a forest:
                    "rest_rotation": [x, y, z, w], "rest_euler_deg": [x, y, z],
                    "bone_axis": [x, y, z] | null,      # psdbake.rig.bones
                    "parent": str | null,               # nearest ancestor that is a joint
                    "world_position": [x, y, z],        # at rest (bind), world space
                    "motion": [{"clip": str, "axis": [x, y, z], "low_deg": float,
                                "high_deg": float, "hinge": float}]}]
                                            # per clip that rotates the joint: its main
                                            # axis (local rest frame) and bend range, from
                                            # psdbake.rig.bones
      }],
      "animations": [{
        "index": int, "name": str,          # name falls back to "animation_<index>"
        "start": float, "duration": float,  # seconds; duration = last keyframe time
        "keyframes": int,                   # unique keyframe times over all channels
        "interpolations": [str],            # sorted set
        "channels": [{"node": str, "node_index": int, "path": str,
                      "interpolation": str, "keyframes": int,
                      "start": float, "end": float}]
      }]
    }
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from psdbake.bake.write.headline import headline as bake_headline
from psdbake.errors import InputError
from psdbake.gltf.document import Document
from psdbake.rig.bones import joint_frames, joint_motions, joint_parents
from psdbake.rig.clips import Clip, read_clips
from psdbake.rig.mesh import read_mesh
from psdbake.rig.skeleton import Skeleton, read_skeleton, read_skin

SCHEMA_VERSION = 1
MODES = {
    0: "POINTS",
    1: "LINES",
    2: "LINE_LOOP",
    3: "LINE_STRIP",
    4: "TRIANGLES",
    5: "TRIANGLE_STRIP",
    6: "TRIANGLE_FAN",
}
COUNTED = (
    "scenes",
    "nodes",
    "meshes",
    "skins",
    "animations",
    "materials",
    "textures",
    "images",
    "accessors",
    "buffers",
)


@dataclass
class PrimitiveSummary:
    index: int
    vertices: int
    triangles: int
    first_vertex: int
    mode: str
    indexed: bool
    material: str | None
    attributes: list[str]
    target_attributes: list[list[str]]


@dataclass
class TargetSummary:
    index: int
    name: str
    default_weight: float


@dataclass
class MeshSummary:
    index: int
    name: str
    vertices: int
    triangles: int
    nodes: list[str]
    skins: list[int]
    primitives: list[PrimitiveSummary]
    morph_targets: list[TargetSummary]
    target_names_from_file: bool
    psdbake: dict[str, Any] | None = None


@dataclass
class JointSummary:
    name: str
    node: int
    children: list[JointSummary] = field(default_factory=list)
    rest_rotation: tuple[float, ...] = ()  # x, y, z, w (psdbake.rig.bones)
    rest_euler_deg: tuple[float, ...] = ()  # the same as euler:X,Y,Z
    bone_axis: tuple[float, ...] | None = None  # to the child joint, joint's local frame
    parent: str | None = None  # nearest ancestor that is a joint
    world_position: tuple[float, ...] = ()  # at rest (bind), world space
    motion: list[dict[str, Any]] = field(default_factory=list)  # per clip that rotates it


@dataclass
class SkinSummary:
    index: int
    name: str
    joint_count: int
    inverse_bind_matrices: bool
    skeleton: str | None
    joints: list[JointSummary]


@dataclass
class ChannelSummary:
    node: str
    node_index: int
    path: str
    interpolation: str
    keyframes: int
    start: float
    end: float


@dataclass
class AnimationSummary:
    index: int
    name: str
    start: float
    duration: float
    keyframes: int
    interpolations: list[str]
    channels: list[ChannelSummary]


@dataclass
class Summary:
    """Everything ``inspect`` shows; :meth:`to_json` is the documented JSON object."""

    file: str
    format: str
    asset: dict[str, str | None]
    counts: dict[str, int]
    extensions_used: list[str]
    extensions_required: list[str]
    meshes: list[MeshSummary]
    skins: list[SkinSummary]
    animations: list[AnimationSummary]

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the module docstring (plain dicts, lists, str, int, float)."""
        return {"psdbake_inspect": SCHEMA_VERSION, **asdict(self)}


# ----------------------------------------------------------------------------- building
def _name(obj: dict, fallback: str) -> str:
    name = obj.get("name")
    return name if isinstance(name, str) and name else fallback


def _joint_forest(skeleton: Skeleton, joints: list[int], clips: list[Clip]) -> list[JointSummary]:
    """Joints as trees: each joint hangs under its nearest ancestor that is a joint."""
    frames = joint_frames(skeleton, joints)
    motions = joint_motions(skeleton, joints, clips)
    items = {}
    for j in joints:
        parent = motions[j].parent
        items[j] = JointSummary(
            skeleton.names[j],
            j,
            rest_rotation=frames[j].rest_rotation,
            rest_euler_deg=frames[j].rest_euler_deg,
            bone_axis=frames[j].bone_axis,
            parent=None if parent is None else skeleton.names[parent],
            world_position=tuple(round(v, 6) + 0.0 for v in motions[j].world_position),
            motion=[m.to_json() for m in motions[j].clips],
        )
    roots: list[JointSummary] = []
    up = joint_parents(skeleton, joints).tolist()  # O(nodes), whatever the depth
    for j in joints:
        parent = up[j]
        (roots if parent < 0 else items[parent].children).append(items[j])
    return roots


def _mesh_summary(doc: Document, index: int, skeleton: Skeleton) -> MeshSummary:
    all_nodes = doc.json.get("nodes", [])
    nodes = [i for i, n in enumerate(all_nodes) if n.get("mesh") == index]
    # One instancing node picks the skin, so meshes shared by several skins still read.
    data = read_mesh(doc, index, node=nodes[0] if nodes else None)
    md = doc.json["meshes"][index]
    materials = doc.json.get("materials", [])
    prims = []
    for pi, (prim, (a, b)) in enumerate(zip(md["primitives"], data.primitive_ranges, strict=True)):
        tri = data.triangles
        in_prim = int(((tri[:, 0] >= a) & (tri[:, 0] < b)).sum()) if len(tri) else 0
        mat = prim.get("material")
        prims.append(
            PrimitiveSummary(
                index=pi,
                vertices=b - a,
                triangles=in_prim,
                first_vertex=a,
                mode=MODES.get(prim.get("mode", 4), str(prim.get("mode"))),
                indexed="indices" in prim,
                material=None if mat is None else _name(materials[mat], f"material_{mat}"),
                attributes=sorted(prim.get("attributes", {})),
                target_attributes=[sorted(t) for t in prim.get("targets", [])],
            )
        )
    extras = md.get("extras")
    from_file = isinstance(extras, dict) and extras.get("targetNames") == data.target_names
    return MeshSummary(
        index=index,
        name=data.name,
        vertices=data.vertex_count,
        triangles=int(len(data.triangles)),
        nodes=[skeleton.names[n] for n in nodes],
        skins=sorted({all_nodes[n]["skin"] for n in nodes if "skin" in all_nodes[n]}),
        primitives=prims,
        morph_targets=[
            TargetSummary(t, name, float(data.default_weights[t]))
            for t, name in enumerate(data.target_names)
        ],
        target_names_from_file=bool(from_file and data.target_count),
        psdbake=bake_headline(extras.get("psdbake") if isinstance(extras, dict) else None),
    )


def refuse_spec(file: Path) -> None:
    """A YAML file given where glTF goes: say what it is (not "file is not valid JSON")."""
    if file.suffix.lower() not in (".yaml", ".yml"):
        return
    try:
        head = file.read_text(encoding="utf-8", errors="replace")[:4096]
    except OSError:
        return  # the loader names the problem (missing file, permissions)
    if any(line.startswith("psdbake:") for line in head.splitlines()):
        raise InputError(
            f"this is a psdbake spec, not glTF: use psdbake check IN.glb {file}", path=file
        )
    raise InputError("this is a YAML file, not glTF (.gltf or .glb)", path=file)


def summarize(doc: Document, file: str | None = None) -> Summary:
    """Summary of ``doc``; ``file`` is the path to report (default ``doc.path``)."""
    gltf = doc.json
    skeleton = read_skeleton(doc)
    asset = gltf.get("asset", {})
    path = file if file is not None else str(doc.path) if doc.path else ""
    clips = read_clips(doc)
    skins = []
    for si in range(len(gltf.get("skins", []))):
        skin = read_skin(doc, si)
        sd = gltf["skins"][si]
        root = sd.get("skeleton")
        skins.append(
            SkinSummary(
                index=si,
                name=skin.name,
                joint_count=skin.joint_count,
                inverse_bind_matrices="inverseBindMatrices" in sd,
                skeleton=None if root is None else skeleton.names[root],
                joints=_joint_forest(skeleton, [int(j) for j in skin.joints], clips),
            )
        )
    animations = []
    for clip in clips:
        channels = [
            ChannelSummary(
                skeleton.names[c.node],
                c.node,
                c.path,
                c.interpolation,
                int(c.input.size),
                float(c.input[0]),
                float(c.input[-1]),
            )
            for c in clip.channels
        ]
        animations.append(
            AnimationSummary(
                index=clip.index,
                name=clip.name,
                start=clip.start,
                duration=clip.duration,
                keyframes=int(clip.keyframe_times().size),
                interpolations=sorted({c.interpolation for c in clip.channels}),
                channels=channels,
            )
        )
    fmt = "glb" if doc.path is not None and doc.path.suffix.lower() == ".glb" else "gltf"
    return Summary(
        file=path,
        format=fmt,
        asset={
            "version": asset.get("version"),
            "generator": asset.get("generator"),
            "copyright": asset.get("copyright"),
        },
        counts={k: len(gltf.get(k, [])) for k in COUNTED},
        extensions_used=list(gltf.get("extensionsUsed", [])),
        extensions_required=list(gltf.get("extensionsRequired", [])),
        meshes=[_mesh_summary(doc, i, skeleton) for i in range(len(gltf.get("meshes", [])))],
        skins=skins,
        animations=animations,
    )

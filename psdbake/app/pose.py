"""``psdbake pose``: one mesh of a rig posed at a clip time and/or with joint overrides.

The pose is built in this order:

1. the rest pose (every node's rest TRS, node/mesh default morph weights);
2. with ``animation``: the clip sampled at ``time`` seconds, or at ``frame / fps`` seconds
   (``frame`` counts from t = 0 at ``fps`` frames per second, default 30; it is *not* an
   index into the clip's keyframes). With neither, the clip's first keyframe time. Times
   outside the clip clamp to its first/last key, as the glTF spec says;
3. ``joints``: each named node's local rotation is *replaced* by the given rotation
   (``--joint NAME=ROT``), or set to the rest rotation composed with it (``--joint
   NAME+=ROT``, :class:`~psdbake.rig.rotation.JointRotation`); translation and scale stay;
4. ``drive`` (``--drive``, a psdbake bake): the mesh's drivers (``extras.psdbake``)
   evaluated at this pose set the weights of psdbake's targets, in place of what the
   baked channels give (:func:`psdbake.bake.write.live.drive_pose`), so the output shows the
   corrective at any pose, as a live runtime (runtime/js) would.

``PosedMesh.spec_pose`` is the pose as a spec snippet (``pose: {...}``) to paste into an
example. OBJ output carries the mesh's TEXCOORD_0 as ``vt`` and its normals as ``vn``, so a
sculpting tool keeps the UV layout.

Then the mesh is morphed and skinned (``rig.evaluate``); a skinned mesh comes out in world
space, an unskinned one in mesh space. Normals (when the mesh has them) are morphed with the
targets' NORMAL deltas and skinned with the inverse-transpose blend (``lbs_normals``).
The vertex order is psdbake's (primitives concatenated).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from psdbake.app.option_defaults import DEFAULT_FPS
from psdbake.bake.sculpts.formats import write_posed
from psdbake.bake.write.live import drive_pose
from psdbake.errors import GltfError, InputError
from psdbake.gltf.accessors import read_accessor
from psdbake.gltf.document import Document
from psdbake.rig.bones import resolve_joint_rotation
from psdbake.rig.clips import find_clip, read_clips, sample_clip
from psdbake.rig.evaluate import morph_weights, pose_mesh
from psdbake.rig.mesh import MeshData, find_mesh, read_mesh
from psdbake.rig.rotation import JointRotation, format_rotation
from psdbake.rig.skeleton import find_node, joint_matrices, read_skeleton, read_skin
from psdbake.rig.skinning import lbs_normals

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class PoseOptions:
    """What to pose. ``mesh``/``animation``: index, name, or a string of digits naming an
    index when no mesh/clip has that name; ``mesh`` None = the first skinned mesh (else mesh
    0). ``node``: the instancing node (name or index) whose skin applies; needed only for a
    mesh instanced by nodes with different skins; it also selects the mesh when ``mesh`` is
    None. ``time`` (seconds) and ``frame`` exclude each other and need ``animation``."""

    mesh: int | str | None = None
    node: int | str | None = None
    animation: int | str | None = None
    time: float | None = None
    frame: int | None = None
    fps: float = DEFAULT_FPS
    joints: Mapping[str, Rotation | JointRotation] = field(default_factory=dict)
    drive: bool = False


@dataclass(frozen=True)
class PosedMesh:
    """A posed mesh: ``positions`` (V, 3), ``normals`` (V, 3) | None, the mesh it came from,
    the clip time used (None at rest) and a one-line ``description`` of the pose."""

    mesh: MeshData
    positions: np.ndarray
    normals: np.ndarray | None
    time: float | None
    description: str
    spec_pose: str = "pose: {}"
    uvs: np.ndarray | None = None


def _ref(value: int | str, names: list[str]) -> int | str:
    """Digits name an index unless something is called exactly that."""
    if isinstance(value, str) and value.isdigit() and value not in names:
        return int(value)
    return value


def _default_mesh(doc: Document) -> int:
    nodes = doc.json.get("nodes", [])
    skinned = sorted({n["mesh"] for n in nodes if "mesh" in n and "skin" in n})
    return skinned[0] if skinned else 0


def _check_options(options: PoseOptions) -> None:
    if options.time is not None and options.frame is not None:
        raise InputError("give --time or --frame, not both")
    if (options.time is not None or options.frame is not None) and options.animation is None:
        raise InputError("--time/--frame need --animation (which clip to sample)")
    if options.frame is not None and options.frame < 0:
        raise InputError(f"--frame {options.frame} is negative")
    if not options.fps > 0:
        raise InputError(f"--fps {options.fps} must be positive")
    if options.time is not None and not np.isfinite(options.time):
        raise InputError(f"--time {options.time} is not a finite number")


def pose_document(doc: Document, options: PoseOptions | None = None) -> PosedMesh:
    """Pose one mesh of ``doc`` as ``options`` say (see the module docstring)."""
    options = options or PoseOptions()
    _check_options(options)
    if not doc.json.get("meshes"):
        raise GltfError("has no meshes to pose", path=doc.path)
    skeleton = read_skeleton(doc)
    node = None
    if options.node is not None:
        node = find_node(skeleton, _ref(options.node, skeleton.names), path=doc.path)
    mesh_names = [m.get("name", "") for m in doc.json.get("meshes", [])]
    if options.mesh is not None:
        mesh_index = find_mesh(doc, _ref(options.mesh, mesh_names))
    elif node is not None:
        if "mesh" not in doc.json["nodes"][node]:
            raise GltfError(f"node {skeleton.names[node]!r} has no mesh", path=doc.path)
        mesh_index = doc.json["nodes"][node]["mesh"]
    else:
        mesh_index = _default_mesh(doc)
    mesh = read_mesh(doc, mesh_index, node=node)
    if node is None:
        node = mesh.nodes[0] if mesh.nodes else None
    pose = skeleton.rest_pose()
    parts = [f"mesh {mesh.name!r}"]
    snippet: list[str] = []
    time = None
    if options.animation is not None:
        clips = read_clips(doc)
        clip = find_clip(clips, _ref(options.animation, [c.name for c in clips]), path=doc.path)
        if options.time is not None:
            time = float(options.time)
        elif options.frame is not None:
            time = options.frame / options.fps
        else:
            time = clip.start
        pose = sample_clip(skeleton, clip, np.array([time]))
        parts.append(f"animation {clip.name!r} at t={time:g} s")
        snippet += [f"animation: {_yaml_key(clip.name)}", f"time: {time:g}"]
    else:
        parts.append("rest pose")
    joint_texts = []
    measured = None
    for name, given in options.joints.items():
        joint = find_node(skeleton, name, path=doc.path)
        rotation = given if isinstance(given, JointRotation) else JointRotation(given)
        if not rotation.resolved:  # bend:/world_axis: are measured on the rig and its clips
            measured = read_clips(doc) if measured is None else measured
            rotation = resolve_joint_rotation(rotation, skeleton, joint, measured, path=doc.path)
        pose = pose.with_rotation(joint, rotation.local(skeleton.rest_rotation[joint]))
        text = rotation.text if rotation.text is not None else format_rotation(rotation.rotation)
        parts.append(f"{name}{'+=' if rotation.relative else '='}{text}")
        joint_texts.append(f"{_yaml_key(name)}: {rotation.spec_text()}")
    if joint_texts:
        snippet.append("joints: {" + ", ".join(joint_texts) + "}")

    if options.drive:
        block = doc.json["meshes"][mesh.index].get("extras", {}).get("psdbake")
        try:
            pose = drive_pose(block, mesh, skeleton, pose, node)
        except InputError as exc:
            raise InputError(exc.message, path=doc.path) from None
        parts.append("psdbake drivers evaluated")
    skin = None if mesh.skin is None else read_skin(doc, mesh.skin)
    positions = pose_mesh(mesh, skeleton, skin, pose, node)
    normals = None
    if mesh.normals is not None:
        weights = morph_weights(mesh, skeleton, pose, node)[0]
        normals = mesh.normals.copy()
        for w, target in zip(weights, mesh.targets, strict=True):
            if "NORMAL" in target and w != 0.0:
                normals += w * target["NORMAL"]
        if skin is not None and mesh.joints is not None and mesh.weights is not None:
            mats = joint_matrices(skin, skeleton.global_matrices(pose))[0]
            normals = lbs_normals(normals, mesh.joints, mesh.weights, mats)
    spec_pose = "pose: {" + ", ".join(snippet) + "}"
    return PosedMesh(
        mesh, positions, normals, time, ", ".join(parts), spec_pose, _texcoords(doc, mesh)
    )


def _yaml_key(name: str) -> str:
    """A name as a YAML flow scalar: plain when safe, else double-quoted (JSON)."""
    return name if re.fullmatch(r"[A-Za-z_][\w.-]*", name) else json.dumps(name)


def _texcoords(doc: Document, mesh: MeshData) -> np.ndarray | None:
    """TEXCOORD_0 (V, 2) in psdbake's vertex order, or None unless every primitive has it."""
    prims = doc.json["meshes"][mesh.index].get("primitives", [])
    parts = []
    for prim in prims:
        index = prim.get("attributes", {}).get("TEXCOORD_0")
        if index is None:
            return None
        parts.append(np.asarray(read_accessor(doc, index), dtype=np.float64).reshape(-1, 2))
    uvs = np.concatenate(parts) if parts else None
    return uvs if uvs is not None and len(uvs) == mesh.vertex_count else None


def write_pose(posed: PosedMesh, out: str | Path, source: str | Path | None = None) -> Path:
    """Write ``posed`` to ``out`` (format by extension, see :mod:`psdbake.bake.sculpts.formats`)."""
    from psdbake import __version__  # here: the version lookup is slow to import

    header = (
        f"posed by psdbake {__version__} from {source or 'a glTF document'}: "
        f"{posed.description}\n"
        f"vertex order: psdbake's (mesh primitives concatenated); "
        f"{posed.mesh.vertex_count} vertices"
    )
    return write_posed(
        out,
        posed.positions,
        posed.mesh.triangles,
        normals=posed.normals,
        header=header + f"\nspec snippet: {posed.spec_pose}",
        uvs=posed.uvs,
    )

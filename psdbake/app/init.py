"""``psdbake init IN.glb [--mesh M] -o spec.yaml``: a starter spec that ``check`` accepts.

The spec lists, for the mesh's skin, every joint that carries skin weight as a control
(``rotvec``, the measured default), each with its rest rotation and bone axis as a comment
(:mod:`psdbake.rig.bones`), and one example: a rest-relative bend of one joint, with the
``psdbake pose`` command that makes its sculpt. ``init`` also writes that sculpt (the posed
mesh, unedited, as OBJ) unless the file exists, so ``check`` passes at once and ``bake``
says there is nothing to bake until the sculpt is edited. A commented second example shows
the form to copy.

The example joint is the weighted joint with a parent joint that carries the most skin
weight (an elbow rather than a root); it bends :data:`BEND_DEG` degrees about the axis
perpendicular to its bone that comes first among z, x (the bone axis of a leaf joint is its
parent's).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psdbake.app.buildtools import atomic_write_text
from psdbake.errors import GltfError, InputError
from psdbake.gltf.document import Document
from psdbake.rig.bones import axis_name, describe, joint_frames
from psdbake.rig.mesh import find_mesh, read_mesh
from psdbake.rig.skeleton import read_skeleton, read_skin

#: the starter example's bend, degrees
BEND_DEG = 45.0


@dataclass(frozen=True)
class Starter:
    """What ``init`` wrote: the spec text, the example joint and its pose argument."""

    spec: str
    joint: str
    joint_argument: str  # NAME+=ROT for pose --joint
    sculpt: str  # relative to the spec's folder


def _key(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z_][\w.-]*", name) else json.dumps(name)


def starter_spec(doc: Document, source: str, mesh_ref: int | str | None = None) -> Starter:
    """The starter spec for ``doc`` (``source``: the input path as the user gave it)."""
    meshes = doc.json.get("meshes") or []
    if not meshes:
        raise GltfError("has no meshes", path=doc.path)
    nodes = doc.json.get("nodes", [])
    if mesh_ref is None:
        skinned = sorted({n["mesh"] for n in nodes if "mesh" in n and "skin" in n})
        if not skinned:
            raise GltfError("has no skinned mesh (a node with mesh and skin)", path=doc.path)
        index = skinned[0]
    else:
        ref = int(mesh_ref) if str(mesh_ref).isdigit() else mesh_ref
        index = find_mesh(doc, ref)
    mesh = read_mesh(doc, index)
    if mesh.skin is None or mesh.weights is None or mesh.joints is None:
        raise InputError(f"mesh {mesh.name!r} is not skinned; psdbake bakes skinned meshes")
    skeleton = read_skeleton(doc)
    skin = read_skin(doc, mesh.skin)
    joints = [int(j) for j in skin.joints]
    load = np.zeros(len(joints))
    np.add.at(load, mesh.joints.reshape(-1), mesh.weights.reshape(-1))
    weighted = [j for k, j in enumerate(joints) if load[k] > 0]
    frames = joint_frames(skeleton, joints)
    names = skeleton.names
    parent_of = {j: _joint_parent(skeleton, j, set(joints)) for j in joints}
    hinges = [j for j in weighted if parent_of[j] is not None] or weighted
    pick = max(hinges, key=lambda j: load[joints.index(j)])
    axis, parent = frames[pick].bone_axis, parent_of[pick]
    if axis is None and parent is not None:
        axis = frames[parent].bone_axis
    bend = "x" if axis_name(axis) in ("+z", "-z") else "z"
    angles = [BEND_DEG if a == bend else 0.0 for a in "xyz"]
    rot = "euler:" + ",".join(f"{a:g}" for a in angles)
    example = f"bend_{re.sub(r'[^A-Za-z0-9_]+', '_', names[pick])}"
    sculpt = f"sculpts/{example}.obj"
    lines = [
        f"# psdbake spec for {source}, written by psdbake init. Edit it freely:",
        "# `psdbake schema` lists every field; `psdbake check` validates it against the file.",
        "psdbake: 1",
        f"mesh: {_key(mesh.name)}",
        "solver:",
        "  method: psd        # psd | wpsd (weighted per vertex: regions that move apart)",
        "controls:           # joints whose rotation (relative to rest) drives the correctives",
    ]
    for j in weighted:
        lines.append(f"  - joint: {_key(names[j])}    # {describe(frames[j])}")
    lines += [
        "examples:",
        "  # One example per sculpt. Make the sculpt with (from this spec's folder)",
        f"  #   psdbake pose {source} -o {sculpt} --joint {names[pick]}+={rot}",
        "  # (+= turns the joint from its rest rotation), edit the OBJ in a sculpting tool",
        "  # keeping its vertex order, then `psdbake bake`.",
        f"  - name: {example}",
        f'    pose: {{joints: {{{_key(names[pick])}: {{relative: "{rot}"}}}}}}',
        f"    sculpt: {sculpt}",
        "  # - name: another_pose",
        f'  #   pose: {{joints: {{{_key(names[pick])}: {{relative: "euler:0,0,90"}}}}}}',
        "  #   sculpt: sculpts/another_pose.obj",
        "output:",
        "  tolerance: auto    # model units; auto = 1e-4 x the bounding-box diagonal",
    ]
    return Starter("\n".join(lines) + "\n", names[pick], f"{names[pick]}+={rot}", sculpt)


def _joint_parent(skeleton, joint: int, members: set[int]) -> int | None:
    parent = int(skeleton.parents[joint])
    while parent >= 0 and parent not in members:
        parent = int(skeleton.parents[parent])
    return parent if parent >= 0 else None


def write_starter(
    doc: Document, source: str, out: Path, *, mesh: int | str | None = None, force: bool = False
) -> tuple[Starter, Path | None]:
    """Write the starter spec to ``out`` and its example's sculpt beside it (unless that
    exists). Returns the starter and the sculpt path written (None when it was kept)."""
    from psdbake.app.pose import PoseOptions, pose_document, write_pose
    from psdbake.rig.rotation import parse_joint_override

    out = Path(out)
    if out.exists() and not force:
        raise InputError("exists; pass --force to overwrite it", path=out)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError("the spec must end in .yaml or .yml", path=out)
    # the pose command in the spec runs from the spec's folder: name the input from there
    source = os.path.relpath(os.path.abspath(source), os.path.abspath(out.parent))
    starter = starter_spec(doc, source, mesh)
    sculpt = out.parent / starter.sculpt
    written = None
    if not sculpt.exists():
        name, rotation = parse_joint_override(starter.joint_argument)
        posed = pose_document(doc, PoseOptions(mesh=mesh, joints={name: rotation}))
        if not sculpt.parent.is_dir():
            if not out.parent.is_dir():
                raise InputError(f"folder {str(out.parent)!r} does not exist", path=out)
            sculpt.parent.mkdir()
        written = write_pose(posed, sculpt, source=source)
    atomic_write_text(out, starter.spec)
    return starter, written

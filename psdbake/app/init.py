"""``psdbake init IN.glb [--mesh M] -o spec.yaml``: a starter spec and its first sculpt.

The spec has one example: a rest-relative bend of one joint, with the ``psdbake pose``
command that makes its sculpt, and that joint as the only control (``rotvec``, the measured
default): every further control dilutes a PSD corrective (the corrective fades as the other
controls leave their example values), so a starter with every joint in bakes a corrective
that barely shows. Comments name the joint's parent (to add with ``method: wpsd``, which
weighs each vertex by the joints that skin it) and the other joints the clips move.
``init`` also writes that sculpt (the posed mesh, unedited, as OBJ) unless the file exists,
so the spec reads at once; until the sculpt is edited, ``check`` and ``bake`` both say
there is nothing to bake. A commented second example shows
the form to copy.

The example joint is picked from the clips (:mod:`psdbake.rig.bones`): among the
weighted joints with a parent joint (a limb rather than a root), the one whose bend ranges
most in any clip; it bends about that clip's main axis, by the clip's largest bend rounded
down to 15 degrees and capped at :data:`BEND_DEG` (``axis:X,Y,Z,DEG``, what ``bend:DEG``
means for it). Without clips that move such a joint: the one that carries the most skin
weight, bent :data:`FALLBACK_DEG` about the axis perpendicular to its bone that comes first
among z, x (the bone axis of a leaf joint is its parent's).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psdbake.errors import GltfError, InputError
from psdbake.files import atomic_write
from psdbake.gltf.document import Document
from psdbake.rig.bones import (
    JointFrame,
    JointMotion,
    axis_name,
    describe,
    joint_frames,
    joint_motions,
)
from psdbake.rig.clips import read_clips
from psdbake.rig.mesh import find_mesh, read_mesh
from psdbake.rig.skeleton import read_skeleton, read_skin

#: the starter example's largest bend about a measured axis, degrees
BEND_DEG = 90.0
#: the starter example's bend when no clip moves a limb joint, degrees
FALLBACK_DEG = 45.0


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
    motions = joint_motions(skeleton, joints, read_clips(doc))
    hinges = [j for j in weighted if motions[j].parent is not None] or weighted
    moving = [j for j in hinges if motions[j].main is not None]
    if moving:
        pick = max(moving, key=lambda j: (_range(motions[j]), load[joints.index(j)]))
        rot, why = _measured_bend(names[pick], motions[pick])
    else:
        pick = max(hinges, key=lambda j: load[joints.index(j)])
        rot, why = _fallback_bend(frames, pick, motions[pick].parent), "the most skin weight"
    parent = motions[pick].parent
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
        f"  # {names[pick]}: the example's joint, the limb joint with {why}.",
        "  # List only the joints a sculpt depends on: each further control dilutes every PSD",
        "  # corrective (it fades as that control leaves its example value).",
        f"  - joint: {_key(names[pick])}    # {describe(frames[pick])}",
    ]
    if parent is not None:
        lines += [
            "  # With method: wpsd, add the parent too: WPSD weighs each vertex by the joints",
            "  # that skin it, and the vertices next to the joint are skinned to the parent.",
            f"  # - joint: {_key(names[parent])}    # {describe(frames[parent])}",
        ]
    others = sorted(
        (j for j in joints if j != pick and motions[j].main is not None),
        key=lambda j: -_range(motions[j]),
    )
    if others:
        listed = ", ".join(f"{names[j]} ({_range(motions[j]):.0f}°)" for j in others[:8])
        more = f" and {len(others) - 8} more" if len(others) > 8 else ""
        lines.append(f"  # Other joints the clips rotate (range): {listed}{more}.")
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
        f'  #   pose: {{joints: {{{_key(names[pick])}: {{relative: "{rot}"}}}}}}',
        "  #   sculpt: sculpts/another_pose.obj",
        "output:",
        "  tolerance: auto    # model units; auto = 1e-4 x the bounding-box diagonal",
    ]
    return Starter("\n".join(lines) + "\n", names[pick], f"{names[pick]}+={rot}", sculpt)


def _range(motion: JointMotion) -> float:
    main = motion.main
    return 0.0 if main is None else main.range_deg


def _measured_bend(name: str, motion: JointMotion) -> tuple[str, str]:
    """``axis:X,Y,Z,DEG`` about the joint's main axis, and why the joint was picked."""
    main = motion.main
    assert main is not None
    peak = max(abs(main.low_deg), abs(main.high_deg))
    angle = min(BEND_DEG, 15.0 * (peak // 15.0)) if peak >= 15.0 else round(peak)
    if main.high_deg < abs(main.low_deg):  # the clip bends mostly the other way
        angle = -angle
    axis = ",".join(f"{v:g}" for v in main.axis)
    why = (
        f"the largest bend in the clips:\n  #   {main.describe()}\n  # (the example's "
        f"axis:X,Y,Z,DEG is that axis: --joint {name}+=bend:{angle:g} poses the same)"
    )
    return f"axis:{axis},{angle:g}", why


def _fallback_bend(frames: dict[int, JointFrame], pick: int, parent: int | None) -> str:
    axis = frames[pick].bone_axis
    if axis is None and parent is not None:
        axis = frames[parent].bone_axis
    bend = "x" if axis_name(axis) in ("+z", "-z") else "z"
    return "euler:" + ",".join(f"{FALLBACK_DEG if a == bend else 0.0:g}" for a in "xyz")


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
    atomic_write(out, starter.spec)
    return starter, written

"""The rig a bake works on, resolved from a document and a spec, and the pose space over it.

``BakeRig`` gathers what every bake stage needs (mesh arrays, skeleton, skin, clips, the
instancing nodes). ``PoseSpaceBinding`` ties the spec's controls to nodes and targets:

* rotation control on joint ``j``: the value is the joint's local rotation relative to its
  rest rotation, ``q_rel = q_rest^-1 * q_local`` (a rotation in the joint's rest frame, so
  the twist axis is a local axis of the joint);
* translation control: ``t_local - t_rest`` (model units);
* scalar control: an existing morph target's weight on the mesh node minus its default
  (rest) weight.

For weighted PSD, ``skin_weights`` gives each vertex's weight per control: the sum of the
vertex's skin weights on that control's joint (0 for joints outside the skin), and 1 for
scalar controls, which act on the whole mesh.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from psdbake.bake.spec.model import ControlSpec, Spec
from psdbake.errors import GltfError, InputError
from psdbake.gltf.document import Document
from psdbake.names import did_you_mean
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.rig.clips import Clip, read_clips
from psdbake.rig.evaluate import morph_weights
from psdbake.rig.mesh import MeshData, find_mesh, read_mesh
from psdbake.rig.rotation_math import scipy_inverse, scipy_normalized, scipy_product
from psdbake.rig.skeleton import NodePose, Skeleton, Skin, find_node, read_skeleton, read_skin


@dataclass(frozen=True)
class BakeRig:
    doc: Document
    mesh: MeshData
    skeleton: Skeleton
    skin: Skin
    clips: list[Clip]

    @property
    def mesh_node(self) -> int:
        """The node whose morph weights drive the mesh (the first instancing node)."""
        return self.mesh.nodes[0]

    @property
    def influences(self) -> tuple[np.ndarray, np.ndarray]:
        """(JOINTS (V, K) skin-joint slots, WEIGHTS (V, K)): a bake rig is always skinned
        (:func:`load_rig` refuses a mesh without them)."""
        joints, weights = self.mesh.joints, self.mesh.weights
        assert joints is not None and weights is not None
        return joints, weights

    def bbox_diagonal(self) -> float:
        p = self.mesh.positions
        return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0))) if len(p) else 0.0


def load_rig(doc: Document, mesh_ref: int | str) -> BakeRig:
    """Resolve the mesh to bake; it must be skinned and instanced by a node."""
    index = find_mesh(doc, mesh_ref)
    extras = doc.json["meshes"][index].get("extras", {})
    if not isinstance(extras, dict):
        raise GltfError(
            f"mesh {index}'s extras is a {type(extras).__name__}, not an object; "
            "psdbake keeps targetNames and its driver metadata there",
            path=doc.path,
        )
    mesh = read_mesh(doc, index)
    if not mesh.nodes:
        raise GltfError(f"mesh {mesh.name!r} is not used by any node", path=doc.path)
    if mesh.skin is None or mesh.joints is None or mesh.weights is None:
        raise GltfError(
            f"mesh {mesh.name!r} is not skinned (no skin on its nodes or no JOINTS_0/"
            "WEIGHTS_0); psdbake bakes correctives for skinned meshes",
            path=doc.path,
        )
    skeleton = read_skeleton(doc)
    return BakeRig(doc, mesh, skeleton, read_skin(doc, mesh.skin), read_clips(doc))


@dataclass(frozen=True)
class ControlBinding:
    """One spec control resolved: ``kind``, ``node`` (rotation/translation) or ``target``."""

    spec: ControlSpec
    name: str
    kind: str
    node: int | None
    target: int | None


@dataclass(frozen=True)
class PoseSpaceBinding:
    space: PoseSpace
    controls: tuple[ControlBinding, ...]

    def values(self, rig: BakeRig, pose: NodePose) -> list[np.ndarray]:
        """Per-control raw values at every frame of ``pose`` (see the module docstring)."""
        out: list[np.ndarray] = []
        weights = None
        # every rotation control's q_rest^-1 q_local in one scipy call (per control, its
        # fixed cost was most of a 67-joint rig's sampling); row for row the same bits
        nodes = [int(c.node) for c in self.controls if c.kind == "rotation" and c.node is not None]
        rotations = iter(
            relative_rotations(rig.skeleton.rest_rotation[nodes], pose.rotation[:, nodes])
            if nodes
            else ()
        )
        for c in self.controls:
            if c.kind == "rotation":
                out.append(next(rotations))
            elif c.kind == "translation":
                out.append(pose.translation[:, c.node] - rig.skeleton.rest_translation[c.node])
            else:
                if weights is None:
                    weights = morph_weights(rig.mesh, rig.skeleton, pose, rig.mesh_node)
                out.append(weights[:, c.target] - self.rest_value(rig, c))
        return out

    @staticmethod
    def rest_value(rig: BakeRig, control: ControlBinding) -> float:
        """A scalar control's value at rest (the mesh node's default weight), so that,
        like rotations and translations, scalar features are offsets from rest."""
        default = rig.skeleton.default_weights.get(rig.mesh_node, rig.mesh.default_weights)
        return float(np.asarray(default)[control.target])

    def features(self, rig: BakeRig, pose: NodePose) -> np.ndarray:
        """Pose-space features (T, D) of every frame of ``pose``."""
        return self.space.features(self.values(rig, pose))

    def skin_weights(self, rig: BakeRig) -> np.ndarray:
        """(V, C) weight of each control at each vertex, for weighted PSD."""
        mesh = rig.mesh
        out = np.zeros((mesh.vertex_count, len(self.controls)))
        joint_slot = {int(n): j for j, n in enumerate(rig.skin.joints)}
        for ci, c in enumerate(self.controls):
            if c.kind == "scalar":
                out[:, ci] = 1.0
                continue
            slot = None if c.node is None else joint_slot.get(c.node)
            if slot is not None and mesh.joints is not None and mesh.weights is not None:
                out[:, ci] = np.where(mesh.joints == slot, mesh.weights, 0.0).sum(axis=1)
        return out


def relative_rotations(rest: np.ndarray, local: np.ndarray) -> list[np.ndarray]:
    """:func:`relative_rotation` of C controls at once: rest (C, 4), local (T, C, 4); per
    control the (T, 4) values."""
    q = relative_rotation(rest[None], local)
    return [q[:, i] for i in range(rest.shape[0])]


def relative_rotation(rest: np.ndarray, local: np.ndarray) -> np.ndarray:
    """q_rest^-1 * q_local for quaternions (x, y, z, w); rest (4,), local (T, 4): a rotation
    control's value (see the module docstring). scipy's ``Rotation`` arithmetic on whole
    arrays (its bits, :mod:`psdbake.rig.rotation_math`), broadcast."""
    return scipy_product(scipy_inverse(scipy_normalized(rest)), scipy_normalized(local))


def bind_pose_space(spec: Spec, rig: BakeRig) -> PoseSpaceBinding:
    """The spec's controls (or ``all``: every skin joint, rotvec) bound to the rig."""
    controls = spec.controls
    if controls == "all":
        controls = [ControlSpec(joint=int(j)) for j in rig.skin.joints]
    bindings: list[ControlBinding] = []
    psd_controls: list[Control] = []
    for i, c in enumerate(controls):
        where = f"controls[{i}]"
        if c.kind == "scalar":
            if len(rig.mesh.nodes) > 1:
                # one curve per mesh: instances could carry different morph weights
                raise spec.error(
                    f"{where}.morph_weight",
                    "a morph_weight control needs a mesh "
                    f"used by one node; {rig.mesh.name!r} is used by nodes "
                    f"{rig.mesh.nodes}",
                )
            assert c.morph_weight is not None  # c.kind == "scalar"
            target = find_target(rig.mesh, c.morph_weight, spec, f"{where}.morph_weight")
            name = f"morph:{rig.mesh.target_names[target]}"
            binding = ControlBinding(c, name, "scalar", None, target)
        else:
            try:
                node = find_node(rig.skeleton, c.ref)
            except GltfError as exc:
                raise spec.error(where, exc.message) from None
            base = rig.skeleton.names[node]
            name = base if c.kind == "rotation" else f"translation:{base}"
            binding = ControlBinding(c, name, c.kind, node, None)
        if any(b.name == binding.name for b in bindings):
            raise spec.error(where, f"control {binding.name!r} is listed twice")
        bindings.append(binding)
        try:
            control = Control(
                binding.name,
                kind=binding.kind,
                parameterization=c.rotation,
                twist_axis=c.twist_axis if isinstance(c.twist_axis, str) else _axis3(c.twist_axis),
                scale=c.scale,
            )
        except InputError as exc:
            raise spec.error(where, exc.message) from None
        psd_controls.append(control)
    return PoseSpaceBinding(PoseSpace(psd_controls), tuple(bindings))


def find_target(mesh: MeshData, ref: int | str, spec: Spec, where: str) -> int:
    """Index of an existing morph target by name or index, or a SpecError naming ``where``."""
    names = mesh.target_names
    if isinstance(ref, int) and not isinstance(ref, bool):
        if 0 <= ref < len(names):
            return ref
        raise spec.error(
            where, f"morph target {ref} out of range (mesh {mesh.name!r} has {len(names)})"
        )
    if ref in names:
        return names.index(ref)
    shown = ", ".join(names) if names else "none"
    hint = did_you_mean(ref, names)
    raise spec.error(
        where, f"mesh {mesh.name!r} has no morph target {ref!r}{hint} (targets: {shown})"
    )


def _axis3(axis: Sequence[float]) -> tuple[float, float, float]:
    """A spec twist axis as a 3-tuple (the spec model checks it has three components)."""
    x, y, z = axis
    return (x, y, z)

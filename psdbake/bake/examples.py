"""Example poses and their bind-space correctives.

A sculpt is the posed mesh as the artist wants it at the example pose, in psdbake's vertex
order and in the same (world) space ``psdbake pose`` writes. glTF applies morph targets
before skinning, so the sculpt is pulled back through linear blend skinning: per vertex
``A_i = sum_j w_ij M_j`` is affine, and the bind-space corrective is
``e_i = L_i^-1 (s_i - A_i [b_i; 1])`` with ``L_i`` the 3x3 part of ``A_i`` and ``b_i`` the
morphed bind position at that pose (``p_i + sum_t m_t T_ti``). Near-singular ``L_i`` (strong
twists) are regularized by :func:`psdbake.rig.skinning.invert_lbs` and reported.

An example given as ``corrective: {morph_target: ...}`` uses that target's POSITION deltas as
they are (already bind space).

Deltas shorter than ``NOISE_FLOOR`` x tolerance are set to exactly zero: a sculpt file
stores positions to finite precision, and without the floor every vertex of the mesh would
carry a tiny inverted rounding error, defeating sparse storage. 1% of the tolerance is
1e-6 of the bounding-box diagonal with ``tolerance: auto``, above the 5e-7 rounding of an
OBJ written with 6 decimals (Blender's default) for meshes of a unit or more (measured on
the elbow fixture: 408 sculpted vertices kept, where a floor of 0.1% kept 888, the rest
noise). The floor's cost is bounded by that fraction of the tolerance and is included in
the reported residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psdbake.bake import sculpt_checks
from psdbake.bake.rigging import BakeRig, find_target
from psdbake.bake.spec import ExampleSpec, PoseSpec, Spec, joint_rotation
from psdbake.errors import GltfError, InputError, SpecError
from psdbake.rig.clips import find_clip, sample_clip
from psdbake.rig.evaluate import morph_weights, morphed_positions
from psdbake.rig.skeleton import NodePose, find_node, joint_matrices
from psdbake.rig.skinning import InversionReport, invert_lbs, lbs

NOISE_FLOOR = 1e-2


@dataclass(frozen=True)
class Example:
    """A resolved example: its pose (one frame), bind-space corrective (V, 3) and where
    it came from (``source``: the sculpt path or ``morph_target:<name>``)."""

    name: str
    pose: NodePose
    corrective: np.ndarray
    source: str
    sculpt: np.ndarray | None
    inversion: InversionReport | None
    notes: tuple[str, ...] = ()  # warnings from reading the sculpt (bake.sculpt_checks)


def resolve_pose(pose: PoseSpec, rig: BakeRig, spec: Spec, where: str) -> NodePose:
    """The example's pose: the clip at its time (or the rest pose), then the listed joints'
    local rotations/translations and morph weights set over it."""

    def fail(exc: GltfError | InputError, field: str) -> SpecError:
        return spec.error(f"{where}.{field}", exc.message)

    skeleton = rig.skeleton
    if pose.animation is not None:
        try:
            clip = find_clip(rig.clips, pose.animation)
        except GltfError as exc:
            raise fail(exc, "animation") from None
        result = sample_clip(skeleton, clip, np.array([pose.clip_time()]))
    else:
        result = skeleton.rest_pose()
    for ref, rotation in pose.joints.items():
        try:
            node = find_node(skeleton, ref)
            quat = joint_rotation(rotation).local(skeleton.rest_rotation[node])
        except (GltfError, InputError) as exc:
            raise fail(exc, f"joints.{ref}") from None
        result = result.with_rotation(node, quat)
    for ref, offset in pose.translations.items():
        try:
            node = find_node(skeleton, ref)
        except GltfError as exc:
            raise fail(exc, f"translations.{ref}") from None
        result = result.with_translation(node, np.asarray(offset, dtype=np.float64))
    if pose.morph_weights:
        weights = morph_weights(rig.mesh, skeleton, result, rig.mesh_node)[0].copy()
        for ref, value in pose.morph_weights.items():
            weights[find_target(rig.mesh, ref, spec, f"{where}.morph_weights.{ref}")] = value
        result = result.with_weights(rig.mesh_node, weights)
    return result


def skinning_at(rig: BakeRig, pose: NodePose) -> tuple[np.ndarray, np.ndarray]:
    """(joint matrices (J, 4, 4), morphed bind positions (V, 3)) at a one-frame pose."""
    mats = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))[0]
    base = morphed_positions(
        rig.mesh, morph_weights(rig.mesh, rig.skeleton, pose, rig.mesh_node)[0]
    )
    return mats, base


def resolve_example(
    example: ExampleSpec, index: int, rig: BakeRig, spec: Spec, tolerance: float
) -> Example:
    where = f"examples[{index}]"
    pose = resolve_pose(example.pose, rig, spec, f"{where}.pose")
    mesh = rig.mesh
    if example.corrective is not None:
        target = find_target(
            mesh, example.corrective.morph_target, spec, f"{where}.corrective.morph_target"
        )
        delta = mesh.targets[target].get("POSITION", np.zeros_like(mesh.positions)).copy()
        return Example(
            example.name, pose, delta, f"morph_target:{mesh.target_names[target]}", None, None
        )
    sculpt_path = (spec.path.parent / example.sculpt).resolve()
    mats, base = skinning_at(rig, pose)
    sculpt, notes = sculpt_checks.load_sculpt(
        sculpt_path,
        rig,
        lbs(base, mesh.joints, mesh.weights, mats),
        example.name,
        NOISE_FLOOR * tolerance,
        lambda message: spec.error(f"{where}.sculpt", message),
    )
    delta, report = invert_lbs(
        sculpt, base, mesh.joints, mesh.weights, mats, floor=NOISE_FLOOR * tolerance
    )
    return Example(example.name, pose, delta, str(sculpt_path), sculpt, report, tuple(notes))


def residual(rig: BakeRig, example: Example, delta: np.ndarray) -> float:
    """Max vertex distance between the sculpt and the mesh posed with ``delta`` (model units).

    For a morph-target example, the reference is the pose with its own corrective. Posed
    exactly where ``delta`` or the example's corrective is non-zero; elsewhere both are zero
    and the distance is the sculpt's unmatched residual, which the inversion measured
    (``InversionReport.zero_residual``).
    """
    moved = np.flatnonzero(np.any(delta != 0, axis=1) | np.any(example.corrective != 0, axis=1))
    mats, base = skinning_at(rig, example.pose)
    mesh = rig.mesh
    j, w = mesh.joints[moved], mesh.weights[moved]
    result = lbs(base[moved] + delta[moved], j, w, mats)
    if example.sculpt is not None:
        reference = example.sculpt[moved]
    else:
        reference = lbs(base[moved] + example.corrective[moved], j, w, mats)
    inside = float(np.max(np.linalg.norm(result - reference, axis=1), initial=0.0))
    outside = example.inversion.zero_residual if example.inversion is not None else 0.0
    return max(inside, outside)

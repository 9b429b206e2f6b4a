"""Wrong-angle and unit checks: each sculpt against the mesh skinned along its joints' own
rotations, and angles whose size suggests radians where degrees are meant.

**Wrong angle** (:func:`check_angles`, an error even without ``--strict``). For a sculpted
example, every joint that its pose turns (a control with a rest-relative rotation over
:data:`MIN_TURN_DEG`, or a joint its ``pose.joints`` lists) has the rest-relative rotation
``r = q_rest^-1 q`` = ``theta0`` degrees about the unit axis ``a``. The mesh is skinned with
that joint turned ``theta`` about ``a`` (the spec's own rotation) and, when the clips rotate
the joint about another axis, about its main axis ``m`` (:mod:`psdbake.rig.joint_motion`),
``theta`` every :data:`SWEEP_STEP_DEG` over [-180, 180] and then every
:data:`REFINE_STEP_DEG` around the best, every other joint as in the example's pose. With
``own`` the sculpt's rms distance (model units, over the vertex sample of
:func:`pose_sample`) to the mesh skinned at its own pose, a sweep angle whose rms is under
:data:`BETTER_FIT` x ``own`` and more than :data:`ANGLE_SLACK_DEG` from ``theta0`` means the
sculpt was made at that angle: the error names it (and, when it is ``theta0`` read as
radians, says so). Skipped when ``own`` is within the tolerance (the sculpt fits its pose).

**Units** (:func:`unit_hints`, warnings). A written rotation of 0 < angle <=
:data:`RADIAN_LIKE_DEG` degrees (2 pi: what a radian value typed as degrees gives) is named
with its value read as radians. ``solver.sigma`` over :data:`MAX_ROTATION_DISTANCE` (2 pi,
the largest distance between two rotation vectors) with only rotation controls is beyond
any pose-space distance: sigma is in radians there, and the hint gives the radian value of
the same number of degrees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from psdbake.bake.examples.correctives import Example
from psdbake.bake.spec.model import Spec, joint_rotation
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding
from psdbake.errors import PsdbakeError, SpecError
from psdbake.rig.evaluate import morph_weights, morphed_positions
from psdbake.rig.joint_motion import joint_motions
from psdbake.rig.skeleton import NodePose, find_node, joint_matrices
from psdbake.rig.skinning import lbs

#: a sweep angle "fits much better" when its rms is under this share of the own pose's
BETTER_FIT = 0.5
#: ... and lies more than this (degrees) from the example's angle
ANGLE_SLACK_DEG = 5.0
#: coarse and fine sweep steps, degrees
SWEEP_STEP_DEG = 2.5
REFINE_STEP_DEG = 0.25
#: a control turned less than this (degrees) from rest is not swept
MIN_TURN_DEG = 1.0
#: most vertices compared
SAMPLE = 4096
#: a written angle of at most this many degrees looks like radians (2 pi)
RADIAN_LIKE_DEG = 2.0 * math.pi
#: the largest distance between two rotation vectors, radians (|v1 - v2| <= 2 pi)
MAX_ROTATION_DISTANCE = 2.0 * math.pi
#: a main axis within this angle (degrees) of the spec's axis is not swept again
SAME_AXIS_DEG = 5.0
#: frames x nodes per batch of swept poses (bounds memory on large skeletons)
BATCH_ELEMENTS = 2_000_000


def pose_sample(count: int, examples: Sequence[Example]) -> np.ndarray:
    """Up to SAMPLE vertex indices: the ones the sculpts move most and an even spread."""
    if count <= SAMPLE:
        return np.arange(count)
    even = np.unique(np.linspace(0, count - 1, SAMPLE // 2).astype(np.int64))
    moved = np.zeros(count)
    for e in examples:
        if e.corrective is not None:
            np.maximum(moved, np.linalg.norm(e.corrective, axis=1), out=moved)
    return np.union1d(even, np.argpartition(-moved, SAMPLE // 2)[: SAMPLE // 2])


def check_angles(
    rig: BakeRig,
    spec: Spec,
    binding: PoseSpaceBinding,
    examples: Sequence[Example],
    tolerance: float,
) -> None:
    """SpecError for the first sculpt that another angle of its own joints fits much
    better (see the module docstring)."""
    sculpted = [(k, e) for k, e in enumerate(examples) if e.sculpt is not None]
    if not sculpted:
        return
    idx = pose_sample(rig.mesh.vertex_count, [e for _, e in sculpted])
    skeleton = rig.skeleton
    controls = {c.node for c in binding.controls if c.kind == "rotation" and c.node is not None}
    motions = joint_motions(skeleton, sorted(controls | _listed(rig, spec)), rig.clips)
    for k, e in sculpted:
        assert e.sculpt is not None
        sculpt = np.asarray(e.sculpt[idx], dtype=np.float64)
        own = _rms(sculpt - _skinned(rig, e.pose, idx)[0])
        if own <= tolerance:
            continue
        listed = _listed(rig, spec, k)
        for node in sorted(controls | listed):
            axis, theta0 = _turn(skeleton.rest_rotation[node], e.pose.rotation[0, node])
            if theta0 < MIN_TURN_DEG and node not in listed:
                continue
            axes = [("its pose's rotation axis", axis, True)]
            main = motions[node].main if node in motions else None
            if main is not None and _apart(axis, np.asarray(main.axis)):
                axes.append((f"its main axis in {main.clip}", np.asarray(main.axis), False))
            for label, about, same_axis in axes:
                theta, best = _sweep(rig, e.pose, node, about, sculpt, idx)
                # about another axis any angle is another pose; about its own, 5° away
                if best < BETTER_FIT * own and (
                    not same_axis or abs(theta - theta0) > ANGLE_SLACK_DEG
                ):
                    fit = (skeleton.names[node], label, about, theta, theta0, best, own)
                    raise _wrong_angle(spec, k, e.name, fit)


def _wrong_angle(spec: Spec, k: int, name: str, fit: tuple) -> SpecError:
    """The error for example ``k``; ``fit`` = (joint, axis label, axis, best angle, the
    pose's angle (degrees), best rms, own rms)."""
    joint, label, axis, theta, theta0, best, own = fit
    about = ", ".join(f"{v:.3f}" for v in axis)
    hint = ""
    if (
        0 < theta0 <= RADIAN_LIKE_DEG
        and abs(math.degrees(theta0) - abs(theta)) < 2 * ANGLE_SLACK_DEG
    ):
        hint = (
            f"; its {theta0:.4g}° looks like radians ({theta0:.4g} rad = "
            f"{math.degrees(theta0):.0f}°): the rotation text forms take degrees"
        )
    return spec.error(
        f"examples[{k}].pose",
        f"example {name!r}: the sculpt looks posed with {joint} at {theta:.0f}° about {label} "
        f"(local {about}), not at its pose's {theta0:.3g}° (rms {best:.3g} against "
        f"{own:.3g}){hint}; sculpt at the example's pose (psdbake pose prints it), or "
        "give the angle the sculpt was made at",
    )


def _listed(rig: BakeRig, spec: Spec, k: int | None = None) -> set[int]:
    """Nodes named in example ``k``'s pose.joints (every example's when k is None)."""
    out = set()
    for ex in spec.examples if k is None else [spec.examples[k]]:
        for ref in ex.pose.joints:
            try:
                out.add(find_node(rig.skeleton, ref))
            except PsdbakeError:
                continue
    return out


def _turn(rest: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, float]:
    """(unit axis, degrees) of the rest-relative rotation ``rest^-1 * local``."""
    from scipy.spatial.transform import Rotation

    v = (Rotation.from_quat(rest).inv() * Rotation.from_quat(local)).as_rotvec()
    angle = float(np.linalg.norm(v))
    return (v / angle if angle > 1e-12 else np.array([1.0, 0.0, 0.0])), math.degrees(angle)


def _apart(a: np.ndarray, b: np.ndarray) -> bool:
    return abs(float(np.dot(a, b))) < math.cos(math.radians(SAME_AXIS_DEG))


def _sweep(
    rig: BakeRig, pose: NodePose, node: int, axis: np.ndarray, sculpt: np.ndarray, idx: np.ndarray
) -> tuple[float, float]:
    """(angle in degrees, rms) of the best fit of ``sculpt`` over turns of ``node`` about
    ``axis`` (rest-relative), coarse then fine."""
    coarse = np.arange(-180.0, 180.0, SWEEP_STEP_DEG)
    errors = _errors(rig, pose, node, axis, coarse, sculpt, idx)
    centre = float(coarse[int(np.argmin(errors))])
    fine = centre + np.arange(-SWEEP_STEP_DEG, SWEEP_STEP_DEG + 1e-9, REFINE_STEP_DEG)
    errors = _errors(rig, pose, node, axis, fine, sculpt, idx)
    k = int(np.argmin(errors))
    return float((fine[k] + 180.0) % 360.0 - 180.0), float(errors[k])


def _errors(
    rig: BakeRig,
    pose: NodePose,
    node: int,
    axis: np.ndarray,
    degrees: np.ndarray,
    sculpt: np.ndarray,
    idx: np.ndarray,
) -> np.ndarray:
    """rms distance (model units) of ``sculpt`` to the mesh skinned with ``node`` turned
    each of ``degrees`` about ``axis`` from its rest rotation, in batches of poses."""
    from scipy.spatial.transform import Rotation

    rest = Rotation.from_quat(rig.skeleton.rest_rotation[node])
    quats = (rest * Rotation.from_rotvec(np.radians(degrees)[:, None] * axis)).as_quat()
    step = max(1, BATCH_ELEMENTS // max(1, rig.skeleton.node_count))
    out = []
    for s in range(0, len(degrees), step):
        part = quats[s : s + step]
        frames = _frames(pose, node, part)
        out += [_rms(sculpt - p) for p in _skinned(rig, frames, idx)]
    return np.asarray(out)


def _frames(pose: NodePose, node: int, quats: np.ndarray) -> NodePose:
    """``pose`` (one frame) repeated, with ``node``'s local rotation ``quats`` (T, 4)."""
    t = len(quats)
    rotation = np.repeat(pose.rotation[:1], t, axis=0)
    rotation[:, node] = quats
    rest_matrix = None if pose.use_rest_matrix is None else pose.use_rest_matrix.copy()
    if rest_matrix is not None:
        rest_matrix[node] = False
    return NodePose(
        np.repeat(pose.translation[:1], t, axis=0),
        rotation,
        np.repeat(pose.scale[:1], t, axis=0),
        {n: np.repeat(w[:1], t, axis=0) for n, w in pose.weights.items()},
        rest_matrix,
    )


def _skinned(rig: BakeRig, pose: NodePose, idx: np.ndarray) -> list[np.ndarray]:
    """The mesh at ``idx`` skinned at every frame of ``pose``: T arrays (len(idx), 3)."""
    mesh = rig.mesh
    assert mesh.joints is not None and mesh.weights is not None  # a BakeRig is skinned
    mats = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))
    # the swept poses share the example's morph weights: morph once
    base = morphed_positions(mesh, morph_weights(mesh, rig.skeleton, pose, rig.mesh_node)[0])
    joints, weights, base = mesh.joints[idx], mesh.weights[idx], base[idx]
    # a few hundred poses of a vertex sample: a loop over poses, not over vertices
    return [lbs(base, joints, weights, mats[t]) for t in range(pose.frames)]


def _rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1)))) if d.size else 0.0


# ----------------------------------------------------------------------------- units
def unit_hints(spec: Spec, binding: PoseSpaceBinding) -> list[str]:
    """Warnings for written angles and a sigma whose size suggests radians for degrees."""
    notes = []
    for k, ex in enumerate(spec.examples):
        for ref, value in ex.pose.joints.items():
            try:
                jr = joint_rotation(value)
            except PsdbakeError:
                continue
            angle = (
                abs(jr.rig.angle_deg)
                if jr.rig is not None
                else math.degrees(float(np.linalg.norm(jr.rotation.as_rotvec())))
            )
            if 0.0 < angle <= RADIAN_LIKE_DEG:
                text = jr.text or "its rotation"
                notes.append(
                    f"{_where(spec, f'examples[{k}].pose.joints.{ref}')}: example {ex.name!r} "
                    f"turns {ref} only {angle:.4g}° ({text}): the "
                    f"rotation forms take degrees; {angle:.4g} radians would be "
                    f"{math.degrees(angle):.0f}°"
                )
    sigma = spec.solver.sigma
    kinds = {c.kind for c in binding.controls}
    if sigma != "auto" and kinds == {"rotation"} and float(sigma) > MAX_ROTATION_DISTANCE:
        notes.append(
            f"{_where(spec, 'solver.sigma')}: sigma {float(sigma):g} is "
            f"beyond any distance between rotations (at most 2π = {MAX_ROTATION_DISTANCE:.3g} "
            f"in the pose space, radians): sigma is in radians; {float(sigma):g}° is "
            f"{math.radians(float(sigma)):.3g}"
        )
    return notes


def _where(spec: Spec, field: str) -> str:
    """``spec.yaml:LINE: field`` (the prefix of ``spec.error``'s message)."""
    return spec.error(field, "").message.removesuffix(": ")

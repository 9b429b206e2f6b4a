"""Wrong-angle and unit checks: each sculpt against the mesh skinned along its joints' own
rotations, and angles whose size suggests radians where degrees are meant.

**Wrong angle** (:func:`check_angles`, an error even without ``--strict``). For a sculpted
example, every joint that its pose turns (a control with a rest-relative rotation over
:data:`MIN_TURN_DEG`, or a joint its ``pose.joints`` lists) has the rest-relative rotation
``r = q_rest^-1 q`` = ``theta0`` degrees about the unit axis ``a``. The mesh is skinned with
that joint turned ``theta`` about ``a`` (the spec's own rotation) and, when the clips rotate
the joint about another axis, about its main axis ``m`` (:mod:`psdbake.rig.bones`),
``theta`` every :data:`SWEEP_STEP_DEG` over [-180, 180] and then every
:data:`REFINE_STEP_DEG` around the best, every other joint as in the example's pose (the
joint's subtree turns rigidly, so one skinning of the sample serves the whole sweep). With
``own`` the sculpt's rms distance (model units, over the vertex sample of
:func:`pose_sample`) to the mesh skinned at its own pose, a sweep angle whose rms is under
:data:`BETTER_FIT` x ``own`` and (about ``a``) more than :data:`ANGLE_SLACK_DEG` from
``theta0`` means the sculpt was made at that angle: the error names it (and, when it is
``theta0`` read as radians, says so). Skipped when ``own`` is within the tolerance (the
sculpt fits its pose). Cost: one skinning of the sample per example, sums over it per joint
pair of each vertex's influences, then O(1) per joint, axis and swept angle, every joint
and axis of an example in one batched pass (:mod:`psdbake.bake.examples.sweep`).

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
from psdbake.bake.examples.sweep import SubtreeSplits, sweep
from psdbake.bake.spec.model import Spec, joint_rotation
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding
from psdbake.errors import PsdbakeError, SpecError
from psdbake.psd.quaternions import quat_log, quat_multiply
from psdbake.rig.bones import joint_motions
from psdbake.rig.skeleton import find_node

#: a sweep angle "fits much better" when its rms is under this share of the own pose's.
#: Measured: sculpts made at another angle of the same joint give 1e-8 to 0.016 (the knee
#: at 60° for 90°, at 90° for 1.5708°, the elbow at rest, at 45° for 84° and 120°); a
#: 3-bone chain sculpted with the intrinsic reading of its Euler angles gives 0.47 about
#: one joint's axis (another mistake, that pose_checks names): 0.2 tells them apart
BETTER_FIT = 0.2
#: ... and lies more than this (degrees) from the example's angle
ANGLE_SLACK_DEG = 5.0
#: coarse and fine sweep steps, degrees (72 then 41 poses)
SWEEP_STEP_DEG = 5.0
REFINE_STEP_DEG = 0.25
#: a control turned less than this (degrees) from rest is not swept
MIN_TURN_DEG = 1.0
#: most vertices compared (the most moved half, and an even spread)
SAMPLE = 4096
#: a written angle of at most this many degrees looks like radians (2 pi)
RADIAN_LIKE_DEG = 2.0 * math.pi
#: the largest distance between two rotation vectors, radians (|v1 - v2| <= 2 pi)
MAX_ROTATION_DISTANCE = 2.0 * math.pi
#: a main axis within this angle (degrees) of the spec's axis is not swept again
SAME_AXIS_DEG = 5.0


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
    better (see the module docstring). Per example, every swept joint and axis together:
    one skinning of the sample, then the sweeps of all of them in one batched pass."""
    sculpted = [(k, e) for k, e in enumerate(examples) if e.sculpt is not None]
    if not sculpted:
        return
    idx = pose_sample(rig.mesh.vertex_count, [e for _, e in sculpted])
    skeleton = rig.skeleton
    controls = {c.node for c in binding.controls if c.kind == "rotation" and c.node is not None}
    motions = joint_motions(skeleton, sorted(controls | _listed(rig, spec)), rig.clips)
    below: dict[int, np.ndarray] = {}  # the subtrees, found once for every example
    for k, e in sculpted:
        assert e.sculpt is not None
        listed = _listed(rig, spec, k)
        nodes = np.array(sorted(controls | listed), dtype=np.int64)
        if not nodes.size:
            continue
        axes, theta0 = _turns(skeleton.rest_rotation[nodes], e.pose.rotation[0, nodes])
        keep = [i for i, n in enumerate(nodes.tolist()) if theta0[i] >= MIN_TURN_DEG or n in listed]
        if not keep:
            continue
        sculpt = np.asarray(e.sculpt[idx], dtype=np.float64)
        splits = SubtreeSplits(rig, e.pose, nodes[keep], idx, below)
        own = _rms(sculpt - splits.at_pose())
        if own <= tolerance:
            continue  # the sculpt fits its own pose
        splits.fit(sculpt)
        # (split, joint, label, axis, the pose's angle or None: another axis)
        jobs: list[tuple[int, int, str, np.ndarray, float | None]] = []
        for p, i in enumerate(keep):
            node = int(nodes[i])
            jobs.append((p, node, "its pose's rotation axis", axes[i], float(theta0[i])))
            main = motions[node].main if node in motions else None
            if main is not None and _apart(axes[i], np.asarray(main.axis)):
                jobs.append((p, node, f"its main axis in {main.clip}", np.asarray(main.axis), None))
        which = np.array([j[0] for j in jobs], dtype=np.int64)
        about = np.array([j[3] for j in jobs])
        rest = skeleton.rest_rotation[nodes[keep]][which]
        theta, best = sweep(splits, which, rest, about, SWEEP_STEP_DEG, REFINE_STEP_DEG)
        for j, (_, node, label, axis, angle) in enumerate(jobs):
            # about another axis any angle is another pose; about its own, 5 degrees away
            if best[j] < BETTER_FIT * own and (
                angle is None or abs(theta[j] - angle) > ANGLE_SLACK_DEG
            ):
                pose_angle = float(theta0[keep[which[j]]])
                fit = (skeleton.names[node], label, axis, theta[j], pose_angle, best[j], own)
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


def _turns(rest: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit axes (P, 3), degrees (P,)) of the rest-relative rotations ``rest^-1 * local``
    of (P, 4) quaternion pairs; the x axis where there is no turn."""
    unit = [q / np.linalg.norm(q, axis=-1, keepdims=True) for q in (rest, local)]
    v = quat_log(quat_multiply(unit[0] * [-1.0, -1.0, -1.0, 1.0], unit[1]))
    angle = np.linalg.norm(v, axis=-1)
    turned = angle > 1e-12
    axes = np.where(turned[:, None], v / np.where(turned, angle, 1.0)[:, None], [1.0, 0.0, 0.0])
    return axes, np.degrees(angle)


def _apart(a: np.ndarray, b: np.ndarray) -> bool:
    return abs(float(np.dot(a, b))) < math.cos(math.radians(SAME_AXIS_DEG))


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

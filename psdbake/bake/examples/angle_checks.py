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
sculpt fits its pose). Cost: one skinning of the sample per (example, joint), then O(1) per
swept angle (:class:`SubtreeSplit`).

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
from psdbake.rig.bones import joint_motions
from psdbake.rig.evaluate import morph_weights, morphed_positions
from psdbake.rig.skeleton import NodePose, Skeleton, compose_trs, find_node, joint_matrices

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
        listed = _listed(rig, spec, k)
        own = None
        for node in sorted(controls | listed):
            rest = skeleton.rest_rotation[node]
            axis, theta0 = _turn(rest, e.pose.rotation[0, node])
            if theta0 < MIN_TURN_DEG and node not in listed:
                continue
            split = SubtreeSplit(rig, e.pose, node, idx)
            split.fit(sculpt)
            own = _rms(sculpt - split.at_pose()) if own is None else own
            if own <= tolerance:
                break  # the sculpt fits its own pose
            axes = [("its pose's rotation axis", axis, True)]
            main = motions[node].main if node in motions else None
            if main is not None and _apart(axis, np.asarray(main.axis)):
                axes.append((f"its main axis in {main.clip}", np.asarray(main.axis), False))
            for label, about, same_axis in axes:
                theta, best = _sweep(split, rest, about, sculpt)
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


class SubtreeSplit:
    """The mesh at the sample, skinned at the example's pose, split by one joint's subtree:
    ``x_v = a_v + b_v`` with ``a_v = sum_{k in subtree} w_vk M_k [p_v; 1]`` (the part that
    moves with the joint) and ``b_v`` the rest; ``s_v`` the subtree's weight sum. Turning
    the joint moves its subtree rigidly, by ``A = G(theta) G^-1`` in world space, so the
    swept mesh is ``A[:3, :3] a_v + s_v A[:3, 3] + b_v``: the sweep costs one skinning."""

    def __init__(self, rig: BakeRig, pose: NodePose, node: int, idx: np.ndarray) -> None:
        mesh, skeleton = rig.mesh, rig.skeleton
        assert mesh.joints is not None and mesh.weights is not None  # a BakeRig is skinned
        globals_ = skeleton.global_matrices(pose)[0]
        mats = joint_matrices(rig.skin, globals_[None])[0][:, :3, :]
        below = _subtree(skeleton, node)[np.asarray(rig.skin.joints, dtype=np.int64)]
        base = morphed_positions(mesh, morph_weights(mesh, skeleton, pose, rig.mesh_node)[0])
        homogeneous = np.column_stack([base[idx], np.ones(len(idx))])
        joints, weights = mesh.joints[idx], mesh.weights[idx]
        self.a, self.b = np.zeros((len(idx), 3)), np.zeros((len(idx), 3))
        self.s = np.zeros(len(idx))
        for k in np.flatnonzero(weights.any(axis=0)):  # influence slots in use: a handful
            x = weights[:, k, None] * np.einsum("vij,vj->vi", mats[joints[:, k]], homogeneous)
            moves = below[joints[:, k]]
            self.a[moves] += x[moves]
            self.b[~moves] += x[~moves]
            self.s += np.where(moves, weights[:, k], 0.0)
        parent = int(skeleton.parents[node])
        self.parent = globals_[parent] if parent >= 0 else np.eye(4)
        self.inverse = np.linalg.inv(globals_[node])
        self.translation, self.scale = pose.translation[0, node], pose.scale[0, node]

    def at_pose(self) -> np.ndarray:
        return self.a + self.b

    def fit(self, sculpt: np.ndarray) -> None:
        """Fix the sculpt (n, 3) that :meth:`rms` measures against: with ``c = sculpt - b``
        the swept squared distance ``sum_v |c_v - M a_v - s_v t|^2`` (``M``, ``t`` the
        linear part and translation of ``A``) needs only these sums, so each swept angle
        costs O(1) whatever the sample."""
        c = sculpt - self.b
        self.cc = float(np.sum(c * c))
        self.aa, self.ac = self.a.T @ self.a, self.a.T @ c  # (3, 3): sum a a^T, sum a c^T
        self.ss, self.sc, self.sa = float(self.s @ self.s), self.s @ c, self.s @ self.a

    def rms(self, quats: np.ndarray) -> np.ndarray:
        """(T,): the rms distance of the fitted sculpt to the mesh with the joint's local
        rotation set to each of ``quats`` (T, 4)."""
        t = len(quats)
        local = compose_trs(
            np.repeat(self.translation[None], t, axis=0),
            quats,
            np.repeat(self.scale[None], t, axis=0),
        )
        move = self.parent @ local @ self.inverse  # (T, 4, 4): the subtree's world motion
        m, shift = move[:, :3, :3], move[:, :3, 3]
        total = (
            self.cc
            + np.einsum("tki,tkj,ij->t", m, m, self.aa)  # |M a|^2
            + self.ss * np.einsum("ti,ti->t", shift, shift)  # |s t|^2
            - 2.0 * np.einsum("tij,ji->t", m, self.ac)  # c . M a
            - 2.0 * shift @ self.sc  # c . s t
            + 2.0 * np.einsum("ti,tij,j->t", shift, m, self.sa)  # M a . s t
        )
        return np.sqrt(np.maximum(total, 0.0) / len(self.s))


def _subtree(skeleton: Skeleton, node: int) -> np.ndarray:
    """(N,) bool: ``node`` and every node below it, in one pass over the topological order
    (parents first, so a node's parent is settled before it): linear in the node count,
    where a walk up one level at a time costs nodes x depth (a 100k-deep chain: 1e10)."""
    parents = skeleton.parents.tolist()
    inside = [False] * skeleton.node_count
    inside[node] = True
    for n in skeleton.order.tolist():
        p = parents[n]
        if p >= 0 and inside[p]:
            inside[n] = True
    return np.array(inside, dtype=bool)


def _sweep(
    split: SubtreeSplit, rest: np.ndarray, axis: np.ndarray, sculpt: np.ndarray
) -> tuple[float, float]:
    """(angle in degrees, rms) of the best fit of ``sculpt`` over turns of the joint about
    ``axis`` from its rest rotation ``rest``, coarse then fine."""
    coarse = np.arange(-180.0, 180.0, SWEEP_STEP_DEG)
    errors = _errors(split, rest, axis, coarse, sculpt)
    centre = float(coarse[int(np.argmin(errors))])
    fine = centre + np.arange(-SWEEP_STEP_DEG, SWEEP_STEP_DEG + 1e-9, REFINE_STEP_DEG)
    errors = _errors(split, rest, axis, fine, sculpt)
    k = int(np.argmin(errors))
    return float((fine[k] + 180.0) % 360.0 - 180.0), float(errors[k])


def _errors(
    split: SubtreeSplit, rest: np.ndarray, axis: np.ndarray, degrees: np.ndarray, sculpt: np.ndarray
) -> np.ndarray:
    """rms distance (model units) of ``sculpt`` to the mesh with the joint turned each of
    ``degrees`` about ``axis`` from its rest rotation."""
    from scipy.spatial.transform import Rotation

    turn = Rotation.from_rotvec(np.radians(degrees)[:, None] * axis)
    return split.rms((Rotation.from_quat(rest) * turn).as_quat())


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

"""Checks over the examples together, after every sculpt is read (warnings only, but for
:func:`check_pose_space`).

- **Wrong pose** (:func:`pose_warnings`). Each sculpt is compared with the mesh skinned at
  other poses: the rest pose, every other example's pose, the same Euler angles read
  intrinsically, and the same rotations absolute instead of rest-relative (or the reverse).
  When one of them is closer than :data:`BETTER_FIT` x the example's own pose, the warning
  names it. Otherwise, a corrective over :data:`LARGE_CORRECTIVE` x the largest skinning
  displacement is reported. Both run on at most
  :data:`~psdbake.bake.sculpts.checks.SAMPLE` vertices (the most displaced ones and an
  even spread).
- :func:`check_pose_space`: an example that only poses non-controls sits at rest in the
  pose space (an error).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from psdbake.bake.examples.correctives import Example
from psdbake.bake.sculpts.checks import SAMPLE, rms, spread
from psdbake.bake.spec.model import Spec
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding
from psdbake.errors import PsdbakeError
from psdbake.rig.evaluate import morph_weights, morphed_positions
from psdbake.rig.rotation import JointRotation, euler_intrinsic
from psdbake.rig.skeleton import NodePose, find_node, joint_matrices
from psdbake.rig.skinning import lbs

#: another pose "fits better" when its rms distance to the sculpt is under this share
BETTER_FIT = 0.5
#: a corrective larger than this multiple of the skinning's own displacement is reported
LARGE_CORRECTIVE = 2.0


def pose_warnings(
    rig: BakeRig,
    spec: Spec,
    examples: Sequence[Example],
    tolerance: float,
    moves: np.ndarray | None = None,
) -> list[str]:
    """Warnings for sculpts that fit another pose better, or whose corrective dwarfs the
    skinning's own motion (see the module docstring). ``examples`` are
    :class:`psdbake.bake.examples.correctives.Example` in spec order; ``moves`` (V,): per vertex the
    largest corrective length over the sculpted examples, when the caller has it
    (:func:`psdbake.bake.examples.correctives.resolve_examples`), else measured here."""
    sculpted = [(k, e) for k, e in enumerate(examples) if e.sculpt is not None]
    if not sculpted:
        return []
    rest = rig.skeleton.rest_pose()
    idx = _pose_sample(rig, [e for _, e in sculpted], moves)
    at_rest = _skinned(rig, rest, idx)
    posed = {k: _skinned(rig, e.pose, idx) for k, e in sculpted}
    notes = []
    for k, e in sculpted:
        assert e.sculpt is not None
        s = np.asarray(e.sculpt[idx], dtype=np.float64)
        own = rms(s - posed[k])
        if own <= tolerance:
            continue
        candidates = {"the rest pose": at_rest}
        candidates |= {
            f"the pose of example {examples[j].name!r}": posed[j] for j, _ in sculpted if j != k
        }
        for label, pose in _variants(rig, spec.examples[k].pose.joints, e.pose).items():
            candidates[label] = _skinned(rig, pose, idx)
        label, best = min(((n, rms(s - p)) for n, p in candidates.items()), key=lambda c: c[1])
        where = f"example {e.name!r} ({spec_line(spec, k)})"
        if best < BETTER_FIT * own:
            notes.append(
                f"{where}: the sculpt fits {label} better than its own (rms {best:.3g} "
                f"against {own:.3g}): was it sculpted at another pose?"
            )
            continue
        corr = float(np.linalg.norm(s - posed[k], axis=1).max())
        motion = float(np.linalg.norm(posed[k] - at_rest, axis=1).max())
        if corr > LARGE_CORRECTIVE * max(motion, tolerance):
            notes.append(
                f"{where}: the sculpt is up to {corr:.3g} from the skinned mesh at its pose, "
                f"{corr / max(motion, tolerance):.2g}x the skinning's own motion ({motion:.3g})"
                ": was it sculpted at this pose? (psdbake pose prints the pose it used)"
            )
    return notes


def _variants(rig: BakeRig, joints: dict, pose: NodePose) -> dict[str, NodePose]:
    """The example's pose with its rotations read another common way."""
    from psdbake.bake.spec.model import joint_rotation

    skeleton = rig.skeleton
    intrinsic, flipped = pose, pose
    any_euler = False
    for ref, value in joints.items():
        try:
            node = find_node(skeleton, ref)
        except PsdbakeError:
            return {}
        jr = joint_rotation(value)
        if jr.rig is not None:  # bend:/world_axis: start from rest however written
            continue
        rest = skeleton.rest_rotation[node]
        if jr.euler is not None:
            any_euler = True
            alt = JointRotation(euler_intrinsic(*jr.euler), jr.relative)
            intrinsic = intrinsic.with_rotation(node, alt.local(rest))
        other = JointRotation(jr.rotation, not jr.relative)
        flipped = flipped.with_rotation(node, other.local(rest))
    if not joints:
        return {}
    relative = any(joint_rotation(v).relative for v in joints.values())
    out = {
        "the same rotations taken as absolute (drop 'relative:')"
        if relative
        else "the same rotations taken relative to the rest rotation "
        "(write {relative: ...}, pose --joint NAME+=ROT)": flipped
    }
    if any_euler:
        out[
            "the same Euler angles read as intrinsic rotations (psdbake reads euler:X,Y,Z:XYZ "
            "as X first about the parent's fixed axes; for intrinsic angles reverse ORDER)"
        ] = intrinsic
    return out


def spec_line(spec: Spec, k: int) -> str:
    """Where example ``k`` is in the spec file (``spec.yaml:LINE``), for messages."""
    line = spec._lines.get(f"examples[{k}]")
    return f"{spec.path}:{line}" if line else str(spec.path)


def _pose_sample(
    rig: BakeRig, examples: Sequence[Example], moves: np.ndarray | None = None
) -> np.ndarray:
    """Up to SAMPLE vertices: the ones the sculpts move most, and an even spread."""
    count = rig.mesh.vertex_count
    if count <= SAMPLE:
        return np.arange(count)
    even = spread(count, SAMPLE // 2)
    moved = largest_move(count, examples) if moves is None else moves
    top = np.argpartition(-moved, SAMPLE // 2)[: SAMPLE // 2]
    return np.union1d(even, top)


def largest_move(count: int, examples: Sequence[Example]) -> np.ndarray:
    """(count,) per vertex the largest corrective length over ``examples`` (model units)."""
    moved = np.zeros(count)
    for e in examples:
        assert e.corrective is not None  # released only after the encode stage
        np.maximum(moved, np.linalg.norm(e.corrective, axis=1), out=moved)
    return moved


def _skinned(rig: BakeRig, pose: NodePose, idx: np.ndarray) -> np.ndarray:
    mesh = rig.mesh
    mats = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))[0]
    base = morphed_positions(mesh, morph_weights(mesh, rig.skeleton, pose, rig.mesh_node)[0])
    assert mesh.joints is not None and mesh.weights is not None  # a BakeRig is skinned
    return lbs(base[idx], mesh.joints[idx], mesh.weights[idx], mats)


def check_pose_space(
    spec: Spec, binding: PoseSpaceBinding, rig: BakeRig, examples: Sequence[Example]
) -> None:
    """An example whose pose-space value is the rest pose's although it poses joints: they
    are not controls. SpecError naming the example's line and the fix."""
    rest = binding.features(rig, rig.skeleton.rest_pose())[0]
    controlled = {c.node for c in binding.controls if getattr(c, "node", None) is not None}
    for k, e in enumerate(examples):
        pose = spec.examples[k].pose
        if not pose.joints and not pose.translations:
            continue
        if np.abs(binding.features(rig, e.pose)[0] - rest).max(initial=0.0) > 1e-12:
            continue
        loose = []
        for ref in [*pose.joints, *pose.translations]:
            try:
                node = find_node(rig.skeleton, ref)
            except PsdbakeError:
                continue
            if node not in controlled:
                loose.append(rig.skeleton.names[node])
        if loose:
            names = ", ".join(repr(n) for n in dict.fromkeys(loose))
            first = next(iter(dict.fromkeys(loose)))
            raise spec.error(
                f"examples[{k}].pose",
                f"example {e.name!r} poses {names}, which is not a control, so in the pose "
                f"space it is the rest pose; add '- joint: {first}' to controls, or pose a "
                "control joint",
            )

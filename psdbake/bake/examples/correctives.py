"""Example poses and their bind-space correctives.

A sculpt is the posed mesh as the artist wants it at the example pose, in psdbake's vertex
order and in the same (world) space ``psdbake pose`` writes. glTF applies morph targets
before skinning, so the sculpt is pulled back through linear blend skinning: per vertex
``A_i = sum_j w_ij M_j`` is affine, and the bind-space corrective is
``e_i = L_i^-1 (s_i - A_i [b_i; 1])`` with ``L_i`` the 3x3 part of ``A_i`` and ``b_i`` the
morphed bind position at that pose (``p_i + sum_t m_t T_ti``). Near-singular ``L_i`` (strong
twists) are regularized by :func:`psdbake.rig.inversion.invert_lbs_many` and reported.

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

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from psdbake.bake.sculpts import checks, seams
from psdbake.bake.sculpts import formats as sculpts
from psdbake.bake.spec.model import PoseSpec, Spec, joint_rotation
from psdbake.bake.spec.rigging import BakeRig, find_target
from psdbake.bake.threads import ordered_map, worker_count
from psdbake.errors import GltfError, InputError, PsdbakeError, SpecError
from psdbake.rig.bones import resolve_joint_rotation
from psdbake.rig.clips import find_clip, sample_clip
from psdbake.rig.evaluate import morph_weights, morphed_positions
from psdbake.rig.inversion import InversionReport, invert_lbs_many
from psdbake.rig.skeleton import NodePose, find_node, joint_matrices
from psdbake.rig.skinning import lbs

NOISE_FLOOR = 1e-2
#: ``tolerance: auto`` is at most this share of the smallest example's largest corrective
#: (so every sculpt is kept, however small: docs/defaults.md, "Tolerance")
SCULPT_SHARE = 0.1


@dataclass(frozen=True)
class Example:
    """A resolved example: its pose (one frame), bind-space corrective (V, 3) and where
    it came from (``source``: the sculpt path or ``morph_target:<name>``)."""

    name: str
    pose: NodePose
    corrective: np.ndarray | None  # None once the bake has no more use for it (released)
    source: str
    sculpt: np.ndarray | None
    inversion: InversionReport | None
    notes: tuple[str, ...] = ()  # warnings from reading the sculpt (psdbake.bake.sculpts.checks)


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
            jr = resolve_joint_rotation(joint_rotation(rotation), skeleton, node, rig.clips)
            quat = jr.local(skeleton.rest_rotation[node])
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


def resolve_examples(
    rig: BakeRig, spec: Spec, tolerance: float, moves: np.ndarray | None = None
) -> list[Example]:
    """Every example of the spec: poses resolved, sculpts read and checked
    (:func:`checks.load_sculpt`) and pulled back through the skin in one pass over
    the vertices (:func:`invert_lbs_many`, on
    :func:`worker_count` threads; the result does not depend on their number).
    ``moves`` (V,): filled with each vertex's largest corrective length over the sculpted
    examples (:func:`~psdbake.bake.examples.pose_checks.largest_move`'s bits, from the
    same pass), for :func:`~psdbake.bake.examples.pose_checks.pose_warnings`; left alone
    when no example has a sculpt. :func:`nothing_to_bake` when every sculpt is its pose."""
    mesh = rig.mesh
    # Row 0 zeros (the rest example's corrective), row 1 + i example i's: the solver's
    # layout, so the bake uses the block as it is (:func:`stacked_correctives`).
    block = np.zeros((1 + len(spec.examples), mesh.vertex_count, 3))
    if any(e.corrective is None for e in spec.examples):
        seams.seam_groups(rig)  # made once here, before the workers all want it
    # The examples are read on the worker threads, results (and the first error) in spec
    # order: each read is independent, so the notes and errors are the serial ones.
    read = ordered_map(
        lambda i: _read_example(i, rig, spec, tolerance, block), range(len(block) - 1)
    )
    out: list[Example] = []
    sculpted: list[tuple[int, Path, np.ndarray, np.ndarray, np.ndarray]] = []
    for i, (example, loaded) in enumerate(read):
        out.append(example)
        if loaded is not None:
            sculpted.append((i, *loaded))
    if not sculpted:
        return out
    assert mesh.joints is not None and mesh.weights is not None  # a BakeRig is skinned
    results = invert_lbs_many(
        [s[2] for s in sculpted],
        [s[4] for s in sculpted],
        mesh.joints,
        mesh.weights,
        np.stack([s[3] for s in sculpted]),
        floor=NOISE_FLOOR * tolerance,
        workers=worker_count(),
        out=[block[1 + s[0]] for s in sculpted],
        keep_condition=False,  # the report needs the summaries only
        moves=moves,
    )
    for (i, _, sculpt, _, _), (delta, report) in zip(sculpted, results, strict=True):
        sculpts.release_pages(sculpt)  # read whole by the pass; next read: the residual
        out[i] = replace(out[i], corrective=delta, sculpt=sculpt, inversion=report)
    if not any(e.corrective is None or e.corrective.any() for e in out):
        raise nothing_to_bake(spec, tolerance)  # here, so that check says it too
    return out


def _read_example(
    i: int, rig: BakeRig, spec: Spec, tolerance: float, block: np.ndarray
) -> tuple[Example, tuple[Path, np.ndarray, np.ndarray, np.ndarray] | None]:
    """Example i with its pose, and for a sculpt (path, sculpt, joint matrices, morphed
    base) read and checked (:func:`checks.load_sculpt`; its corrective comes from
    the inversion pass); a morph-target corrective is copied into ``block[1 + i]``."""
    example = spec.examples[i]
    mesh = rig.mesh
    pose = resolve_pose(example.pose, rig, spec, f"examples[{i}].pose")
    if example.corrective is None:
        assert example.sculpt is not None  # the spec model requires sculpt or corrective
        path = spec.path.parent / example.sculpt  # as the spec gave it: symlinks kept
        if not path.exists():
            raise _missing_sculpt(spec, i, path, example.sculpt)
        mats, base = skinning_at(rig, pose)
        sculpt, notes = checks.load_sculpt(
            path,
            rig,
            _posed_at(rig, mats, base),
            example.name,
            NOISE_FLOOR * tolerance,
            _sculpt_error(spec, i),
        )
        sculpts.release_pages(sculpt)  # read by the checks; the inversion reads it again
        shell = Example(example.name, pose, np.zeros((0, 3)), str(path), None, None, tuple(notes))
        return shell, (path, sculpt, mats, base)
    target = find_target(
        mesh, example.corrective.morph_target, spec, f"examples[{i}].corrective.morph_target"
    )
    if "POSITION" in mesh.targets[target]:
        block[1 + i] = mesh.targets[target]["POSITION"]
    source = f"morph_target:{mesh.target_names[target]}"
    return Example(example.name, pose, block[1 + i], source, None, None), None


def _posed_at(rig: BakeRig, mats: np.ndarray, base: np.ndarray) -> checks.Posed:
    """The mesh skinned with ``mats`` from ``base``, at the vertex indices asked for."""
    joints, weights = rig.influences

    def posed(rows: np.ndarray) -> np.ndarray:
        return lbs(base[rows], joints[rows], weights[rows], mats)

    return posed


def stacked_correctives(examples: list[Example]) -> np.ndarray | None:
    """The (1 + N, V, 3) block :func:`resolve_examples` keeps the correctives in (row 0
    zeros, example k at row 1 + k), or None when ``examples`` do not come from one."""
    if not examples or any(e.corrective is None for e in examples):
        return None
    block = examples[0].corrective.base  # type: ignore[union-attr]  # (checked above)
    if not isinstance(block, np.ndarray) or block.ndim != 3 or len(block) != 1 + len(examples):
        return None
    start = block.__array_interface__["data"][0]
    step = block.strides[0]
    for k, e in enumerate(examples):
        c = e.corrective
        if (
            c is None
            or c.base is not block
            or c.__array_interface__["data"][0] != start + (1 + k) * step
        ):
            return None
    return block


def release_correctives(examples: list[Example]) -> list[Example]:
    """The examples without their correctives (``corrective`` None), so that the
    (1 + N, V, 3) float64 block they live in can be freed: the PSD bake does it once its
    encoding holds every non-zero row (``Encoding.targets``, see :func:`on_support`)."""
    return [replace(e, corrective=None) for e in examples]


def on_support(vertices: int, support: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """A (V, 3) corrective rebuilt from its ``rows`` (S, 3) on the ``support`` vertices
    (zero elsewhere): exactly the released one when the support holds all its non-zero rows."""
    out = np.zeros((vertices, 3))
    out[support] = rows
    return out


def residual(
    rig: BakeRig, example: Example, delta: np.ndarray, moved_mask: np.ndarray | None = None
) -> float:
    """Max vertex distance between the sculpt and the mesh posed with ``delta`` (model units).

    For a morph-target example, the reference is the pose with its own corrective. Posed
    exactly where ``delta`` or the example's corrective is non-zero; elsewhere both are zero
    and the distance is the sculpt's unmatched residual, which the inversion measured
    (``InversionReport.zero_residual``). ``moved_mask`` (V,) bool: that union, when the
    caller has it (a caller knowing where ``delta`` can be non-zero finds it cheaper).
    """
    corrective = example.corrective
    if moved_mask is None:
        assert corrective is not None  # a released example needs its moved_mask given
        moved_mask = np.any(delta != 0, axis=1) | np.any(corrective != 0, axis=1)
    moved = np.flatnonzero(moved_mask)
    mats, base = skinning_at(rig, example.pose)
    joints, weights = rig.influences
    j, w = joints[moved], weights[moved]
    result = lbs(base[moved] + delta[moved], j, w, mats)
    if example.sculpt is not None:
        reference = example.sculpt[moved]
    else:
        assert corrective is not None  # a morph-target example keeps (or gets) its own
        reference = lbs(base[moved] + corrective[moved], j, w, mats)
    inside = float(np.max(np.linalg.norm(result - reference, axis=1), initial=0.0))
    outside = example.inversion.zero_residual if example.inversion is not None else 0.0
    return max(inside, outside)


def _sculpt_error(spec: Spec, i: int) -> checks.Fail:
    """The error builder for example ``i``'s sculpt: a SpecError at its spec line."""

    def fail(message: str) -> PsdbakeError:
        return spec.error(f"examples[{i}].sculpt", message)

    return fail


def _missing_sculpt(spec: Spec, i: int, path: Path, given: str) -> SpecError:
    """A sculpt path that names no file, with the rule (relative to the spec's folder) and,
    when the path names a file from the working folder, the path to write instead."""
    hint = ""
    if not Path(given).is_absolute() and Path(given).is_file():
        fixed = os.path.relpath(Path(given).resolve(), spec.path.parent.resolve())
        hint = f"; {given} is there from the working folder: write sculpt: {fixed}"
    return spec.error(
        f"examples[{i}].sculpt",
        f"{path}: no such file (sculpt paths are relative to the spec's folder, "
        f"{spec.path.parent}){hint}",
    )


def nothing_to_bake(spec: Spec, tolerance: float) -> SpecError:
    """The error when no example moves any vertex (check and bake both raise it)."""
    return SpecError(
        "no example moves any vertex (every corrective is below the noise "
        f"floor, {NOISE_FLOOR * tolerance:.3g} model units): nothing to bake; are the "
        "sculpts the posed mesh itself? (psdbake init writes it unedited: sculpt it first)",
        path=spec.path,
    )


def auto_tolerance(mesh_tolerance: float, examples: list[Example]) -> float:
    """``tolerance: auto``: min(``mesh_tolerance`` (1e-4 of the diagonal), SCULPT_SHARE x
    min_k max_i |d_ik|) over the examples k with a corrective (d_ik: bind space, model
    units), never below the noise floor NOISE_FLOOR x ``mesh_tolerance`` (1e-6 of the
    diagonal, the sculpt files' own precision). On the sample rigs and fixtures the
    smallest example corrects at least 4.6e-3 of the diagonal, so the rule is the mesh's;
    a character whose sculpts correct 7e-5 of it gets a tolerance 14x smaller."""
    sizes = [
        float(np.einsum("ij,ij->i", e.corrective, e.corrective).max(initial=0.0))
        for e in examples
        if e.corrective is not None and e.corrective.size
    ]
    smallest = min((x for x in sizes if x > 0.0), default=None)
    if smallest is None:
        return mesh_tolerance
    share = SCULPT_SHARE * float(np.sqrt(smallest))
    return max(NOISE_FLOOR * mesh_tolerance, min(mesh_tolerance, share))

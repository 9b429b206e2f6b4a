"""The posed-space bound (:mod:`psdbake.psd.bound`) on the exact WPSD field the bake encodes.

``solver.bound`` (on by default for wpsd): at every frame the encoding samples, a vertex may
move away from skinning by at most BOUND_FACTOR (1.048) times the largest posed corrective
any example gave it. This module supplies what the pure core cannot know: the skinning at
those frames (joint matrices of the clips' samples and of the example poses) and each
vertex's limit b_i = max_k |L_i(x_k) d_ik| (model units).

Between the examples the limit is b_i(x) = b_i (1 + (BETWEEN_FACTOR - 1) n_i(x))
(:func:`psdbake.psd.bound.between_limit`), n_i from the chunk solver's falloff balls at the
encoded frames, and deep between them also at most LENGTH_FACTOR times the interpolant of
the examples' posed lengths b_ik (same function). ``output.live: gpu``'s shader evaluates
the same limit (the file's ``gpu`` block carries b_i, the b_ik and the rule's constants,
:mod:`psdbake.bake.write.gpu`).

The WPSD encoder calls :meth:`PosedBound.apply` on every chunk of exact correctives it
computes, so the basis, the curves and the verification all see the bounded field. The
live driver metadata of a WPSD bake is PSD's approximation of it (see
:mod:`psdbake.bake.write.metadata`) and does not carry the bound.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from psdbake.bake.spec.rigging import BakeRig
from psdbake.bake.state import ClipFrames, Prepared
from psdbake.psd.bound import apply_bound, between_limit
from psdbake.psd.wpsd import WPSDSolver
from psdbake.rig.clips import sample_clip
from psdbake.rig.skeleton import NodePose, joint_matrices
from psdbake.rig.skinning import posed_lengths

#: bytes of one (frames, vertices) float64 temporary of :meth:`PosedBound.apply`
SLAB_BYTES = 2 << 20


def _linear(rig: BakeRig, pose: NodePose) -> np.ndarray:
    """(T, J, 3, 3): the joint matrices' linear parts at the T frames of ``pose``."""
    return joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))[..., :3, :3]


@dataclass
class PosedBound:
    """The bound for one bake: influences (V, K), joint linear parts at every encoded frame
    (F, J, 3, 3), the per-vertex limit (V,) and the encoded frames' features (F, D) for
    the between share (None: the plain limit at every frame); counts what it shortened."""

    joints: np.ndarray
    weights: np.ndarray
    linear: np.ndarray
    limit: np.ndarray
    features: np.ndarray | None = None
    #: (N', V) each example's posed length b_ik = |L_i(x_k) d_ik| (None: the limit does
    #: not follow them between the examples, :func:`psdbake.psd.bound.between_limit`)
    lengths: np.ndarray | None = None
    shortened: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.shortened = np.zeros(self.limit.shape[0], dtype=bool)

    def apply(self, verts: np.ndarray, block: np.ndarray, solver: WPSDSolver | None = None) -> None:
        """Bound ``block`` (F, |verts|, 3), exact correctives of ``verts`` from ``solver``
        (whose rows are those of ``verts``; needed with ``features`` only), in place.

        Frames are taken in slabs of about ``SLAB_BYTES`` per (F, |verts|) temporary:
        every entry is computed as for the whole block (each is its own pose's and
        vertex's), and temporaries that small are reused by the allocator instead of
        being page-faulted in afresh for every chunk (measured: 3.6 s of kernel time
        over the 500k chain's 26 chunks, whole).
        """
        j, w, b = self.joints[verts], self.weights[verts], self.limit[verts]
        share = follow = None
        if self.features is not None:
            if solver is None:
                raise ValueError("the between share needs the chunk's solver")
            share = solver.between(self.features)
            if share is not None and self.lengths is not None:
                follow = solver.interpolate_lengths(self.features, self.lengths[:, verts])
        step = max(1, SLAB_BYTES // (8 * max(1, verts.size)))
        for lo in range(0, block.shape[0], step):
            part, sl = block[lo : lo + step], slice(lo, lo + step)
            lim = between_limit(
                b, None if share is None else share[sl], None if follow is None else follow[sl]
            )
            # entries known to be within the lowest limit of their vertex need no exact length
            below = b if follow is None else np.min(lim, axis=0)
            moved = posed_lengths(part, j, w, self.linear[sl], below=below)
            if apply_bound(part, moved, lim):
                self.shortened[verts] |= ((moved > lim) & (lim > 0)).any(axis=0)

    @property
    def vertices_shortened(self) -> int:
        return int(np.count_nonzero(self.shortened))


def posed_bound(
    prep: Prepared,
    frames: list[ClipFrames],
    correctives: np.ndarray,
    features: np.ndarray | None = None,
) -> PosedBound:
    """The bound at the clip frames (in ``frames`` order) then the example poses in solver
    order (rest first when the solver has it): the frame order of the WPSD encoder.

    ``correctives`` (N', V, 3) in solver order; the limit is their posed length at their own
    example pose, the displacement the bake reproduces there. ``features`` (F, D) those
    frames' pose features: the limit is looser between the examples (None: plain b_i).
    """
    rig = prep.rig
    joints, weights = rig.influences
    joints = np.where(weights != 0, joints, 0)  # unused slots may hold any index
    clip_linear = [_linear(rig, sample_clip(rig.skeleton, f.clip, f.times)) for f in frames]
    example_poses = [e.pose for e in prep.examples]
    if prep.solver.rest_index is not None:
        example_poses.insert(prep.solver.rest_index, rig.skeleton.rest_pose())
    example_linear = np.concatenate([_linear(rig, p) for p in example_poses])
    linear = np.concatenate([*clip_linear, example_linear])
    lengths = _lengths(correctives, joints, weights, example_linear)
    return PosedBound(joints, weights, linear, lengths.max(axis=0), features, lengths)


def _lengths(
    correctives: np.ndarray, joints: np.ndarray, weights: np.ndarray, linear: np.ndarray
) -> np.ndarray:
    """b_ik = |L_i(x_k) d_ik| (N', V) (b_i = their max over k), computed on the vertices
    some example moves only: elsewhere every d_ik is 0 and so is b_ik (each vertex's
    lengths are its own: the same bits as over the whole mesh)."""
    moved = np.flatnonzero(np.any(correctives != 0.0, axis=(0, 2)))
    out = np.zeros(correctives.shape[:2])
    if moved.size:
        out[:, moved] = posed_lengths(correctives[:, moved], joints[moved], weights[moved], linear)
    return out

"""Correctives that the baked clips barely play, and the controls that dilute them.

A PSD example's driver weight ``w_k(t)`` is 1 at its own pose and falls off with the
pose-space distance. Every control the example does not pose (its feature block is the
rest value) still counts in that distance: where the clips move such a control, the example
drifts away from every clip frame, and its corrective fades. :func:`weak_correctives` warns
for each example whose weight never exceeds :data:`WEAK_WEIGHT` over the baked clip frames
(but is not dead, :func:`psdbake.bake.sculpt_checks.dead_correctives`), naming the controls
that are farthest from the example's values at the frame where it peaks.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from psdbake.bake.examples import Example
from psdbake.bake.frames import clip_frames, largest_moves
from psdbake.bake.report import BakeReport
from psdbake.bake.rigging import BakeRig, PoseSpaceBinding
from psdbake.bake.sculpt_checks import LOST_BECAUSE, LOST_OTHERWISE, dead_correctives, spec_line
from psdbake.bake.spec import Spec
from psdbake.bake.state import ClipFrames, Prepared
from psdbake.names import plural

#: an example whose driver weight stays under this over every baked clip frame is warned
WEAK_WEIGHT = 0.1
#: ... unless it stays under this (then it is dead, warned apart)
DEAD_WEIGHT = 1e-9
#: controls named per warning
NAMED = 4
#: PSD driver weights outside [-WEIGHT_SLACK, 1 + WEIGHT_SLACK] are reported
WEIGHT_SLACK = 0.5


def weak_correctives(
    prep: Prepared, frame_weights: np.ndarray, frames: Sequence[ClipFrames]
) -> list[str]:
    """Warnings for weak PSD correctives: ``frame_weights`` (F, K) per clip frame (the
    ``frames`` concatenated) and example (spec order). None for WPSD (its frame weights
    weigh a basis, not examples)."""
    if prep.spec.solver.method != "psd" or frame_weights.size == 0 or not frames:
        return []
    rig, binding, examples = prep.rig, prep.binding, prep.examples
    features = np.concatenate([f.features for f in frames])
    clip_of_frame = [f.clip.name for f in frames for _ in f.times]
    peak_frame = np.argmax(frame_weights, axis=0)
    peak = frame_weights[peak_frame, np.arange(frame_weights.shape[1])]
    clips = ", ".join(dict.fromkeys(clip_of_frame))
    slices = binding.space.slices
    names = [c.name for c in binding.controls]
    notes = []
    for k, e in enumerate(examples):
        if not DEAD_WEIGHT < peak[k] < WEAK_WEIGHT:
            continue
        own = binding.features(rig, e.pose)[0]
        at = features[peak_frame[k]]
        posed = [c for c, sl in enumerate(slices) if np.abs(own[sl]).max(initial=0.0) > 1e-9]
        away = np.array([float(np.linalg.norm(at[sl] - own[sl])) for sl in slices])
        others = [c for c in np.argsort(-away, kind="stable") if c not in posed and away[c] > 0]
        mine = ", ".join(names[c] for c in posed) or "none"
        if others:
            listed = ", ".join(names[c] for c in others[:NAMED])
            more = f" and {plural(len(others) - NAMED, 'more')}" if len(others) > NAMED else ""
            why = (
                f"the controls {listed}{more}, which its pose leaves at rest, are away from "
                f"it there and dilute it: list only the controls its sculpt depends on "
                f"({mine}), or add examples where those move"
            )
        else:
            why = "the clips never come near its pose: is it a pose they reach?"
        notes.append(
            f"example {e.name!r}: its corrective peaks at a weight of {peak[k]:.3g} over the "
            f"baked clips ({clips}), under {WEAK_WEIGHT:g}: {why}"
        )
    return notes


def weight_warnings(clip: str, lo: float, hi: float) -> list[str]:
    """A PSD clip whose driver weights leave [-WEIGHT_SLACK, 1 + WEIGHT_SLACK]."""
    if lo >= -WEIGHT_SLACK and hi <= 1 + WEIGHT_SLACK:
        return []
    return [
        f"clip {clip!r}: driver weights reach [{lo:.3g}, {hi:.3g}], far outside [0, 1]: "
        "examples close together for this sigma ring between them; consider solver.clamp, "
        "examples farther apart, or a different sigma"
    ]


def clip_warnings(prep: Prepared, correctives: np.ndarray) -> list[str]:
    """What the bake warns about the examples from the clips (weights far outside [0, 1],
    dead and weak PSD correctives), for ``check``: the clips sampled as the bake samples
    them, the PSD weights at those frames (exact: the bake's figures are the reduced keys',
    within its tolerance). ``correctives`` (N, V, 3) in the solver's example order."""
    if prep.spec.solver.method != "psd" or not prep.clips:
        return []
    frames = clip_frames(prep, largest_moves(correctives))
    keep = [k for k in range(prep.solver.n_examples) if k != prep.solver.rest_index]
    weights = prep.solver.evaluate(np.concatenate([f.features for f in frames]))[:, keep]
    out, start = [], 0
    for f in frames:
        w = weights[start : start + len(f.times)]
        start += len(f.times)
        out += weight_warnings(f.clip.name, float(w.min(initial=0.0)), float(w.max(initial=0.0)))
    names = [e.name for e in prep.examples]
    out += dead_correctives(names, weights, len(prep.clips))
    return out + weak_correctives(prep, weights, frames)


# ----------------------------------------------------------------------------- WPSD
#: a vertex "sees" an example's pose through a control whose skin weight there exceeds this
SEEN_WEIGHT = 1e-3
#: joints named per lost-corrective message
NAMED_JOINTS = 3


def lost_correctives(prep: Prepared, report: BakeReport, tolerance: float) -> list[str]:
    """WPSD examples whose baked result misses the sculpt by more than ``tolerance``, with
    the cause and the fix that applies.

    WPSD measures each vertex's distance to an example over the controls that skin it
    (:meth:`~psdbake.bake.rigging.PoseSpaceBinding.skin_weights`). A sculpted vertex with
    no weight (under :data:`SEEN_WEIGHT`) on any control the example's pose moves sees that
    pose as the rest pose, so its corrective is lost there: the message counts those
    vertices and names the joints they are skinned to (most weight first, with the summed
    skin weight, in vertices, that each carries). When every
    sculpted vertex sees the pose, the normalization is the likely cause
    (:data:`psdbake.bake.sculpt_checks.LOST_BECAUSE`). With ``output.lost_correctives:
    warn`` set, the message does not suggest setting it."""
    spec, rig, binding = prep.spec, prep.rig, prep.binding
    weights = None
    out = []
    for k, e in enumerate(report.examples):
        if e.residual <= tolerance:
            continue
        if weights is None:
            weights = binding.skin_weights(rig)
        blind = _blind(rig, binding, prep.examples[k], weights)
        out.append(lost_message(spec, k, e.name, e.residual, tolerance, blind))
    return out


def lost_message(
    spec: Spec,
    k: int,
    name: str,
    residual: float,
    tolerance: float,
    blind: tuple[int, int, str, str] | None,
) -> str:
    """The message for example ``k`` (see :func:`lost_correctives`); ``blind`` as
    :func:`_blind` gives it."""
    head = (
        f"{spec_line(spec, k)}: example {name!r}: WPSD loses its corrective (the baked "
        f"mesh is {residual:.3g} from the sculpt at its pose, tolerance {tolerance:.3g})"
    )
    if blind is None:
        why = LOST_BECAUSE.get(spec.solver.normalize_mode(), LOST_OTHERWISE)
        fix = f"{why} use method: psd"
    else:
        count, moved, joints, posed = blind
        fix = (
            f"{count} of its {moved} sculpted vertices are skinned to {joints}, not to "
            f"the controls its pose moves ({posed}), so WPSD sees them at rest in this "
            f"example; keep the sculpt to vertices that {posed} skins, or use method: psd"
        )
    if spec.output.lost_correctives == "fail":
        fix += ", or accept it with output.lost_correctives: warn"
    return f"{head}: {fix}"


def _blind(
    rig: BakeRig, binding: PoseSpaceBinding, example: Example, weights: np.ndarray
) -> tuple[int, int, str, str] | None:
    """(blind vertex count, sculpted vertex count, "node_8 (381), ...", posed controls)
    for an example whose sculpted vertices do not see its pose, else None."""
    if example.corrective is None:
        return None
    moved = np.flatnonzero(np.any(example.corrective != 0.0, axis=1))
    own = binding.features(rig, example.pose)[0]
    posed = [
        c for c, sl in enumerate(binding.space.slices) if np.abs(own[sl]).max(initial=0.0) > 1e-9
    ]
    if not moved.size or not posed:
        return None
    seen = weights[moved][:, np.asarray(posed, dtype=np.int64)].sum(axis=1)
    blind = moved[seen <= SEEN_WEIGHT]
    mesh = rig.mesh
    if not blind.size or mesh.joints is None or mesh.weights is None:
        return None
    carried = np.zeros(len(rig.skin.joints))
    np.add.at(carried, mesh.joints[blind].ravel(), mesh.weights[blind].ravel())
    order = [j for j in np.argsort(-carried, kind="stable") if carried[j] > 0]
    names = rig.skeleton.names
    top = [f"{names[int(rig.skin.joints[j])]} ({carried[j]:.0f})" for j in order[:NAMED_JOINTS]]
    more = (
        f" and {plural(len(order) - NAMED_JOINTS, 'more joint')}"
        if len(order) > NAMED_JOINTS
        else ""
    )
    controls = ", ".join(binding.controls[c].name for c in posed)
    return int(blind.size), int(moved.size), ", ".join(top) + more, controls

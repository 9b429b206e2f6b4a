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

from psdbake.bake.state import ClipFrames, Prepared
from psdbake.names import plural

#: an example whose driver weight stays under this over every baked clip frame is warned
WEAK_WEIGHT = 0.1
#: ... unless it stays under this (then it is dead, warned apart)
DEAD_WEIGHT = 1e-9
#: controls named per warning
NAMED = 4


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

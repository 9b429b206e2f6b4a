"""The sample stage: which clips get driver curves, and the frames at which they are sampled.

Each selected clip is sampled at every keyframe plus ``output.sample_rate``, then refined
where the driver curves bend between two samples by more than a share of the tolerance
(chord error), and at both sides of every STEP jump. The pose features at those frames are
what the solvers evaluate.
"""

from __future__ import annotations

import numpy as np

from psdbake.bake.curves import drivers
from psdbake.bake.spec.model import Spec
from psdbake.bake.spec.rigging import BakeRig
from psdbake.bake.state import ClipFrames, Prepared
from psdbake.errors import InputError
from psdbake.rig.clips import Clip, find_clip, sample_clip

#: share of the tolerance allowed for the chord error between two driver samples
REFINE_SHARE = 0.5
#: at most this many halvings of the sample spacing (30 Hz -> 960 Hz)
REFINE_DEPTH = 5
#: most frames a bake samples per clip (keys plus the sample-rate grid, before refining):
#: the sample stage holds about 850 bytes per frame (measured on the elbow: 1M keys bake
#: in 18.6 s at 855 MB peak), so 10M keys would need 8.5 GB; past this, exit 2
MAX_CLIP_FRAMES = 2_000_000
#: most bytes of clip pose sampled at once (:func:`features_at`): a 100k-node scene takes 8
#: frames at a time (all 184 of the elbow's clip at once held 1.5 GB)
POSE_CHUNK_BYTES = 64 << 20


def selected_clips(spec: Spec, rig: BakeRig) -> list[Clip]:
    if spec.output.animations == "all":
        return list(rig.clips)
    out: list[Clip] = []
    for i, ref in enumerate(spec.output.animations):
        try:
            clip = find_clip(rig.clips, ref)
        except InputError as exc:
            raise spec.error(f"output.animations[{i}]", exc.message) from None
        if any(c.index == clip.index for c in out):
            raise spec.error(f"output.animations[{i}]", f"animation {clip.name!r} is listed twice")
        out.append(clip)
    return out


def largest_moves(correctives: np.ndarray, block: int = 65536) -> np.ndarray:
    """max_i |d_ki| per example of (N, V, 3) correctives, in vertex blocks; sqrt of the
    largest squared length, which is the largest length bit for bit (sqrt is monotonic
    and correctly rounded), with the squares summed in ``np.linalg.norm``'s order."""
    out = np.zeros(correctives.shape[0])
    for s in range(0, correctives.shape[1], block):
        c = correctives[:, s : s + block]
        sq = (c[..., 0] * c[..., 0] + c[..., 1] * c[..., 1]) + c[..., 2] * c[..., 2]
        out = np.maximum(out, sq.max(axis=1, initial=0.0))
    return np.sqrt(out)


def clip_frames(prep: Prepared, scale: np.ndarray) -> list[ClipFrames]:
    """Sample times per clip: keyframes + the sample-rate grid, refined where needed.

    Engines interpolate the weights linearly between keys, but c(x(t)) is curved, so a
    30 Hz grid alone bounds the error only *at* the samples. Between two samples the chord
    error is measured at the midpoint (vertex units: sum_k |c_k - lerp_k| * scale_k, the
    PSD cardinal weights weighting each example's largest displacement) and the midpoint
    is added where it exceeds the tolerance share, up to REFINE_DEPTH halvings.
    """
    out = []
    limit = REFINE_SHARE * prep.tolerance
    for clip in prep.clips:
        times = drivers.sample_times(
            clip.keyframe_times(), clip.start, clip.duration, prep.spec.output.sample_rate
        )
        times = with_step_edges(clip, times)
        if times.size > MAX_CLIP_FRAMES:
            raise InputError(
                f"animation {clip.name!r}: {times.size:,} frames to sample (its keys and the "
                f"sample-rate grid), more than the {MAX_CLIP_FRAMES:,} a bake samples per clip",
                path=prep.doc.path,
            )
        # the features of every frame are kept as they are computed (each frame's row is
        # the same computed alone or in any batch): no second pass over the clip
        features = features_at(prep, clip, times)
        weights = prep.solver.evaluate(features)
        for _ in range(REFINE_DEPTH):
            mid = 0.5 * (times[:-1] + times[1:])
            mid32 = mid.astype(np.float32).astype(np.float64)
            usable = (mid32 > times[:-1]) & (mid32 < times[1:])
            if not usable.any():
                break
            f_mid = features_at(prep, clip, mid32[usable])
            w_mid = prep.solver.evaluate(f_mid)
            chord = 0.5 * (weights[:-1][usable] + weights[1:][usable])
            bad = np.abs(w_mid - chord) @ scale > limit
            if not bad.any():
                break
            times = np.concatenate([times, mid32[usable][bad]])
            weights = np.concatenate([weights, w_mid[bad]])
            features = np.concatenate([features, f_mid[bad]])
            order = np.argsort(times, kind="stable")
            times, weights, features = times[order], weights[order], features[order]
        out.append(ClipFrames(clip, times, features))
    return out


def with_step_edges(clip: Clip, times: np.ndarray) -> np.ndarray:
    """Add the float32 time just before every STEP key, so driver curves jump where the
    pose does (within one float32 step), as :func:`channels.merge_weights` makes existing
    STEP weights do; a LINEAR curve between two samples would otherwise ramp across it."""
    edges = [c.input[1:] for c in clip.channels if c.interpolation == "STEP"]
    if not edges:
        return times
    keys = np.unique(np.concatenate(edges)).astype(np.float32)
    before = np.nextafter(keys, np.float32(-np.inf)).astype(np.float64)
    return np.unique(np.concatenate([times, before[before >= times[0]]]))


def features_at(prep: Prepared, clip: Clip, times: np.ndarray) -> np.ndarray:
    """The pose features (T, D) at ``times``, the clip sampled POSE_CHUNK_BYTES at a time:
    its pose holds every node of the scene at every frame (80 bytes each), and each row is
    the same in any batch."""
    skeleton = prep.rig.skeleton
    step = max(1, POSE_CHUNK_BYTES // (80 * max(1, skeleton.node_count)))
    parts = [
        prep.binding.features(prep.rig, sample_clip(skeleton, clip, times[s : s + step]))
        for s in range(0, max(1, times.size), step)
    ]
    return parts[0] if len(parts) == 1 else np.concatenate(parts)

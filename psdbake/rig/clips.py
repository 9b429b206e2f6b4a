"""Animations: reading channels and sampling them per the glTF 2.0 spec.

Each channel pairs a sampler's ``input`` (K,) keyframe times in seconds with ``output``
values: (K, W) for LINEAR/STEP, (3K, W) for CUBICSPLINE laid out per key as
(in-tangent a_k, value v_k, out-tangent b_k). W = 3 (translation, scale), 4 (rotation xyzw)
or the target count of the node's mesh (weights).

Sampling at time t, with k the last key with t_k <= t, ``td = t_{k+1} - t_k`` and
``s = (t - t_k) / td``:

- STEP: ``v_k``;
- LINEAR: ``(1 - s) v_k + s v_{k+1}``; rotations use slerp along the shortest arc
  (q and -q are the same rotation);
- CUBICSPLINE: Hermite ``(2s^3 - 3s^2 + 1) v_k + td (s^3 - 2s^2 + s) b_k
  + (-2s^3 + 3s^2) v_{k+1} + td (s^3 - s^2) a_{k+1}``; rotations normalized afterwards;
- before the first key the first value, after the last key the last value.

Everything is vectorized over the sample times (``np.searchsorted``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from psdbake.errors import ErrorPath, GltfError
from psdbake.gltf.accessors import read_finite
from psdbake.gltf.document import Document
from psdbake.names import did_you_mean
from psdbake.rig.rotation_math import (
    scipy_as_rotvec,
    scipy_from_rotvec,
    scipy_inverse,
    scipy_normalized,
    scipy_product,
)
from psdbake.rig.skeleton import NodePose, Skeleton

PATH_WIDTHS = {"translation": 3, "rotation": 4, "scale": 3}
INTERPOLATIONS = ("LINEAR", "STEP", "CUBICSPLINE")


@dataclass(frozen=True)
class Channel:
    """One animated property: ``node``, ``path`` (translation|rotation|scale|weights),
    ``interpolation``, ``input`` (K,) seconds, ``output`` (K, W) or (3K, W) for CUBICSPLINE."""

    node: int
    path: str
    interpolation: str
    input: np.ndarray
    output: np.ndarray

    @property
    def width(self) -> int:
        return int(self.output.shape[1])

    def values(self) -> np.ndarray:
        """The keyframe values (K, W) (the middle rows of CUBICSPLINE triplets)."""
        if self.interpolation == "CUBICSPLINE":
            return self.output[1::3]
        return self.output


@dataclass(frozen=True)
class Clip:
    """A glTF animation: ``name`` (fallback ``animation_<i>``), ``index``, ``channels``."""

    name: str
    index: int
    channels: list[Channel]
    notes: list[str] = field(default_factory=list)
    #: the LINEAR channels' time-independent sampling work, made on the first sampling
    #: (not an init field: a ``dataclasses.replace`` copy with other channels makes its own)
    _plan: list[LinearPlan] = field(default_factory=list, init=False, compare=False, repr=False)

    def linear_plan(self) -> LinearPlan:
        """:class:`LinearPlan` of this clip's channels (made once: channels are fixed)."""
        if not self._plan:
            self._plan.append(LinearPlan.of(self.channels))
        return self._plan[0]

    def keyframe_times(self) -> np.ndarray:
        """Sorted unique union of every channel's keyframe times (seconds)."""
        if not self.channels:
            return np.zeros(0)
        return np.unique(np.concatenate([c.input for c in self.channels]))

    @property
    def start(self) -> float:
        """Earliest keyframe time (seconds; 0.0 for an empty clip)."""
        times = self.keyframe_times()
        return float(times[0]) if times.size else 0.0

    @property
    def duration(self) -> float:
        """Latest keyframe time, i.e. clip length from t = 0 as engines play it (seconds)."""
        times = self.keyframe_times()
        return float(times[-1]) if times.size else 0.0

    @property
    def nodes(self) -> list[int]:
        """Animated nodes, sorted."""
        return sorted({c.node for c in self.channels})


def _mesh_target_count(doc: Document, node: dict) -> int | None:
    if "mesh" not in node:
        return None
    prims = doc.json["meshes"][node["mesh"]].get("primitives", [])
    return max((len(p.get("targets", [])) for p in prims), default=0)


def read_clips(doc: Document) -> list[Clip]:
    """Every animation of ``doc``. Channels without a target node (extensions such as
    KHR_animation_pointer) are skipped and noted on the clip."""
    nodes = doc.json.get("nodes", [])
    clips: list[Clip] = []
    inputs: dict[int, np.ndarray] = {}  # key times by accessor, read once (shared, read-only)
    ordered: set[int] = set()  # the key times found non-decreasing
    for ai, anim in enumerate(doc.json.get("animations", [])):
        name = anim.get("name") or f"animation_{ai}"
        samplers = anim.get("samplers", [])
        channels: list[Channel] = []
        notes: list[str] = []
        for ci, ch in enumerate(anim.get("channels", [])):
            target = ch.get("target", {})
            path = target.get("path")
            if "node" not in target:
                notes.append(f"channel {ci} ({path}) has no target node: skipped")
                continue
            node = target["node"]
            if not 0 <= node < len(nodes):
                raise GltfError(
                    f"animation {name!r} channel {ci}: node {node} out of range", path=doc.path
                )
            if path not in (*PATH_WIDTHS, "weights"):
                notes.append(f"channel {ci}: path {path!r} not supported: skipped")
                continue
            si = ch.get("sampler")
            if si is None or not 0 <= si < len(samplers):
                raise GltfError(
                    f"animation {name!r} channel {ci}: sampler {si} out of range", path=doc.path
                )
            sampler = samplers[si]
            interp = sampler.get("interpolation", "LINEAR")
            if interp not in INTERPOLATIONS:
                raise GltfError(
                    f"animation {name!r} sampler {si}: unknown interpolation {interp!r}",
                    path=doc.path,
                )
            what = f"animation {name!r} sampler {si}"
            if sampler["input"] not in inputs:  # a clip's channels often share their times
                keys = read_finite(doc, sampler["input"], f"key times of {what}")
                inputs[sampler["input"]] = np.asarray(keys, dtype=np.float64).reshape(-1)
            times = inputs[sampler["input"]]
            values = read_finite(doc, sampler["output"], f"{path} keys of {what}")
            values = np.asarray(values, dtype=np.float64)
            rows = times.size * (3 if interp == "CUBICSPLINE" else 1)
            if path == "weights":
                width = _mesh_target_count(doc, nodes[node])
                if width is None:
                    width = values.size // rows if rows else 0
                values = values.reshape(-1)
            else:
                width = PATH_WIDTHS[path]
            if rows == 0 or values.size != rows * width:
                raise GltfError(
                    f"animation {name!r} channel {ci} ({path} of node {node}): "
                    f"{values.size} output values for {times.size} keys x {width}"
                    + (" x 3 (CUBICSPLINE)" if interp == "CUBICSPLINE" else ""),
                    path=doc.path,
                )
            if sampler["input"] not in ordered:  # once per key times (the first user named)
                if np.any(np.diff(times) < 0):
                    raise GltfError(
                        f"animation {name!r} channel {ci}: input times decrease", path=doc.path
                    )
                ordered.add(sampler["input"])
            values = values.reshape(rows, width)
            if path == "rotation":
                _check_unit_keys(values, interp, f"animation {name!r} channel {ci}", doc)
            channels.append(Channel(node, path, interp, times, values))
        clips.append(Clip(name, ai, channels, notes))
    return clips


def _check_unit_keys(values: np.ndarray, interp: str, where: str, doc: Document) -> None:
    """Rotation keys are unit quaternions (glTF); a zero one has no rotation to slerp to.
    CUBICSPLINE rows are (in-tangent, value, out-tangent): only the values are checked."""
    keys = values[1::3] if interp == "CUBICSPLINE" else values
    zero = np.flatnonzero(np.einsum("ij,ij->i", keys, keys) < 1e-12)
    if zero.size:
        raise GltfError(
            f"{where}: rotation key {int(zero[0])} is a zero quaternion "
            f"({zero.size} such keys); rotation keys must be unit quaternions",
            path=doc.path,
        )


def find_clip(clips: Sequence[Clip], ref: int | str, *, path: ErrorPath = None) -> Clip:
    """Clip by index or name."""
    if isinstance(ref, int | np.integer) and not isinstance(ref, bool):
        if 0 <= ref < len(clips):
            return clips[int(ref)]
        raise GltfError(f"animation {ref} out of range ({len(clips)} animations)", path=path)
    for clip in clips:
        if clip.name == ref:
            return clip
    names = ", ".join(c.name for c in clips) or "none"
    hint = did_you_mean(ref, [c.name for c in clips])
    raise GltfError(f"animation {ref!r} not found{hint} (animations: {names})", path=path)


def _segments(keys: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment index k (M,), normalized s in [0, 1] (M,), and td (M,) for each time.

    Times outside [t_0, t_last] clamp (s = 0 on the first segment, s = 1 on the last), which
    yields the first / last value for every interpolation.
    """
    k = np.clip(np.searchsorted(keys, times, side="right") - 1, 0, keys.size - 2)
    td = keys[k + 1] - keys[k]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(td > 0, (times - keys[k]) / td, 1.0)
    return k, np.clip(s, 0.0, 1.0), td


def _slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Shortest-arc slerp of (M, 4) quaternion pairs at fractions s (M,), scipy's bits.

    ``q(s) = q0 * exp(s * log(q0^-1 q1))``; the rotation vector has angle in [0, pi], so
    the arc is the short one whatever the signs of q0, q1. Result signs follow q0 so that
    s = 0 returns the key as stored. Each step is scipy's ``Rotation`` arithmetic
    (:mod:`psdbake.rig.rotation_math`) on whole arrays.
    """
    r0, rel = _relative_rotvecs(q0, q1)
    return _slerp_at(q0, r0, rel, s)


def _relative_rotvecs(q0: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit q0 (M, 4), log(q0^-1 q1) (M, 3)): what a slerp between two keys needs."""
    r0 = scipy_normalized(q0)
    return r0, scipy_as_rotvec(scipy_product(scipy_inverse(r0), scipy_normalized(q1)))


def _slerp_at(q0: np.ndarray, r0: np.ndarray, rel: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The slerp of :func:`_slerp` from the keys' :func:`_relative_rotvecs`."""
    out = scipy_product(r0, scipy_from_rotvec(rel * s[:, None]))
    flip = np.sum(out * q0, axis=1) < 0
    out[flip] = -out[flip]
    return out


def sample_channel(channel: Channel, times: np.ndarray | float) -> np.ndarray:
    """Values (M, W) of ``channel`` at ``times`` (M,) seconds (see module doc for the math)."""
    times = np.atleast_1d(np.asarray(times, dtype=np.float64))
    keys = channel.input
    vals = channel.values()
    if keys.size == 1:
        return np.repeat(vals[:1], times.size, axis=0)
    if channel.interpolation == "STEP":
        k = np.clip(np.searchsorted(keys, times, side="right") - 1, 0, keys.size - 1)
        return vals[k].copy()
    k, s, td = _segments(keys, times)
    rotation = channel.path == "rotation"
    if channel.interpolation == "LINEAR":
        if rotation:
            return _slerp(vals[k], vals[k + 1], s)
        return vals[k] * (1 - s)[:, None] + vals[k + 1] * s[:, None]
    # CUBICSPLINE: tangents a (in) and b (out) are per unit s after scaling by td.
    a = channel.output[0::3]
    b = channel.output[2::3]
    s2, s3 = s * s, s * s * s
    h00 = 2 * s3 - 3 * s2 + 1
    h10 = (s3 - 2 * s2 + s) * td
    h01 = -2 * s3 + 3 * s2
    h11 = (s3 - s2) * td
    out = (
        h00[:, None] * vals[k]
        + h10[:, None] * b[k]
        + h01[:, None] * vals[k + 1]
        + h11[:, None] * a[k + 1]
    )
    if rotation:
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        out = np.divide(
            out, norm, out=np.tile([0.0, 0.0, 0.0, 1.0], (out.shape[0], 1)), where=norm > 0
        )
    return out


@dataclass(frozen=True)
class LinearPlan:
    """What sampling a clip's LINEAR rotation, translation and scale channels needs that
    does not depend on the times, made once per clip (the sample stage samples a clip once
    per refinement round). Channels sharing their key times form a group: ``keys``, the
    members' positions in the clip's channels, their key values stacked (C_g, K, W) and,
    for rotations, every segment's ``(unit q0, log(q0^-1 q1))`` of
    :func:`_relative_rotvecs` ((C_g (K - 1), 4) and (.., 3), row ``c (K - 1) + k``)."""

    rotations: list[tuple[np.ndarray, list[int], np.ndarray, np.ndarray, np.ndarray]]
    vectors: list[tuple[np.ndarray, list[int], np.ndarray]]

    @classmethod
    def of(cls, channels: Sequence[Channel]) -> LinearPlan:
        groups: dict[tuple[bool, bytes], list[int]] = {}
        for i, ch in enumerate(channels):
            if ch.interpolation == "LINEAR" and ch.input.size > 1 and ch.path in PATH_WIDTHS:
                groups.setdefault((ch.path == "rotation", ch.input.tobytes()), []).append(i)
        rotations, vectors = [], []
        for (rotation, _), members in groups.items():
            keys = channels[members[0]].input
            vals = np.stack([channels[i].values() for i in members])  # (C_g, K, W)
            if not rotation:
                vectors.append((keys, members, vals))
                continue
            # the segment's rotation vector is the same function of its two keys at any
            # time in it: computed for every segment once, the same bits as per time
            r0, rel = _relative_rotvecs(vals[:, :-1].reshape(-1, 4), vals[:, 1:].reshape(-1, 4))
            rotations.append((keys, members, vals, r0, rel))
        return cls(rotations, vectors)


def _linear_channels(plan: LinearPlan, times: np.ndarray) -> dict[int, np.ndarray]:
    """The LINEAR rotation, translation and scale channels of ``plan`` (by position in the
    clip's channels) sampled at ``times``: one slerp per group of rotations, one lerp per
    group of 3-vectors (per channel, a production clip keying every joint paid numpy's and
    scipy's per-call cost hundreds of times: most of the sample stage). Row for row the
    arithmetic of :func:`sample_channel`, so the same bits."""
    found: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def segments(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = keys.tobytes()  # rotations and vectors often share one input accessor
        if key not in found:
            found[key] = _segments(keys, times)
        return found[key][0], found[key][1]

    out: dict[int, np.ndarray] = {}
    for keys, members, vals, r0, rel in plan.rotations:
        k, frac = segments(keys)
        at = (np.arange(len(members))[:, None] * (keys.size - 1) + k).reshape(-1)
        value = _slerp_at(vals[:, k].reshape(-1, 4), r0[at], rel[at], np.tile(frac, len(members)))
        value = value.reshape(len(members), k.size, 4)
        out.update({i: value[n] for n, i in enumerate(members)})
    for keys, members, vals in plan.vectors:
        k, frac = segments(keys)
        value = vals[:, k] * (1 - frac)[:, None] + vals[:, k + 1] * frac[:, None]
        out.update({i: value[n] for n, i in enumerate(members)})
    return out


def sample_clip(skeleton: Skeleton, clip: Clip, times: np.ndarray | float) -> NodePose:
    """Pose (T = len(times)) of every node: animated channels sampled, the rest at rest.

    Morph weights of mesh nodes not animated by the clip come from node.weights, else
    mesh.weights, else zeros (``Skeleton.default_weights``). An animated node given by a
    ``matrix`` (invalid per spec, but seen) switches to its TRS decomposition.
    """
    times = np.atleast_1d(np.asarray(times, dtype=np.float64))
    pose = skeleton.rest_pose(times.size)
    trs = {"translation": pose.translation, "rotation": pose.rotation, "scale": pose.scale}
    weights = dict(pose.weights)
    mask = pose.use_rest_matrix
    batched = _linear_channels(clip.linear_plan(), times)
    for i, ch in enumerate(clip.channels):
        value = batched[i] if i in batched else sample_channel(ch, times)
        if ch.path == "weights":
            weights[ch.node] = value
        else:
            trs[ch.path][:, ch.node] = value
            mask[ch.node] = False  # type: ignore[index]  # rest_pose() always sets the mask
    return NodePose(pose.translation, pose.rotation, pose.scale, weights, mask)

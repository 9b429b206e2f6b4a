"""``output.encoding: joints``: what the fit needs from the bake, and what the branch
(:mod:`psdbake.bake.joints.run`) does with its result.

:func:`helper_input` turns the pipeline's state (examples, sampled clip frames and the
encoding of the exact corrective) into the fit's input: the posed-space residual
``r_fi = Lin(A_fi) d_fi`` on the support vertices at every clip sample and example pose.
:func:`choose_helpers` fits K helpers (``output.helper_joints``: a number, or ``auto`` =
the first of 4, 16 whose max error is within the tolerance, or that gains less than
10% RMS over the previous one). :func:`psdbake.bake.joints.run.bake_helpers` writes them
(nodes, skin, channels, metadata; :mod:`psdbake.bake.write.joints`) and returns the report.

Errors are vertex distances in posed space (model units) between the written helper rig
(float32 weights, reduced float32 channels) and the exact corrected mesh, per clip max and
RMS over every vertex of the mesh and every sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psdbake.bake.joints.fit import (
    FitInput,
    HelperFit,
    finish_frames,
    fit_helpers,
    fit_on_rows,
    posed_residual,
)
from psdbake.rig.skeleton import NodePose, joint_matrices

if TYPE_CHECKING:  # the pipeline imports this module
    from psdbake.bake.encode.encoding import Encoding
    from psdbake.bake.spec.rigging import BakeRig
    from psdbake.bake.state import ClipFrames, Prepared
    from psdbake.rig.mesh import MeshData
from psdbake.rig.skinning import blend_matrices

#: the helper counts ``auto`` tries, in order
AUTO_LADDER = (4, 16)
#: ``auto`` stops when doubling K improves the RMS error by less than this fraction
AUTO_MIN_GAIN = 0.1
#: most influences per vertex the bake writes (two glTF sets)
MAX_INFLUENCES = 8
#: most helper influences per vertex
MAX_HELPER_SLOTS = 4
#: frames the helper weights are fitted on (examples first, then clip samples spread evenly)
FIT_FRAMES = 120


@dataclass(frozen=True)
class HelperProblem:
    """The fit input plus where its frames come from: ``support`` (S,) vertex indices,
    ``clip_frames`` the number of leading frames that are clip samples (then one per
    example pose), ``slots`` the helper influences allowed per vertex."""

    data: FitInput
    support: np.ndarray
    clip_frames: int
    slots: int


def helper_input(
    rig: BakeRig,
    poses: list[NodePose],
    deltas: np.ndarray,
    support: np.ndarray,
    clip_frames: int,
    max_influences: int = MAX_INFLUENCES,
) -> HelperProblem:
    """Fit input at the frames of ``poses`` (stacked: clip samples, then example poses).

    ``deltas`` (F, S, 3) the exact bind-space corrective on ``support`` at every frame.
    """
    mesh = rig.mesh
    mats = np.concatenate(
        [joint_matrices(rig.skin, rig.skeleton.global_matrices(p)) for p in poses]
    )
    assert mesh.joints is not None and mesh.weights is not None  # load_rig: skinned
    joints, weights = mesh.joints[support], mesh.weights[support]
    residual = np.empty_like(deltas)
    for f in range(len(mats)):  # per frame, vectorized over the vertices
        lin = blend_matrices(joints, weights, mats[f])[:, :, :3]
        residual[f] = posed_residual(lin[None], deltas[f][None])[0]
    free = np.clip(max_influences - (weights > 0).sum(axis=1), 0, MAX_HELPER_SLOTS)
    slots = int(free.max(initial=0))
    data = FitInput(
        mesh.positions[support],
        joints,
        weights,
        mats,
        rig.skin.inverse_binds,
        residual,
        free,
    )
    return HelperProblem(data, support, clip_frames, slots)


def fit_rows(problem: HelperProblem) -> np.ndarray:
    """The frames the weights are fitted on: every example pose, plus clip samples evenly
    spread so that there are at most FIT_FRAMES in all."""
    total = problem.data.residual.shape[0]
    examples = np.arange(problem.clip_frames, total)
    n = max(FIT_FRAMES - examples.size, 2)
    clip = np.unique(np.linspace(0, problem.clip_frames - 1, n).round().astype(np.int64))
    return np.unique(np.concatenate([clip[clip >= 0], examples]))


def choose_helpers(problem: HelperProblem, setting: int | str, tolerance: float) -> HelperFit:
    """Fit ``setting`` helpers, or the ``auto`` count (see the module docstring; ``auto``
    compares the candidates on the fitted frames and finishes only the one it keeps)."""
    rows = fit_rows(problem)
    if setting != "auto":
        return fit_helpers(problem.data, int(setting), problem.slots, rows=rows)
    best: HelperFit | None = None
    for count in AUTO_LADDER:
        fit = fit_on_rows(problem.data, count, problem.slots, rows=rows)
        if best is not None and _rms(fit.error) > (1 - AUTO_MIN_GAIN) * _rms(best.error):
            best = best if _rms(best.error) <= _rms(fit.error) else fit
            break
        best = fit
        if float(fit.error.max(initial=0.0)) <= tolerance:
            break
    assert best is not None
    return finish_frames(problem.data, best, rows)


def _rms(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(err**2))) if err.size else 0.0


# --------------------------------------------------------------------------- the bake


def frame_deltas(enc: Encoding, n_clip: int) -> np.ndarray:
    """(F, S, 3) exact bind-space corrective at every clip sample, then every example pose
    (solver order, rest included): the WPSD encoding holds both, PSD's the clip samples and
    the example weights apart."""
    ex = enc.frame_weights[n_clip:] if len(enc.frame_weights) > n_clip else enc.example_weights
    w = np.concatenate([enc.frame_weights[:n_clip], ex])
    return np.einsum("fm,msa->fsa", w, enc.targets)


def fit_poses(prep: Prepared, frames: list[ClipFrames]) -> list[NodePose]:
    """The skeleton poses of the fit frames, in :func:`frame_deltas` order."""
    from psdbake.rig.clips import sample_clip

    poses = [sample_clip(prep.rig.skeleton, f.clip, f.times) for f in frames]
    if prep.solver.rest_index is not None:
        poses.append(prep.rig.skeleton.rest_pose())
    return poses + [e.pose for e in prep.examples]


def split_scale(rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``s R`` (..., 3, 3) -> (R, s) with ``s = det^(1/3)``."""
    s = np.cbrt(np.linalg.det(rotation))
    return rotation / s[..., None, None], s


def quaternions(rotation: np.ndarray) -> np.ndarray:
    """(T, K, 3, 3) ``s R`` -> (T, K, 4) xyzw of R, each helper's sequence on one hemisphere
    (a LINEAR curve between antipodal keys would swing the long way in engines that lerp)."""
    from scipy.spatial.transform import Rotation

    rotation = split_scale(rotation)[0]
    q = Rotation.from_matrix(rotation.reshape(-1, 3, 3)).as_quat().reshape(*rotation.shape[:2], 4)
    for t in range(1, len(q)):
        q[t] *= np.where((q[t] * q[t - 1]).sum(axis=1) < 0, -1.0, 1.0)[:, None]
    return q


@dataclass(frozen=True)
class ClipCurves:
    """One clip's helper channels: kept keys and the stored curves at every sample."""

    times: np.ndarray
    kept: np.ndarray
    translation: np.ndarray  # (T, K, 3) local translation (pivot + delta) at the samples
    rotation: np.ndarray  # (T, K, 4) xyzw at the samples
    scale: np.ndarray  # (T, K) uniform scale at the samples


def reduce_curves(
    fit: HelperFit, data: FitInput, times: np.ndarray, rows: slice, budget: float
) -> ClipCurves:
    """Reduce one clip's helper TRS keys within ``budget`` (model units, posed).

    Error scale per curve component (a bound on the vertex motion per unit of it):
    translation ``w_max |B|``, quaternion ``2 w_max r_max |B|`` (a quaternion change of
    delta turns by about ``2 delta`` radians), scale ``w_max r_max |B|``, ``w_max`` the
    helper's largest weight,
    ``r_max`` its farthest vertex from the pivot, ``|B|`` the parent's largest global scale.
    """
    from psdbake.bake.curves.drivers import reduce_keys

    trans = fit.pivot[None] + fit.translation[rows]
    quat = quaternions(fit.rotation[rows])
    scale_value = split_scale(fit.rotation[rows])[1][..., None]
    k = fit.count
    b, u = (
        data.joint_mats[rows][:, fit.parent][..., :3, :3],
        np.einsum("kab,sb->ska", data.inverse_binds[fit.parent][:, :3, :3], data.positions)
        + data.inverse_binds[fit.parent][None, :, :3, 3],
    )
    gain = np.linalg.norm(b, ord=2, axis=(2, 3)).max(axis=0) if len(b) else np.ones(k)
    wmax = fit.weights.max(axis=0, initial=0.0)
    radius = np.array(
        [
            np.linalg.norm(u[fit.weights[:, h] > 0, h] - fit.pivot[h], axis=1).max(initial=0.0)
            for h in range(k)
        ]
    )
    g = gain * wmax
    scale = np.concatenate(
        [
            np.repeat(g, 3).reshape(k, 3),
            np.repeat(2 * g * radius, 4).reshape(k, 4),
            (g * radius)[:, None],
        ],
        axis=1,
    )
    values = np.concatenate([trans, quat, scale_value], axis=2).reshape(len(times), -1)
    kept = reduce_keys(times, values, scale.reshape(-1), budget)
    stored = _lerp(times, kept, values).reshape(len(times), k, 8)
    q = stored[:, :, 3:7]
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    return ClipCurves(times, kept, stored[:, :, :3], q, stored[:, :, 7])


def _lerp(times: np.ndarray, kept: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Stored (float32) LINEAR curves through the kept keys at every sample time; rotation
    components are renormalized by the caller (engines slerp: equal to nlerp within the
    reduction's bound for the small steps between kept keys)."""
    kt = times[kept].astype(np.float32).astype(np.float64)
    kv = values[kept].astype(np.float32).astype(np.float64)
    t = times.astype(np.float32).astype(np.float64)
    return np.stack([np.interp(t, kt, kv[:, m]) for m in range(values.shape[1])], axis=1)


def curve_deltas(fit: HelperFit, curves: ClipCurves) -> tuple[np.ndarray, np.ndarray]:
    """The deltas (``s R`` (T, K, 3, 3), translation (T, K, 3)) the stored curves play:
    ``D u = s R (u - c) + t_local`` with ``t_local = c + t``."""
    from scipy.spatial.transform import Rotation

    k = fit.count
    rot = Rotation.from_quat(curves.rotation.reshape(-1, 4)).as_matrix().reshape(-1, k, 3, 3)
    return rot * curves.scale[..., None, None], curves.translation - fit.pivot[None]


def stored_influences(
    mesh: MeshData, fit: HelperFit, support: np.ndarray, joint_count: int
) -> tuple[np.ndarray, np.ndarray]:
    """Every vertex's influences (V, I + K): the original ones with each parent's weight
    reduced by what its helpers took (``w_ij (1 - taken / w_ij)``), then the helpers
    (skin joints ``joint_count + h``)."""
    v, k = mesh.vertex_count, fit.count
    assert mesh.joints is not None and mesh.weights is not None  # load_rig: skinned
    orig_j, orig_w = mesh.joints, np.asarray(mesh.weights, dtype=np.float64)
    joints = np.concatenate([orig_j, np.broadcast_to(joint_count + np.arange(k), (v, k))], axis=1)
    sub_j, sub_w = orig_j[support], orig_w[support].copy()
    for j in np.unique(fit.parent):
        taken = fit.weights[:, fit.parent == j].sum(axis=1)
        on = sub_j == j
        pw = np.where(on, orig_w[support], 0.0).sum(axis=1)
        factor = np.clip(1.0 - taken / np.where(pw > 0, pw, 1.0), 0.0, 1.0)
        sub_w = np.where(on, sub_w * factor[:, None], sub_w)
    weights = np.concatenate([orig_w, np.zeros((v, k))], axis=1)
    weights[support, : orig_w.shape[1]] = sub_w
    weights[support, orig_w.shape[1] :] = fit.weights
    return joints, weights


def written_weights(
    table_j: np.ndarray, table_w: np.ndarray, support: np.ndarray, joint_count: int, k: int
) -> np.ndarray:
    """(S, K) the helper weights as stored (float32, normalized) on the support vertices."""
    out = np.zeros((support.size, k))
    tj, tw = table_j[support], table_w[support].astype(np.float64)
    for h in range(k):
        out[:, h] = np.where(tj == joint_count + h, tw, 0.0).sum(axis=1)
    return out

"""Real rigs for the deformation-quality benchmark: the Khronos skinned sample models.

Fox, CesiumMan, RiggedFigure and RiggedSimple from ``../shared/gltf-samples`` (skipped, with
one line, when that folder is absent). The truth is dual-quaternion skinning
(:func:`fixtures.truth.dqs`) of the model's own skin: the "sculpt" an artist would make to
fix LBS's collapse, sampled at the example poses.

* **Examples** are clip keyframes: every ``stride``-th key of the example clips (Fox: its
  two gait clips, Walk and Run; the others: their one clip). Clips with fewer than 9 keys
  are sampled on a 25-point grid instead.
* **Held-out** poses are the keys between the examples.
* **Far** poses are the other clips' keys (Fox: Survey) and ``random`` random poses: every
  control joint rotated from rest about a random axis by up to ``random_deg`` degrees.

Controls are the animated skin joints except the skin's roots (a root's rotation moves the
whole mesh rigidly and changes no deformation), rotvec, as ``controls: all`` would give
minus the roots. The WPSD per-control weight of a vertex is its skin weight on that joint,
as the bake's ``PoseSpaceBinding.skin_weights`` computes it.

Also here: the chain rig of ``fixtures/chain.py`` (10,050 vertices, 32 random examples,
two 10 s clips far from every example) for the bound of docs/defaults.md: no vertex may
move from LBS further than BOUND_FACTOR times the largest posed corrective any sculpt gave
it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fixtures.truth import dqs, load_rig
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.rig.clips import sample_clip
from psdbake.rig.skeleton import NodePose, joint_matrices
from psdbake.rig.skinning import apply_blend, blend_matrices, invert_lbs

ROOT = Path(__file__).resolve().parent.parent

SAMPLES = ROOT.parent / "shared" / "gltf-samples"
#: the bound of item 2 of issue 9: posed displacement <= factor * largest posed corrective
BOUND_FACTOR = 1.05
GRID_KEYS = 25


@dataclass(frozen=True)
class RealCase:
    name: str
    folder: str
    example_clips: tuple[str, ...] | None  # None: every clip
    stride: int
    far_clips: tuple[str, ...] = ()
    random: int = 8
    random_deg: float = 35.0
    seed: int = 9


CASES = [
    RealCase("fox", "Fox", ("Walk", "Run"), 2, far_clips=("Survey",)),
    RealCase("cesiumman", "CesiumMan", None, 3),
    RealCase("riggedfigure", "RiggedFigure", None, 2),
    RealCase("riggedsimple", "RiggedSimple", None, 2),
]


def available() -> bool:
    return SAMPLES.is_dir()


@dataclass
class Poses:
    """Pose set: per-control values (P, 4) list, blends (P, V, 3, 4), truth (P, V, 3)."""

    names: list[str]
    values: list[np.ndarray]
    blends: np.ndarray
    base: np.ndarray
    truth: np.ndarray
    lbs_err: np.ndarray
    mats: np.ndarray  # (P, J, 4, 4) joint matrices


def _times(clip) -> np.ndarray:
    keys = clip.keyframe_times()
    if keys.size >= 9:
        return keys
    return np.linspace(clip.start, clip.start + clip.duration, GRID_KEYS)


def _concat(poses: list[NodePose]) -> NodePose:
    return NodePose(
        np.concatenate([p.translation for p in poses]),
        np.concatenate([p.rotation for p in poses]),
        np.concatenate([p.scale for p in poses]),
    )


class RealRig:
    """One sample model loaded, with its example / held-out / far pose sets."""

    def __init__(self, case: RealCase) -> None:
        self.case = case
        glb = next((SAMPLES / case.folder / "glTF-Binary").glob("*.glb"))
        self.rig = load_rig(glb)
        self.diag = self.rig.bbox_diagonal()
        sk, skin = self.rig.skeleton, self.rig.skin
        clips = {c.name: c for c in self.rig.clips}
        ex_names = case.example_clips or tuple(clips)
        ex, held = [], []
        for name in ex_names:
            t = _times(clips[name])
            pose = sample_clip(sk, clips[name], t)
            idx = np.arange(t.size)
            ex.append((name, pose, idx[idx % case.stride == 0]))
            held.append((name, pose, idx[idx % case.stride != 0]))
        far = [(n, sample_clip(sk, clips[n], _times(clips[n]))) for n in case.far_clips]
        self.controls = self._controls([p for _, p, _ in ex])
        self.joint_names = [sk.names[j] for j in self.controls]
        self.examples = self.pose_set(
            self._distinct(_concat([_take(p, i) for _, p, i in ex])), "ex"
        )
        self.held = self.pose_set(_concat([_take(p, i) for _, p, i in held]), "held")
        far_poses = [p for _, p in far] + [self._random_poses()]
        self.far = self.pose_set(_concat(far_poses), "far")
        slots = {int(n): s for s, n in enumerate(skin.joints)}
        mesh = self.rig.mesh
        self.skin_weights = np.stack(
            [np.where(mesh.joints == slots[j], mesh.weights, 0.0).sum(1) for j in self.controls],
            axis=1,
        )
        self.correctives, self.posed_correctives = self._correctives()

    def _controls(self, poses: list[NodePose]) -> list[int]:
        sk, skin = self.rig.skeleton, self.rig.skin
        joints = set(int(j) for j in skin.joints)
        rot = np.concatenate([p.rotation for p in poses])
        out = []
        for j in skin.joints:
            j = int(j)
            if sk.parents[j] not in joints:
                continue  # a skin root: rigid motion of the whole mesh
            rel = Rotation.from_quat(sk.rest_rotation[j]).inv() * Rotation.from_quat(rot[:, j])
            if np.max(rel.magnitude()) > 1e-4:
                out.append(j)
        return out

    def _distinct(self, pose: NodePose, tolerance: float = 1e-3) -> NodePose:
        """Drop example poses within ``tolerance`` (radians) of rest or of an earlier one
        (looping clips repeat their first key at the end)."""
        sk = self.rig.skeleton
        values = [
            (
                Rotation.from_quat(sk.rest_rotation[j]).inv()
                * Rotation.from_quat(pose.rotation[:, j])
            ).as_quat()
            for j in self.controls
        ]
        space = PoseSpace([Control(str(j)) for j in self.controls])
        f = np.concatenate([space.rest_features()[None], space.features(values)])
        keep: list[int] = []
        for k in range(1, f.shape[0]):
            d = space.distance_matrix(f[k : k + 1], f[[0, *[i + 1 for i in keep]]])
            if d.min() > tolerance:
                keep.append(k - 1)
        return _take(pose, np.asarray(keep))

    def _random_poses(self) -> NodePose:
        rng = np.random.default_rng(self.case.seed)
        rest = self.rig.skeleton.rest_pose()
        n = self.case.random
        rot = np.repeat(rest.rotation, n, axis=0)
        for j in self.controls:
            axis = rng.normal(size=(n, 3))
            axis /= np.linalg.norm(axis, axis=1, keepdims=True)
            ang = np.radians(rng.uniform(0.3, 1.0, size=(n, 1)) * self.case.random_deg)
            r = Rotation.from_quat(rest.rotation[0, j]) * Rotation.from_rotvec(axis * ang)
            rot[:, j] = r.as_quat()
        return NodePose(
            np.repeat(rest.translation, n, axis=0), rot, np.repeat(rest.scale, n, axis=0)
        )

    def pose_set(self, pose: NodePose, label: str) -> Poses:
        mesh, sk = self.rig.mesh, self.rig.skeleton
        mats = joint_matrices(self.rig.skin, sk.global_matrices(pose))
        blends = np.stack([blend_matrices(mesh.joints, mesh.weights, m) for m in mats])
        base = np.broadcast_to(mesh.positions, (pose.frames, *mesh.positions.shape))
        truth = np.stack([dqs(mesh.positions, mesh.joints, mesh.weights, m) for m in mats])
        lbs = np.stack([apply_blend(b, mesh.positions) for b in blends])
        values = []
        for j in self.controls:
            rest = Rotation.from_quat(sk.rest_rotation[j])
            values.append((rest.inv() * Rotation.from_quat(pose.rotation[:, j])).as_quat())
        err = np.linalg.norm(lbs - truth, axis=2) / self.diag
        names = [f"{label}{k}" for k in range(pose.frames)]
        return Poses(names, values, blends, np.asarray(base), truth, err, mats)

    def _correctives(self) -> tuple[np.ndarray, np.ndarray]:
        """Bind-space correctives (N+1, V, 3), rest first, and their posed lengths (N, V)."""
        mesh, ex = self.rig.mesh, self.examples
        out = [np.zeros((mesh.vertex_count, 3))]
        posed = []
        for p in range(len(ex.names)):
            lbs = apply_blend(ex.blends[p], mesh.positions)
            sculpt = ex.truth[p].astype(np.float32).astype(np.float64)
            mats = ex.mats[p]
            delta, _ = invert_lbs(sculpt, mesh.positions, mesh.joints, mesh.weights, mats)
            out.append(delta)
            posed.append(np.linalg.norm(sculpt - lbs, axis=1))
        return np.stack(out), np.stack(posed)

    def space(self) -> PoseSpace:
        return PoseSpace([Control(n) for n in self.joint_names])


def _take(pose: NodePose, idx: np.ndarray) -> NodePose:
    return NodePose(pose.translation[idx], pose.rotation[idx], pose.scale[idx])


# ------------------------------------------------------------------------------ the chain
class ChainRig(RealRig):
    """The chain case of ``fixtures/chain.py``: examples at its 32 random poses, held-out
    poses none, far poses every ``frame_step``-th frame of its two clips."""

    def __init__(self, folder: Path, frame_step: int = 1) -> None:
        from fixtures.chain import BONES, ChainCase, example_rotations, write_case

        paths = write_case(folder, ChainCase(vertices=10_050))
        self.case = RealCase("chain", "chain", None, 1, random=0)
        self.rig = load_rig(paths["glb"])
        self.diag = self.rig.bbox_diagonal()
        sk = self.rig.skeleton
        self.controls = [sk.names.index(b) for b in BONES]
        self.joint_names = list(BONES)
        quats = example_rotations(ChainCase(vertices=10_050))
        rest = sk.rest_pose()
        rot = np.repeat(rest.rotation, quats.shape[0], axis=0)
        rot[:, self.controls] = quats
        n = quats.shape[0]
        ex = NodePose(np.repeat(rest.translation, n, 0), rot, np.repeat(rest.scale, n, 0))
        self.examples = self.pose_set(ex, "ex")
        mesh = self.rig.mesh
        slots = {int(j): s for s, j in enumerate(self.rig.skin.joints)}
        self.skin_weights = np.stack(
            [np.where(mesh.joints == slots[j], mesh.weights, 0.0).sum(1) for j in self.controls],
            axis=1,
        )
        self.correctives, self.posed_correctives = self._correctives()
        frames = [sample_clip(sk, c, c.keyframe_times()[::frame_step]) for c in self.rig.clips]
        self.frames = _concat(frames)

    def far_chunks(self, size: int = 48):
        for a in range(0, self.frames.frames, size):
            idx = np.arange(a, min(self.frames.frames, a + size))
            yield self.pose_set(_take(self.frames, idx), "far")

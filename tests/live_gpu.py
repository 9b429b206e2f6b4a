"""Helpers of the ``output.live: gpu`` tests: bakes with the gpu tables, and psdbake's exact
WPSD at any pose computed independently of them (the reference the file, the JS runtime
and the GPU are held to).

The reference is the bake's own exact field: the WPSD system built from the spec's solver
fields spelled out (not through ``SolverSpec.wpsd_options``, the mapping the bake uses)
with the multiple leave-one-out chose (the report's ``sigma_scale``), evaluated by
:meth:`WPSDSolver.evaluate_deltas`, then the posed bound of the encoder
(:class:`~psdbake.bake.encode.posed_bound.PosedBound`) at the pose's own skinning, with
the limit looser between the examples as the bake's (``between``; False: the plain b_i, to
show a test would fail with it) and, deep between them, following the examples' posed
lengths (``follow``; False: the looser limit alone, the shader before issue 26's forearm).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from psdbake.bake import pipeline as P
from psdbake.bake.encode.posed_bound import PosedBound, posed_bound
from psdbake.bake.encode.wpsd_scale import wpsd_options
from psdbake.bake.spec.loader import load_spec
from psdbake.bake.state import Prepared
from psdbake.gltf.document import load
from psdbake.psd import wpsd
from psdbake.rig.evaluate import morph_weights, morphed_positions
from psdbake.rig.skeleton import NodePose, joint_matrices
from psdbake.rig.skinning import lbs


@dataclass
class Reference:
    """psdbake's exact WPSD of one bake (its source file and spec)."""

    prep: Prepared
    solver: wpsd.WPSDSolver
    correctives: np.ndarray  # (N, V, 3) solver order
    limit: np.ndarray | None  # (V,) the bound's b_i, None with the bound off
    between: bool = True  # the limit looser between the examples (False: the plain b_i)
    #: (N, V) the examples' posed lengths b_ik (the limit deep between follows them)
    lengths: np.ndarray | None = None
    follow: bool = True  # the limit follows them (False: the looser limit alone, as before)

    @classmethod
    def of(cls, source: Path, spec_path: Path, sigma_scale: float | None) -> Reference:
        prep = P.prepare(load(source), load_spec(spec_path))
        corr = P._solver_correctives(prep.solver, prep.examples, prep.rig.mesh.vertex_count)
        s = prep.spec.solver
        rest = int(prep.solver.rest_index is not None)
        if sigma_scale is None and s.sigma == "auto":  # not given: leave-one-out's, again
            sigma_scale = wpsd_options(prep, corr, prep.binding.skin_weights(prep.rig))[1]
        solver = wpsd.solve(
            wpsd.build(
                prep.solver.features[rest:],
                list(prep.solver.names[rest:]),
                prep.binding.skin_weights(prep.rig),
                space=prep.binding.space,
                kernel=s.kernel,
                sigma=None if s.sigma == "auto" else float(s.sigma),
                sigma_scale=sigma_scale or wpsd.AUTO_SIGMA_SCALE,
                degree=s.polynomial,
                ridge=s.regularization,
                include_rest=s.rest_example,
                clamp=s.clamp,
                normalize=s.normalize_mode(),
                falloff=s.falloff,
            ),
            warn=False,
        )
        bound = posed_bound(prep, [], corr) if s.bound_mode() else None
        if bound is None:
            return cls(prep, solver, corr, None)
        return cls(prep, solver, corr, bound.limit, lengths=bound.lengths)

    def linear(self, pose: NodePose) -> np.ndarray:
        """(T, V, 3, 3) each vertex's blended LBS linear part at the pose's frames."""
        rig = self.prep.rig
        lin = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))[..., :3, :3]
        joints, weights = rig.influences
        joints = np.where(weights != 0, joints, 0)
        return np.einsum("vk,tvkab->tvab", weights, lin[:, joints])

    def deltas(self, pose: NodePose) -> np.ndarray:
        """(T, V, 3) exact bounded WPSD correctives (bind space) at the pose's frames."""
        rig = self.prep.rig
        x = self.prep.binding.features(rig, pose)
        out = self.solver.evaluate_deltas(x, self.correctives)
        if self.limit is not None:
            joints, weights = rig.influences
            joints = np.where(weights != 0, joints, 0)
            lin = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))[..., :3, :3]
            # looser between the examples (Gaussian rows with a falloff), as the bake's
            follow = self.lengths if self.follow else None
            bound = PosedBound(
                joints, weights, lin, self.limit, x if self.between else None, follow
            )
            bound.apply(np.arange(out.shape[1]), out, self.solver)
        return out

    def posed(self, pose: NodePose, first: int, count: int) -> np.ndarray:
        """(T, V, 3) skinned positions at the pose with psdbake's baked targets off (their
        weights 0) and the exact correctives on: what the live GPU path draws."""
        rig = self.prep.rig
        mesh = rig.mesh
        w = morph_weights(mesh, rig.skeleton, pose, rig.mesh_node).copy()
        base = morphed_positions(mesh, w[:, : mesh.target_count]) if mesh.target_count else None
        base = (
            np.broadcast_to(mesh.positions, (w.shape[0], *mesh.positions.shape))
            if base is None
            else base
        )
        shaped = base + self.deltas(pose)
        mats = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))
        joints, weights = rig.influences
        return np.stack([lbs(shaped[t], joints, weights, mats[t]) for t in range(w.shape[0])])


def random_pose(prep: Prepared, rng: np.random.Generator, sd: float) -> NodePose:
    """Rest with every control joint turned by a random rotation vector (sd rad per axis)."""
    pose = prep.rig.skeleton.rest_pose()
    for c in prep.binding.controls:
        if c.kind != "rotation" or c.node is None:
            continue
        rest = Rotation.from_quat(prep.rig.skeleton.rest_rotation[c.node])
        q = (rest * Rotation.from_rotvec(rng.normal(scale=sd, size=3))).as_quat()
        pose = pose.with_rotation(c.node, q[None])
    return pose


def write_forearm(folder: Path, live: str | None = "gpu") -> tuple[Path, Path]:
    """The candy-wrapper forearm of ``make quality`` (tests/test_wpsd_forearm.py's rig) as a
    bake: its .glb (clip ``Quality``: rest, the held-out twists, the far poses), the DQS
    truth at its default examples (+-75, +-150 deg of twist) as sculpts, and a WPSD spec
    with the defaults (Gaussian, bounded: the limit between the examples follows their
    posed lengths there) and ``output.live`` (None: not written). Returns (glb, spec)."""
    import sys

    from conftest import ROOT

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from bench import quality_rigs as qr
    from bench.quality_cases import CASES
    from bench.quality_sweep import node_pose
    from fixtures.truth import load_rig, truth_pose

    case = next(make() for make in CASES if make.__name__ == "_forearm")
    poses = [{}] + [p for _, p in case.held_out] + [p for _, p in case.far]
    glb = qr.write_rig(case.name, poses, folder)
    rig = load_rig(glb, case.mesh)
    (glb.parent / "sculpts").mkdir(exist_ok=True)
    lines = ["psdbake: 1", f"mesh: {case.mesh}", "solver:", "  method: wpsd", "controls:"]
    lines += [f"  - joint: {j}" for j in case.joints]
    lines.append("examples:")
    for name, pose in case.examples(case.n_default):
        npose = node_pose(rig, pose)
        np.save(glb.parent / "sculpts" / f"{name}.npy", truth_pose(rig, npose, case.bulges))
        joints = ", ".join(
            f"{j}: {{quaternion: {npose.rotation[0, rig.skeleton.names.index(j)].tolist()}}}"
            for j in pose
        )
        lines += [f"  - name: {name}", f"    pose: {{joints: {{{joints}}}}}"]
        lines.append(f"    sculpt: sculpts/{name}.npy")
    lines += ["output:", "  animations: all", "  sample_rate: 30"]
    if live is not None:
        lines.append(f"  live: {live}")
    spec = glb.parent / ("gpu.yaml" if live else "plain.yaml")
    spec.write_text("\n".join(lines) + "\n")
    return glb, spec

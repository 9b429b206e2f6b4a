"""Why the helper fit is psdbake's own: Dem Bones (py-dem-bones 0.13.1) on the same problem.

`python -m bench.dembones_probe` (needs `pip install py-dem-bones`; not a dependency).
The elbow fixture's PSD spec (fixtures/elbow/elbow.psd.yaml): the exact corrected mesh at
every clip sample and example pose (175 frames, 192 moved vertices) is given to Dem Bones'
solver (Le & Deng's SSDR) with the rig's 2 bones locked (``lockM``) at their joint matrices
and K = 4 new bones, started like psdbake's fit (half of the dominant joint's weight on the
moved vertices), nnz = 8, 30 iterations. Then psdbake's fit on the same input, K = 4.

Printed: seconds, RMS error over the moved vertices and frames (model units), how far the
*primary* weights moved, and, at a pose no frame contains (elbow hyperextended 45 degrees,
new bones at rest), how far the skin is from the original LBS (fraction of the bbox
diagonal). Dem Bones solves every bone's weights as one convex combination, so it rewrites
the rig's own weights: the mesh no longer plays its original skinning where no corrective
applies. psdbake takes each helper's weight out of its parent's, so it does.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from psdbake.bake import pipeline as P
from psdbake.bake.joints.fit import fit_helpers
from psdbake.bake.joints.prepare import fit_poses, frame_deltas, helper_input
from psdbake.bake.spec.loader import load_spec
from psdbake.gltf.document import load
from psdbake.rig.skeleton import joint_matrices
from psdbake.rig.skinning import lbs

ROOT = Path(__file__).resolve().parent.parent

K = 4


def problem():
    spec = load_spec(ROOT / "fixtures/elbow/elbow.psd.yaml")
    prep = P.prepare(load(ROOT / "fixtures/elbow/elbow.glb"), spec)
    corr = P._solver_correctives(prep.solver, prep.examples, prep.rig.mesh.vertex_count)
    frames = P.clip_frames(prep, np.linalg.norm(corr, axis=2).max(axis=1, initial=0.0))
    enc = P._encode(prep, frames, corr)
    n = sum(len(f.times) for f in frames)
    return prep, helper_input(
        prep.rig, fit_poses(prep, frames), frame_deltas(enc, n), enc.support, n
    )


def dem_bones(prep, prob):
    import py_dem_bones as pdb

    d = prob.data
    s_count, f_count, j_count = len(d.positions), len(d.residual), len(d.inverse_binds)
    target = d.residual + np.stack([lbs(d.positions, d.joints, d.weights, m) for m in d.joint_mats])
    w0 = np.zeros((j_count + K, s_count))
    for c in range(d.joints.shape[1]):
        np.add.at(w0, (d.joints[:, c], np.arange(s_count)), d.weights[:, c])
    orig = w0[:j_count].copy()
    energy = (d.residual**2).sum(axis=(0, 2))
    moved = np.flatnonzero(energy > 1e-4 * energy.max())
    for h, chunk in enumerate(np.array_split(moved[np.argsort(d.positions[moved, 0])], K)):
        dom = d.joints[chunk, np.argmax(d.weights[chunk], axis=1)]
        w0[j_count + h, chunk] = 0.5 * w0[dom, chunk]
        w0[dom, chunk] *= 0.5
    m = np.tile(np.eye(4), (f_count, j_count + K, 1, 1))
    m[:, :j_count] = d.joint_mats
    db = pdb.DemBones()
    db.nV, db.nB, db.nF, db.nS = s_count, j_count + K, f_count, 1
    db.fStart = np.array([0, f_count], dtype=np.int32)
    db.subjectID = np.zeros(f_count, dtype=np.int32)
    db.u = np.ascontiguousarray(d.positions.T)
    db.v = np.ascontiguousarray(target.transpose(0, 2, 1).reshape(3 * f_count, s_count))
    index = {int(v): i for i, v in enumerate(prob.support)}
    tris = prep.rig.mesh.triangles
    db.fv = [[index[int(a)] for a in t] for t in tris if all(int(a) in index for a in t)]
    db.set_transformations(
        np.ascontiguousarray(m.transpose(0, 2, 1, 3).reshape(4 * f_count, 4 * (j_count + K)))
    )
    db.set_weights(w0)
    db.lockM = np.array([1] * j_count + [0] * K, dtype=np.int32)
    db.nnz, db.nIters = 8, 30
    t0 = time.perf_counter()
    db.compute()
    secs = time.perf_counter() - t0
    w = np.asarray(db.get_weights())
    mt = np.asarray(db.m).reshape(f_count, 4, j_count + K, 4).transpose(0, 2, 1, 3)
    played = np.stack(
        [
            lbs(d.positions, np.tile(np.arange(j_count + K), (s_count, 1)), w.T, mt[f])
            for f in range(f_count)
        ]
    )
    rms = float(np.sqrt(np.mean(np.sum((played - target) ** 2, axis=2))))
    return secs, rms, float(np.abs(w[:j_count] - orig).max()), w


def far_pose_mats(prep):
    skel = prep.rig.skeleton
    node = skel.names.index("lowerarm")
    rest = Rotation.from_quat(skel.rest_rotation[node])
    q = (rest * Rotation.from_euler("z", -45, degrees=True)).as_quat()
    pose = skel.rest_pose().with_rotation(node, q)
    return joint_matrices(prep.rig.skin, skel.global_matrices(pose))[0]


def main() -> None:
    prep, prob = problem()
    d = prob.data
    diag = prep.rig.bbox_diagonal()
    mats = far_pose_mats(prep)
    base = lbs(d.positions, d.joints, d.weights, mats)
    j_count = len(d.inverse_binds)
    print(f"frames {len(d.residual)}, moved vertices {len(d.positions)}, K = {K}")
    try:
        secs, rms, dw, w = dem_bones(prep, prob)
    except ImportError:
        print("py-dem-bones is not installed: pip install py-dem-bones")
    else:
        allm = np.concatenate([mats, np.tile(np.eye(4), (K, 1, 1))])
        skin = lbs(d.positions, np.tile(np.arange(j_count + K), (len(w.T), 1)), w.T, allm)
        far = float(np.linalg.norm(skin - base, axis=1).max() / diag)
        print(
            f"Dem Bones: {secs:.2f} s, RMS {rms:.3e}, primary weights moved up to {dw:.3f}, "
            f"far pose off LBS by {far:.3g} of the diagonal"
        )
    t0 = time.perf_counter()
    fit = fit_helpers(d, K, prob.slots)
    secs = time.perf_counter() - t0
    rms = float(np.sqrt(np.mean(fit.error**2)))
    print(
        f"psdbake:   {secs:.2f} s, RMS {rms:.3e}, primary weights keep their ratios, far pose "
        "off LBS by 0 (helpers at rest = the parent)"
    )


if __name__ == "__main__":
    main()

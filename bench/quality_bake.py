"""The bake path of ``make quality``: one configuration per rig baked by ``bake_file``.

The sculpt files and a spec are written to ``bench/out/quality/``; the baked glTF is read
back with psdbake's rig layer, posed morph-then-skin at the ``Quality`` clip's key times
(the held-out and far poses) and compared with the in-memory result of the same
configuration. Split from ``bench/quality.py`` (issue 28).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench import quality_rigs as qr
from bench.quality_sweep import RIDGE, PoseSet, RigData, node_pose, relative_values, solve_config
from fixtures.truth import skinning_inputs, truth_pose
from psdbake.psd.kernels import kernel_info
from psdbake.psd.sigma_loo import choose_sigma
from psdbake.psd.wpsd.loo import TOLERANCE_SHARE
from psdbake.rig.skinning import blend_matrices

ROOT = Path(__file__).resolve().parent.parent

OUT = ROOT / "bench" / "out" / "quality"
PLOTS = ROOT / "bench" / "plots"


# ----------------------------------------------------------------------------- bake path
def _flow(value) -> str:
    return json.dumps(value)  # JSON is YAML flow syntax


def write_bake_inputs(data: RigData, method: str, folder: Path, param: str = "rotvec") -> Path:
    """Sculpt files (float32 .npy, truth at the default-N examples) and a spec."""
    case = data.case
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sculpts").mkdir(exist_ok=True)
    lines = [
        "psdbake: 1",
        f"mesh: {case.mesh}",
        "solver:",
        f"  method: {method}",
        "  kernel: gaussian",
        "  sigma: auto",
        "  falloff: none",  # like-for-like with solve_config (falloff: quality_defaults)
        "  normalize: " + ("above_one" if method == "wpsd" else "none"),
        *(["  bound: false"] if method == "wpsd" else []),  # solve_config has no bound
        f"  regularization: {RIDGE!r}",
        "controls:",
    ]
    for j in case.joints:
        lines += [f"  - joint: {j}", f"    rotation: {param}", f"    twist_axis: {case.twist_axis}"]
    lines.append("examples:")
    for name, pose in case.examples(case.n_default):
        npose = node_pose(data.rig, pose)
        sculpt = truth_pose(data.rig, npose, case.bulges).astype(np.float32)
        np.save(folder / "sculpts" / f"{name}.npy", sculpt)
        joints = {}
        for j in pose:
            node = data.rig.skeleton.names.index(j)
            joints[j] = {"quaternion": [float(v) for v in npose.rotation[0, node]]}
        lines += [
            f"  - name: {name}",
            f"    pose: {_flow({'joints': joints})}",
            f"    sculpt: sculpts/{name}.npy",
        ]
    lines += [
        "output:",
        "  animations: all",
        "  sample_rate: 30",
        "  tolerance: auto",
        "  max_targets: 256",
    ]
    spec = folder / f"{case.name}.{method}.yaml"
    spec.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return spec


def _sigma_rule(data: RigData, method: str, report) -> str:
    """The in-memory sigma rule of the bake's ``sigma: auto``: for WPSD the multiple
    leave-one-out chose (the report's), for the PSD Gaussian its leave-one-out multiple of
    the kernel's auto_scale x the mean (psdbake.psd.sigma_loo, recomputed: the same data)."""
    if method == "wpsd":
        return f"{report.sigma_scale:g}mean"
    names, ex_values, corr, _ = data.examples(data.case.n_default)
    space = data.space("rotvec")
    choice = choose_sigma(
        space.features(ex_values), names, corr, space=space, kernel="gaussian",
        ridge=RIDGE, max_offset=TOLERANCE_SHARE * report.tolerance,
    )  # fmt: skip
    return f"{choice.multiple * kernel_info('gaussian').auto_scale!r}mean"


def bake_check(data: RigData, glb: Path, method: str) -> dict:
    """Bake one configuration, read it back, pose it at the clip keys, compare."""
    from psdbake.bake.pipeline import bake_file
    from psdbake.gltf.document import load
    from psdbake.rig.clips import find_clip, read_clips, sample_clip
    from psdbake.rig.evaluate import pose_mesh_frames
    from psdbake.rig.mesh import find_mesh, read_mesh
    from psdbake.rig.skeleton import read_skeleton, read_skin

    case = data.case
    folder = OUT / case.name / method
    spec = write_bake_inputs(data, method, folder)
    out = folder / f"{case.name}_{method}_baked.glb"
    t0 = time.perf_counter()
    report = bake_file(glb, spec, out, force=True)
    seconds = time.perf_counter() - t0
    doc = load(out)
    mesh = read_mesh(doc, find_mesh(doc, case.mesh))
    skeleton = read_skeleton(doc)
    skin = read_skin(doc, mesh.skin)
    clip = find_clip(read_clips(doc), "Quality")
    poses = [("rest", {})] + case.held_out + case.far
    times = qr.KEY_DT * np.arange(len(poses))
    baked_pose = sample_clip(skeleton, clip, times)
    baked = pose_mesh_frames(mesh, skeleton, skin, baked_pose, mesh.nodes[0])
    # the same joint transforms on the unbaked rig (whose mesh has no psdbake targets)
    sampled = replace(
        data.rig.skeleton.rest_pose(len(times)),
        translation=baked_pose.translation.copy(),
        rotation=baked_pose.rotation.copy(),
        scale=baked_pose.scale.copy(),
        use_rest_matrix=baked_pose.use_rest_matrix,
    )
    # in memory, same configuration, at the same (read-back) poses
    values = relative_values(data.rig, case.joints, sampled)
    mats_base = [skinning_inputs(data.rig, sampled.frame(t)) for t in range(len(times))]
    blends = np.stack(
        [blend_matrices(data.rig.mesh.joints, data.rig.mesh.weights, m) for m, _ in mats_base]
    )
    bases = np.stack([b for _, b in mats_base])
    truths = np.stack(
        [truth_pose(data.rig, sampled.frame(t), case.bulges) for t in range(len(times))]
    )
    ps = PoseSet([n for n, _ in poses], values, blends, bases, truths, np.zeros((1, 1)))
    rule = _sigma_rule(data, method, report)
    s = solve_config(
        data,
        method,
        "gaussian",
        rule,
        "rotvec",
        case.n_default,
        "row" if method == "wpsd" else None,
        held=ps,
        far=ps,
    )
    memory = np.einsum("pvab,pvb->pva", blends[..., :3], bases + s.held) + blends[..., 3]
    diff = np.linalg.norm(baked - memory, axis=2).max()
    err_baked = np.linalg.norm(baked - truths, axis=2) / data.diag
    n_held = len(case.held_out)
    return {
        "rig": case.name,
        "method": method,
        "n": len(case.examples(case.n_default)),
        "tolerance": report.tolerance,
        "max_diff": float(diff),
        "max_diff_rel": float(diff / data.diag),
        "within": bool(diff <= report.tolerance),
        "targets": report.targets_added,
        "reported_bake_error": report.max_bake_error,
        "held_rms_baked": float(np.sqrt(np.mean(err_baked[1 : 1 + n_held] ** 2))),
        "far_rms_baked": float(np.sqrt(np.mean(err_baked[1 + n_held :] ** 2))),
        "frames": len(times),
        "seconds": seconds,
        "output": str(out.relative_to(ROOT)),
        "warnings": report.warnings,
    }

"""Sample-rig bakes for the live-driver tests (runtime/js, ``pose --drive``, three.js).

Fox (Walk/Run examples on the legs, four controls, rotvec and swing_twist, PSD Gaussian
with the default falloff) and CesiumMan (walk examples on the legs plus a procedural knee
bend, rotvec / swing / twist controls, inverse multiquadric, clamp, bounded normalize).
Sculpts are dual-quaternion skinning of the rig (fixtures/truth.py), so the correctives are
real (DQS minus LBS). Each bake's spec is written beside it.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from conftest import ROOT, SAMPLES
from scipy.spatial.transform import Rotation

from psdbake.bake.pipeline import bake_file
from psdbake.rig.clips import find_clip, sample_clip
from psdbake.rig.skeleton import find_node

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.truth import load_rig, truth_pose  # noqa: E402


@dataclass(frozen=True)
class LiveRig:
    name: str
    source: Path
    controls: list[str]  # spec lines of the controls
    clip_examples: list[tuple[str, float]]  # (clip, time)
    joint_examples: list[dict[str, tuple[str, float]]]  # {joint: (axis, degrees)} rest-relative
    solver: list[str]


FOX = LiveRig(
    "Fox",
    SAMPLES / "Fox/glTF-Binary/Fox.glb",
    [
        "  - {joint: b_LeftLeg01_015}",
        "  - {joint: b_LeftLeg02_016, rotation: swing_twist, twist_axis: x}",
        "  - {joint: b_RightLeg01_019}",
        "  - {joint: b_RightLeg02_020, rotation: swing_twist, twist_axis: x}",
    ],
    [("Walk", t) for t in (0.1, 0.35, 0.6)] + [("Run", t) for t in (0.1, 0.25, 0.4)],
    [],
    ["solver: {method: psd}"],
)

CESIUM = LiveRig(
    "CesiumMan",
    SAMPLES / "CesiumMan/glTF/CesiumMan.gltf",
    [
        "  - {joint: leg_joint_L_1}",
        "  - {joint: leg_joint_L_2, rotation: swing, twist_axis: x}",
        "  - {joint: leg_joint_R_1}",
        "  - {joint: leg_joint_R_2, rotation: twist, twist_axis: x}",
    ],
    [("animation_0", t) for t in (0.3, 0.8, 1.3, 1.8)],
    [{"leg_joint_L_2": ("z", 60.0), "leg_joint_R_2": ("x", 40.0)}],
    [
        "solver: {method: psd, kernel: inverse_multiquadric, clamp: true, "
        "normalize: bounded, falloff: auto}"
    ],
)

RIGS = {"Fox": FOX, "CesiumMan": CESIUM}


def bake_live_rig(rig_def: LiveRig, folder: Path) -> Path:
    """Bake ``rig_def`` into ``folder`` (sculpts, spec, ``<name>_baked.glb``)."""
    folder.mkdir(parents=True, exist_ok=True)
    rig = load_rig(rig_def.source)
    lines = ["psdbake: 1", f"mesh: {rig.mesh.index}", *rig_def.solver, "controls:"]
    lines += rig_def.controls
    lines += ["examples:"]
    for k, (clip_name, time) in enumerate(rig_def.clip_examples):
        clip = find_clip(rig.clips, clip_name)
        pose = sample_clip(rig.skeleton, clip, np.array([time]))
        np.save(folder / f"c{k}.npy", truth_pose(rig, pose).astype(np.float32))
        lines += [
            f"  - name: {clip_name}_{time:g}",
            f"    pose: {{animation: {clip_name}, time: {time!r}}}",
            f"    sculpt: c{k}.npy",
        ]
    for k, joints in enumerate(rig_def.joint_examples):
        pose = rig.skeleton.rest_pose()
        parts = []
        for name, (axis, degrees) in joints.items():
            node = find_node(rig.skeleton, name)
            rest = Rotation.from_quat(rig.skeleton.rest_rotation[node])
            local = (rest * Rotation.from_euler(axis, degrees, degrees=True)).as_quat()
            pose = pose.with_rotation(node, local)
            parts.append(f"{name}: {{quaternion: {local.tolist()}}}")
        np.save(folder / f"j{k}.npy", truth_pose(rig, pose).astype(np.float32))
        lines += [
            f"  - name: joints_{k}",
            f"    pose: {{joints: {{{', '.join(parts)}}}}}",
            f"    sculpt: j{k}.npy",
        ]
    spec = folder / "spec.yaml"
    spec.write_text("\n".join(lines) + "\n")
    out = folder / f"{rig_def.name}_baked.glb"
    bake_file(rig_def.source, spec, out)
    return out

"""The synthetic large rig of the end-to-end bake benchmark (``bench/bench_bake.py``).

Deterministic (no randomness; same parameters, same bytes). ``write_case(folder, size)``
writes into ``folder``:

- ``big.glb``: one mesh ``Body`` with TWO primitives, a left and a right limb (open tubes
  along +X and -X), ``vertices`` in total, float32 POSITION/NORMAL/WEIGHTS_0, UBYTE
  JOINTS_0, uint32 indices; a skeleton ``root`` + two chains ``L1..Ln`` / ``R1..Rn`` (25
  joints at the default 12 bones a chain), identity rest rotations; smooth 1-4 influence
  weights (each bone's weight is a compact (1 - (d/r)^2)^2 bump around its centre, with a
  radius cycling through 1.0-1.7 bone lengths so the influence count varies along the
  limb); two clips ``Wave`` and ``Reach`` of ``clip_seconds`` with a rotation key every
  1/30 s on every chain joint.
- ``sculpts/<example>.npy``: float32 (V, 3) posed sculpts. The "true" deformation is known:
  a bind-space corrective ``d`` (a smooth compact bulge on the child side of every joint the
  example moves, radial, larger on the bend's outer side) pushed through linear blend
  skinning, ``sculpt = LBS(bind + d)``; so psdbake's inversion must recover ``d``.
- ``psd.yaml`` and ``wpsd.yaml``: the same 8 rotation controls (``L2 L5 L8 L11 R2 R5 R8
  R11``) and 32 examples: each control alone at two poses (16), and 8 pairs of controls
  (adjacent on one limb, or mirrored across the two) at two poses each (16).

Uses :mod:`fixtures.rigs` for the tube geometry and the GLB encoding (no pygltflib).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fixtures.rigs import (
    FLOAT,
    IDENTITY_QUAT,
    Channel,
    Clip,
    Primitive,
    Rig,
    _Builder,
    glb_bytes,
    quat_axis_angle,
    quat_mul,
    tidy_influences,
    to_gltf,
    tube,
)

ROOT = Path(__file__).resolve().parent.parent

X, Y, Z = np.eye(3)
CONTROL_BONES = (2, 5, 8, 11)  # 1-based joint numbers on each chain used as controls
PAIRS = [
    ("L2", "L5"),
    ("L5", "L8"),
    ("L8", "L11"),
    ("R2", "R5"),
    ("R5", "R8"),
    ("R8", "R11"),
    ("L2", "R2"),
    ("L11", "R11"),
]


@dataclass(frozen=True)
class Size:
    vertices: int = 500_000  # total, split evenly over the two primitives
    segments: int = 200  # vertices around each tube
    bones: int = 12  # bones per chain (joints: 1 + 2 * bones)
    bone_length: float = 0.25
    radius: float = 0.1
    gap: float = 0.1  # the chains start this far from the root along +-X
    clip_seconds: float = 10.0
    fps: float = 30.0
    bulge: float = 0.02  # corrective amplitude (model units) per radian of rotation

    @property
    def rings(self) -> int:
        return self.vertices // 2 // self.segments


FULL = Size()
QUICK = Size(vertices=20_000, segments=40, clip_seconds=2.0)


def joint_names(size: Size) -> list[str]:
    return ["root"] + [f"{side}{k}" for side in "LR" for k in range(1, size.bones + 1)]


def control_names(size: Size) -> list[str]:
    return [f"{side}{k}" for side in "LR" for k in CONTROL_BONES if k <= size.bones]


def _f32(a: np.ndarray) -> np.ndarray:
    """Values exactly as the GLB stores them (float32), back in float64."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def _limb_weights(s: np.ndarray, size: Size, first_joint: int) -> tuple[np.ndarray, np.ndarray]:
    """Smooth 1-4 influence weights along a chain (s = distance along the limb)."""
    b = size.bone_length
    centres = (np.arange(size.bones) + 0.5) * b
    radii = b * (1.0 + 0.7 * (np.arange(size.bones) % 4) / 3.0)  # 1.0b .. 1.7b
    d = (s[:, None] - centres[None, :]) / radii[None, :]
    raw = np.clip(1.0 - d * d, 0.0, None) ** 2  # (n, bones), <= 4 non-zero per row
    order = np.argsort(-raw, axis=1, kind="stable")[:, :4]
    w = np.take_along_axis(raw, order, axis=1)
    w /= w.sum(axis=1, keepdims=True)
    w32 = w.astype(np.float32)
    # rows sum to 1 in float32: the largest weight absorbs the rounding
    w32[:, 0] = (1.0 - w32[:, 1:].astype(np.float64).sum(axis=1)).astype(np.float32)
    joints = (first_joint + order).astype(np.int64)
    return tidy_influences(joints, w32)


def build_rig(size: Size) -> tuple[Rig, list[Clip]]:
    """The two-limb rig (float32-exact arrays) and its two clips."""
    names = joint_names(size)
    n, b = size.bones, size.bone_length
    length = n * b
    parents = [-1]
    translations = [np.zeros(3)]
    for side, axis in (("L", X), ("R", -X)):
        for k in range(1, n + 1):
            parents.append(0 if k == 1 else names.index(f"{side}{k - 1}"))
            translations.append(axis * (size.gap if k == 1 else b))
    primitives = []
    for side, axis, first in (("L", X, 1), ("R", -X, 1 + n)):
        pos, nrm, tri, s = tube(
            axis * size.gap, axis, Y, length, size.radius, size.segments, size.rings
        )
        joints, weights = _limb_weights(s, size, first)
        primitives.append(
            Primitive(_f32(pos), _f32(nrm), joints, weights, tri, material=f"skin_{side}")
        )
    rig = Rig(
        name="big",
        node_name="Body",
        mesh_name="Body",
        joint_names=names,
        joint_parents=parents,
        joint_translations=_f32(np.array(translations)),
        joint_rotations=np.tile(IDENTITY_QUAT, (len(names), 1)),
        primitives=primitives,
        clip=_clip("Wave", size, 0),
        target_names=[],
        default_weights=[],
    )
    return rig, [rig.clip, _clip("Reach", size, 1)]


def _clip(name: str, size: Size, variant: int) -> Clip:
    """Every chain joint rotates about Z (bend) and Y (swing), smooth periodic curves."""
    times = np.arange(int(round(size.clip_seconds * size.fps)) + 1) / size.fps
    channels = []
    for side_index, side in enumerate("LR"):
        for k in range(1, size.bones + 1):
            phase = 0.7 * k + 1.3 * side_index + 2.1 * variant
            freq = (0.2 + 0.05 * (k % 3)) * (1.0 + 0.5 * variant)
            bend = (35.0 if k in CONTROL_BONES else 15.0) * np.sin(2 * np.pi * freq * times + phase)
            swing = 12.0 * np.sin(2 * np.pi * 0.5 * freq * times + 0.5 * phase)
            values = np.array(
                [
                    quat_mul(quat_axis_angle(Z, a), quat_axis_angle(Y, c))
                    for a, c in zip(bend, swing, strict=True)
                ]
            )
            for i in range(1, len(values)):  # hemisphere-continuous
                if np.dot(values[i], values[i - 1]) < 0.0:
                    values[i] = -values[i]
            channels.append(Channel(f"{side}{k}", "rotation", times, values))
    return Clip(name, channels)


def _gltf_with_clips(rig: Rig, clips: list[Clip]) -> bytes:
    """to_gltf writes ``rig.clip``; the further clips are appended to the same buffer."""
    document, blob = to_gltf(rig)
    b = _Builder()
    b.blob, b.views, b.accessors = bytearray(blob), document["bufferViews"], document["accessors"]
    node_index = {name: 1 + j for j, name in enumerate(rig.joint_names)}
    for clip in clips[1:]:
        samplers, channels = [], []
        for ch in clip.channels:
            t = b.add(ch.times, "SCALAR", FLOAT, min_max=True)
            v = b.add(ch.values, "VEC4", FLOAT)
            samplers.append({"input": t, "output": v, "interpolation": ch.interpolation})
            channels.append(
                {
                    "sampler": len(samplers) - 1,
                    "target": {"node": node_index[ch.target], "path": ch.path},
                }
            )
        document["animations"].append(
            {"name": clip.name, "samplers": samplers, "channels": channels}
        )
    while len(b.blob) % 4:
        b.blob.append(0)
    document["buffers"] = [{"byteLength": len(b.blob)}]
    return glb_bytes(document, bytes(b.blob))


# ------------------------------------------------------------------------ sculpts


def _rotation(axis: str, degrees: float) -> tuple[str, float]:
    """A single-axis rotation; the spec writes it as ``euler_deg`` (exact for one axis)."""
    return axis, degrees


def _quat(rotation: tuple[str, float]) -> np.ndarray:
    axis, degrees = rotation
    return quat_axis_angle({"x": X, "y": Y, "z": Z}[axis], degrees)


def examples(size: Size) -> list[dict]:
    """32 examples: {name, rotations: {joint: (axis, degrees)}} (singles, then pairs)."""
    out = []
    for j in control_names(size):
        out.append({"name": f"{j}_bend", "rotations": {j: _rotation("z", 60.0)}})
        out.append({"name": f"{j}_swing", "rotations": {j: _rotation("y", -45.0)}})
    for a, c in PAIRS:
        if a not in control_names(size) or c not in control_names(size):
            continue
        out.append(
            {
                "name": f"{a}_{c}_bend",
                "rotations": {a: _rotation("z", 45.0), c: _rotation("z", 45.0)},
            }
        )
        out.append(
            {
                "name": f"{a}_{c}_mixed",
                "rotations": {a: _rotation("z", -40.0), c: _rotation("y", 40.0)},
            }
        )
    return out


def _globals(rig: Rig, rotations: dict[str, np.ndarray]) -> np.ndarray:
    rot = np.tile(IDENTITY_QUAT, (len(rig.joint_names), 1))
    for name, r in rotations.items():
        rot[rig.joint_names.index(name)] = _quat(r)
    return rig.global_matrices(rot)


def _lbs(
    positions: np.ndarray, joints: np.ndarray, weights: np.ndarray, mats: np.ndarray
) -> np.ndarray:
    blended = np.einsum("vk,vkij->vij", weights, mats[joints])  # (V, 4, 4)
    return np.einsum("vij,vj->vi", blended[:, :3, :3], positions) + blended[:, :3, 3]


def corrective(rig: Rig, size: Size, rotations: dict[str, np.ndarray]) -> np.ndarray:
    """The known bind-space corrective (V, 3): a bulge on the child side of each moved joint."""
    b = size.bone_length
    out = np.zeros((len(rig.positions), 3))
    offset = 0
    for side, prim in zip("LR", rig.primitives, strict=True):
        n = len(prim.positions)
        p = prim.positions
        s = np.abs(p[:, 0]) - size.gap  # distance along the limb
        radial = p.copy()
        radial[:, 0] = 0.0
        radial /= np.linalg.norm(radial, axis=1, keepdims=True)
        for name, r in rotations.items():
            if not name.startswith(side):
                continue
            q = _quat(r)
            k = int(name[1:])
            angle = 2.0 * math.acos(min(1.0, abs(float(q[3]))))
            axis = np.asarray(q[:3]) / max(np.linalg.norm(q[:3]), 1e-12)
            centre = (k - 1 + 0.3) * b  # joint k sits at (k - 1) b along the limb
            t = (s - centre) / (0.6 * b)
            bump = np.clip(1.0 - t * t, 0.0, None) ** 2
            # the child bends towards ``inner``; the bulge is larger on the outer side
            inner = np.cross(axis, np.sign(p[:, 0:1]) * X)
            side_term = 0.5 - 0.5 * np.clip((radial * inner).sum(1), -1.0, 1.0)
            out[offset : offset + n] += (size.bulge * angle * bump * (0.4 + 0.6 * side_term))[
                :, None
            ] * radial
        offset += n
    return out


def sculpt(rig: Rig, size: Size, rotations: dict[str, np.ndarray]) -> np.ndarray:
    """float32 (V, 3) posed sculpt: LBS(bind + corrective) at the example pose."""
    mats = np.einsum("jab,jbc->jac", _globals(rig, rotations), _f32(rig.inverse_binds()))
    base = rig.positions + corrective(rig, size, rotations)
    return _lbs(base, rig.joints, rig.weights, mats).astype(np.float32)


# ------------------------------------------------------------------------ specs


def _spec(method: str, size: Size, exs: list[dict]) -> str:
    lines = [
        "psdbake: 1",
        "mesh: Body",
        "solver:",
        f"  method: {method}",
        "  kernel: gaussian",
        "  sigma: auto",
        "controls:",
    ]
    lines += [f"  - joint: {j}" for j in control_names(size)]
    lines.append("examples:")
    for e in exs:
        joints = ", ".join(
            f"{j}: {{euler_deg: [{', '.join(repr(degrees if a == axis else 0.0) for a in 'xyz')}]}}"
            for j, (axis, degrees) in e["rotations"].items()
        )
        lines += [
            f"  - name: {e['name']}",
            f"    pose: {{joints: {{{joints}}}}}",
            f"    sculpt: sculpts/{e['name']}.npy",
        ]
    lines += ["output:", "  animations: all", "  sample_rate: 30", "  tolerance: auto"]
    return "\n".join(lines) + "\n"


def write_case(folder: Path, size: Size = FULL) -> dict[str, Path]:
    """Write the rig, sculpts and specs (skipped when ``folder`` already holds this size,
    made by this version of the generator)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {"glb": folder / "big.glb", "psd": folder / "psd.yaml", "wpsd": folder / "wpsd.yaml"}
    manifest = folder / "manifest.json"
    source = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]
    wanted = json.dumps({**asdict(size), "generator": source}, sort_keys=True)
    if (
        manifest.exists()
        and manifest.read_text() == wanted
        and all(p.exists() for p in paths.values())
    ):
        return paths
    manifest.unlink(missing_ok=True)
    rig, clips = build_rig(size)
    paths["glb"].write_bytes(_gltf_with_clips(rig, clips))
    exs = examples(size)
    (folder / "sculpts").mkdir(exist_ok=True)
    for e in exs:
        np.save(folder / "sculpts" / f"{e['name']}.npy", sculpt(rig, size, e["rotations"]))
    for method in ("psd", "wpsd"):
        paths[method].write_text(_spec(method, size, exs))
    manifest.write_text(wanted)
    return paths


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "big")
    args = parser.parse_args()
    for key, path in write_case(args.out, QUICK if args.quick else FULL).items():
        print(f"{key}: {path} ({path.stat().st_size:,} bytes)")

"""A production-style character (issue 26): Mixamo-like skeleton, small corrections.

Deterministic (no randomness; same parameters, same bytes). ``write_case(folder)`` writes:

- ``character.glb``: a non-joint ``Armature`` node scaled 0.01 (centimetre joints, as
  Blender exports a Mixamo rig) holding a 67-joint skeleton (``Hips`` .. fingers, eyes and
  end joints), **identity rest rotations**; one mesh ``Body`` at the scene root (world
  metres) of tubes along the bones, about 16k vertices, float32 POSITION/NORMAL/WEIGHTS_0,
  UBYTE JOINTS_0; narrow two- and three-joint weight blends at every joint, so that LBS and
  DQS differ by only about 5e-5 of the bounding-box diagonal (RMS over the mesh and the
  examples, measured by :func:`correction_scale`); seven clips (``Walk``, ``Run``, ``Idle``,
  ``Jump``, ``Wave``, ``Crouch``, ``Turn``) with a rotation key on every joint at 30 fps
  and a ``Hips`` translation channel.
- ``sculpts/<example>.npy``: float32 (V, 3) posed sculpts, the truth being dual-quaternion
  skinning (:func:`fixtures.truth.dqs`), as the issue's three.js DQS truth.
- ``psd.yaml`` / ``wpsd.yaml`` / ``gaussian.yaml`` (WPSD, ``kernel: gaussian``): the
  defaults (``controls: all``), 17 examples at Walk and Run keyframes (every 4th key).

``python -m bench.make_character [FOLDER]`` writes the case (default
``bench/out/character``) and prints its sizes and LBS-vs-DQS scale.
"""

from __future__ import annotations

import hashlib
import math
import sys
from pathlib import Path

import numpy as np

from fixtures.rigs import (
    ARRAY_BUFFER,
    ELEMENT_ARRAY_BUFFER,
    FLOAT,
    UBYTE,
    USHORT,
    _Builder,
    _column_major,
    glb_bytes,
    quat_axis_angle,
    tidy_influences,
    tube,
)

ROOT = Path(__file__).resolve().parent.parent
FPS = 30.0
SCALE = 0.01  # the Armature node's scale: joints in centimetres
BLEND = 0.04  # half-width of each joint's weight blend, as a share of the bone
#: every clip angle is scaled by this: LBS vs DQS at about 5e-5 of the diagonal (issue 26)
AMPLITUDE = 0.65
X, Y, Z = np.eye(3)

#: (name, parent, offset from the parent in cm, tube radius in cm; 0: no tube)
_SPINE = [
    ("Hips", None, (0.0, 100.0, 0.0), 0.0),
    ("Spine", "Hips", (0.0, 10.0, 0.0), 13.0),
    ("Spine1", "Spine", (0.0, 12.0, 0.0), 14.0),
    ("Spine2", "Spine1", (0.0, 13.0, 0.0), 15.0),
    ("Neck", "Spine2", (0.0, 15.0, 0.0), 5.5),
    ("Head", "Neck", (0.0, 10.0, 0.0), 9.0),
    ("HeadTop_End", "Head", (0.0, 20.0, 0.0), 0.0),
    ("LeftEye", "Head", (3.0, 8.0, 8.0), 0.0),
    ("RightEye", "Head", (-3.0, 8.0, 8.0), 0.0),
]
FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


def _side(side: str, sign: float) -> list[tuple[str, str | None, tuple, float]]:
    out: list[tuple[str, str | None, tuple, float]] = [
        (f"{side}Shoulder", "Spine2", (sign * 6.0, 12.0, 0.0), 6.0),
        (f"{side}Arm", f"{side}Shoulder", (sign * 12.0, 0.0, 0.0), 5.0),
        (f"{side}ForeArm", f"{side}Arm", (sign * 28.0, 0.0, 0.0), 4.0),
        (f"{side}Hand", f"{side}ForeArm", (sign * 26.0, 0.0, 0.0), 3.0),
    ]
    for f, finger in enumerate(FINGERS):
        z = 3.0 - 1.5 * f
        first = (sign * (3.0 if f == 0 else 9.0), -1.0 if f == 0 else 0.0, z + (2 if f == 0 else 0))
        parent = f"{side}Hand"
        for k, offset in enumerate(
            [first, (sign * 3.5, 0, 0), (sign * 3.0, 0, 0), (sign * 2.5, 0, 0)]
        ):
            name = f"{side}Hand{finger}{k + 1}"
            out.append((name, parent, offset, 0.9 if k < 3 else 0.0))
            parent = name
    out += [
        (f"{side}UpLeg", "Hips", (sign * 9.0, -5.0, 0.0), 8.0),
        (f"{side}Leg", f"{side}UpLeg", (0.0, -44.0, 0.0), 6.0),
        (f"{side}Foot", f"{side}Leg", (0.0, -42.0, 0.0), 4.5),
        (f"{side}ToeBase", f"{side}Foot", (0.0, -6.0, 12.0), 3.5),
        (f"{side}Toe_End", f"{side}ToeBase", (0.0, 0.0, 7.0), 0.0),
    ]
    return out


JOINTS = _SPINE + _side("Left", 1.0) + _side("Right", -1.0)
NAMES = [j[0] for j in JOINTS]
PARENTS = [-1 if j[1] is None else NAMES.index(j[1]) for j in JOINTS]
OFFSETS = np.array([j[2] for j in JOINTS], dtype=np.float64)
RADII = np.array([j[3] for j in JOINTS])
assert len(NAMES) == 67


def rest_positions() -> np.ndarray:
    """(J, 3) joint positions in world metres at rest (identity rotations)."""
    out = np.zeros((len(NAMES), 3))
    for j, p in enumerate(PARENTS):
        out[j] = OFFSETS[j] * SCALE + (out[p] if p >= 0 else 0.0)
    return out


def _child(j: int) -> int:
    """The joint a bone of ``j`` points at: its first child (the main chain)."""
    return next(c for c, p in enumerate(PARENTS) if p == j)


def _owner(j: int) -> bool:
    return RADII[j] > 0


def build_mesh(density: float = 1.07) -> dict[str, np.ndarray]:
    """Tubes along every bone with a radius: positions/normals (V, 3), joints/weights
    (V, 4), triangles (F, 3). Weights: the bone's joint, blended with its parent's bone
    over the first BLEND of its length and with its child's over the last."""
    rest = rest_positions()
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("p", "n", "j", "w", "t")}
    count = 0
    for j in range(len(NAMES)):
        if not _owner(j):
            continue
        c = _child(j)
        start, end = rest[j], rest[c]
        length = float(np.linalg.norm(end - start))
        axis = (end - start) / length
        u = np.cross(axis, Z if abs(axis[2]) < 0.9 else X)
        u /= np.linalg.norm(u)
        r = RADII[j] * SCALE
        segments = max(8, int(round(density * 2 * math.pi * r / 0.012)))
        rings = max(4, int(round(density * length / 0.012)) + 1)
        pos, nrm, tri, s = tube(start, axis, u, length, r, segments, rings)
        t = s / length
        p = PARENTS[j]
        w_parent = 0.5 * (1 - _smooth(t / BLEND)) if p >= 0 and _owner(p) else 0 * t
        w_child = 0.5 * _smooth((t - 1 + BLEND) / BLEND) if _owner(c) else 0 * t
        joints = np.zeros((t.size, 4), dtype=np.int64)
        joints[:, 0], joints[:, 1], joints[:, 2] = j, max(p, 0), c
        weights = np.zeros((t.size, 4), dtype=np.float32)
        weights[:, 1] = w_parent.astype(np.float32)
        weights[:, 2] = w_child.astype(np.float32)
        rest_w = 1.0 - weights[:, 1].astype(np.float64) - weights[:, 2].astype(np.float64)
        weights[:, 0] = rest_w.astype(np.float32)
        joints, weights = tidy_influences(joints, weights)
        parts["p"].append(pos)
        parts["n"].append(nrm)
        parts["j"].append(joints)
        parts["w"].append(weights)
        parts["t"].append(tri + count)
        count += pos.shape[0]
    keys = {"p": "positions", "n": "normals", "j": "joints", "w": "weights", "t": "triangles"}
    return {keys[k]: np.concatenate(v) for k, v in parts.items()}


def _smooth(x: np.ndarray) -> np.ndarray:
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# ------------------------------------------------------------------------------ clips
#: per clip: duration s, frequency Hz, and amplitudes (degrees) per joint-name pattern
#: (axis, amplitude, phase in cycles); joints not matched get a small sway
CLIPS: dict[str, tuple[float, float, dict[str, tuple[np.ndarray, float, float]]]] = {
    "Walk": (1.0, 1.0, {"UpLeg": (X, 28, 0.0), "Leg": (X, 30, 0.2), "Foot": (X, 12, 0.4),
                        "Arm": (Z, 18, 0.5), "ForeArm": (Y, 15, 0.6), "Spine": (Y, 4, 0.0)}),
    "Run": (0.7, 1.0 / 0.7, {"UpLeg": (X, 45, 0.0), "Leg": (X, 55, 0.2), "Foot": (X, 20, 0.4),
                             "Arm": (Z, 30, 0.5), "ForeArm": (Y, 40, 0.6), "Spine": (Y, 8, 0.0)}),
    "Idle": (3.0, 1.0 / 3.0, {"Spine": (X, 3, 0.0), "Arm": (Z, 6, 0.3), "Head": (Y, 8, 0.1)}),
    "Jump": (1.2, 1.0 / 1.2, {"UpLeg": (X, 50, 0.0), "Leg": (X, 70, 0.0), "Arm": (X, 60, 0.1)}),
    "Wave": (2.0, 1.0, {"RightArm": (Z, 70, 0.0), "RightForeArm": (Y, 60, 0.25),
                        "RightHand": (Z, 25, 0.5)}),
    "Crouch": (2.0, 0.5, {"UpLeg": (X, 60, 0.0), "Leg": (X, 90, 0.0), "Foot": (X, 30, 0.0),
                          "Spine": (X, 15, 0.0)}),
    "Turn": (1.5, 1.0 / 1.5, {"Spine": (Y, 20, 0.0), "Neck": (Y, 25, 0.1), "Hips": (Y, 30, 0.0)}),
}  # fmt: skip


def clip_rotations(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(times (K,), local rotations (K, J, 4)) of one clip: every joint keyed at 30 fps."""
    duration, freq, table = CLIPS[name]
    times = np.arange(int(round(duration * FPS)) + 1) / FPS
    rot = np.zeros((times.size, len(NAMES), 4))
    rot[..., 3] = 1.0
    seed = sum(map(ord, name))
    for j, joint in enumerate(NAMES):
        match = [k for k in table if joint.endswith(k) or joint == k]
        mirror = -1.0 if joint.startswith("Right") else 1.0
        if match:
            axis, amp, phase = table[max(match, key=len)]
            phase += 0.5 if joint.startswith("Right") and not name == "Wave" else 0.0
        elif "Hand" in joint and joint[-1].isdigit():
            axis, amp, phase = Z, 10.0 * mirror, 0.1 * (seed % 7)  # a slow finger curl
        else:
            axis, amp, phase = Y, 2.0, 0.05 * ((seed + j) % 11)
        angle = amp * np.sin(2 * np.pi * (freq * times + phase))
        if name in ("Crouch", "Jump"):
            angle = amp * 0.5 * (1 - np.cos(2 * np.pi * freq * times))
        rot[:, j] = [quat_axis_angle(axis, AMPLITUDE * float(a)) for a in angle]
    return times, rot


# ------------------------------------------------------------------------------ glTF
def to_glb(mesh: dict[str, np.ndarray]) -> bytes:
    """The character's GLB: node 0 the mesh, node 1 the Armature, nodes 2.. the joints."""
    b = _Builder()
    attributes = {
        "POSITION": b.add(mesh["positions"], "VEC3", FLOAT, target=ARRAY_BUFFER, min_max=True),
        "NORMAL": b.add(mesh["normals"], "VEC3", FLOAT, target=ARRAY_BUFFER),
        "JOINTS_0": b.add(mesh["joints"], "VEC4", UBYTE, target=ARRAY_BUFFER),
        "WEIGHTS_0": b.add(mesh["weights"], "VEC4", FLOAT, target=ARRAY_BUFFER),
    }
    tri = mesh["triangles"].reshape(-1)
    index_type = USHORT if mesh["positions"].shape[0] < 65536 else 5125
    indices = b.add(tri, "SCALAR", index_type, target=ELEMENT_ARRAY_BUFFER)
    rest = rest_positions()
    inverse = np.tile(np.eye(4), (len(NAMES), 1, 1))
    # a joint's bind global is scale(0.01) then its centimetre position: the inverse is
    # x -> 100 x - position (the scale cancels in every joint matrix: rigid, as DQS needs)
    inverse[:, :3, :3] *= 1.0 / SCALE
    inverse[:, :3, 3] = -rest / SCALE
    ibm = b.add(_column_major(inverse).reshape(-1, 4, 4), "MAT4", FLOAT)
    nodes: list[dict] = [
        {"name": "Body", "mesh": 0, "skin": 0},
        {"name": "Armature", "scale": [SCALE] * 3, "children": [2]},
    ]
    for j, name in enumerate(NAMES):
        node: dict = {"name": name, "translation": [float(v) for v in OFFSETS[j]]}
        children = [2 + c for c, p in enumerate(PARENTS) if p == j]
        if children:
            node["children"] = children
        nodes.append(node)
    animations = []
    for clip in CLIPS:
        times, rot = clip_rotations(clip)
        t = b.add(times, "SCALAR", FLOAT, min_max=True)
        samplers, channels = [], []
        for j in range(len(NAMES)):
            samplers.append({"input": t, "output": b.add(rot[:, j], "VEC4", FLOAT)})
            channels.append({"sampler": j, "target": {"node": 2 + j, "path": "rotation"}})
        # as Blender exports a baked action: translation and scale keyed on every bone too
        # (constant but the Hips' bob), every key of the clip
        for j in range(len(NAMES)):
            move = np.tile(OFFSETS[j], (times.size, 1))
            if j == 0:
                move[:, 1] += 1.5 * np.sin(4 * np.pi * times / times[-1])
            for path, value in (("translation", move), ("scale", np.ones((times.size, 3)))):
                samplers.append({"input": t, "output": b.add(value, "VEC3", FLOAT)})
                channels.append(
                    {"sampler": len(samplers) - 1, "target": {"node": 2 + j, "path": path}}
                )
        animations.append({"name": clip, "samplers": samplers, "channels": channels})
    while len(b.blob) % 4:
        b.blob.append(0)
    document = {
        "asset": {"version": "2.0", "generator": "psdbake bench/make_character.py"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": nodes,
        "meshes": [{"name": "Body", "primitives": [{"attributes": attributes,
                                                     "indices": indices, "mode": 4}]}],
        "skins": [{"inverseBindMatrices": ibm, "joints": [2 + j for j in range(len(NAMES))],
                   "skeleton": 1}],
        "animations": animations,
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": len(b.blob)}],
    }  # fmt: skip
    return glb_bytes(document, bytes(b.blob))


# ------------------------------------------------------------------------------ examples
EXAMPLE_CLIPS = ("Walk", "Run")
STRIDE = 4  # examples at every 4th key of Walk (31 keys) and Run (22 keys): 8 + 6 + ...


def example_keys() -> list[tuple[str, int]]:
    """17 (clip, key) examples: Walk keys 2, 6, ..., 30 (8) and Run keys 1, 3, ..., 17 (9),
    skipping the keys of each clip that repeat its first pose."""
    walk = [("Walk", k) for k in range(2, 31, STRIDE)]
    run = [("Run", k) for k in range(1, 18, 2)]
    return walk + run


def _spec(method: str, kernel: str | None) -> str:
    lines = ["psdbake: 1", "mesh: Body", "solver:", f"  method: {method}"]
    if kernel is not None:
        lines.append(f"  kernel: {kernel}")
    lines.append("examples:")
    for clip, key in example_keys():
        lines += [
            f"  - name: {clip.lower()}_{key}",
            f"    pose: {{animation: {clip}, frame: {key}}}",
            f"    sculpt: sculpts/{clip.lower()}_{key}.npy",
        ]
    lines += ["output:", "  animations: all", "  max_targets: 64"]
    return "\n".join(lines) + "\n"


def write_case(folder: Path) -> dict[str, Path]:
    """Write the rig, the sculpts and the specs (kept when ``folder`` already holds what
    this version of the generator makes)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {
        "glb": folder / "character.glb",
        "psd": folder / "psd.yaml",
        "wpsd": folder / "wpsd.yaml",
        "gaussian": folder / "gaussian.yaml",
    }
    stamp = folder / "generator.txt"
    source = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]
    if stamp.exists() and stamp.read_text() == source and all(p.exists() for p in paths.values()):
        return paths
    stamp.unlink(missing_ok=True)
    paths["glb"].write_bytes(to_glb(build_mesh()))
    paths["psd"].write_text(_spec("psd", None))
    paths["wpsd"].write_text(_spec("wpsd", None))
    paths["gaussian"].write_text(_spec("wpsd", "gaussian"))
    (folder / "sculpts").mkdir(exist_ok=True)
    truth, _ = _example_truth(paths["glb"])
    for (clip, key), posed in zip(example_keys(), truth, strict=True):
        np.save(folder / "sculpts" / f"{clip.lower()}_{key}.npy", posed.astype(np.float32))
    stamp.write_text(source)
    return paths


def _example_truth(glb: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """DQS (the truth) and LBS of the mesh at every example pose, world space."""
    from fixtures.truth import dqs, load_rig
    from psdbake.rig.clips import sample_clip
    from psdbake.rig.skeleton import joint_matrices
    from psdbake.rig.skinning import lbs

    rig = load_rig(glb)
    clips = {c.name: c for c in rig.clips}
    mesh = rig.mesh
    truth, linear = [], []
    for clip, key in example_keys():
        c = clips[clip]
        pose = sample_clip(rig.skeleton, c, c.keyframe_times()[key : key + 1])
        mats = joint_matrices(rig.skin, rig.skeleton.global_matrices(pose))[0]
        truth.append(dqs(mesh.positions, mesh.joints, mesh.weights, mats))
        linear.append(lbs(mesh.positions, mesh.joints, mesh.weights, mats))
    return truth, linear


def correction_scale(glb: Path) -> float:
    """RMS over the examples and vertices of |LBS - DQS|, over the bbox diagonal."""
    from fixtures.truth import load_rig

    truth, linear = _example_truth(glb)
    diag = load_rig(glb).bbox_diagonal()
    err = np.stack([np.linalg.norm(a - b, axis=1) for a, b in zip(truth, linear, strict=True)])
    return float(np.sqrt(np.mean(err**2)) / diag)


def main() -> None:
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "bench" / "out" / "character"
    paths = write_case(folder)
    mesh = build_mesh()
    print(
        f"{folder}: {len(NAMES)} joints, {mesh['positions'].shape[0]} vertices, "
        f"{len(CLIPS)} clips, {len(example_keys())} examples; LBS vs DQS RMS "
        f"{correction_scale(paths['glb']):.3g} of the diagonal"
    )


if __name__ == "__main__":
    main()

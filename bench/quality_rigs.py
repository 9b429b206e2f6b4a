"""Procedural rigs for the deformation-quality benchmark (``bench/quality.py``).

Built with the fixture helpers of ``fixtures/rigs.py`` (tube, chain weights, glTF encoding)
and written to ``bench/out/quality/<rig>/<rig>.glb`` (git-ignored), so the benchmark reads
them back with psdbake's own layers exactly like the fixture files.

* ``elbow``, ``shoulder``, ``finger``: the fixture rigs (``fixtures/rigs.py`` builders),
  rebuilt with a benchmark clip instead of their own.
* ``forearm``: a candy-wrapper forearm. ``forearm`` (root, bone along +X) and ``wrist``
  at x = 0.8 m; a wide blend (half-width 0.35 m) spreads the wrist's twist along the
  forearm, so a twist about the bone axis collapses the LBS cross-section (a 50/50 ring at
  180 degrees has radius 0) while DQS keeps it round.
* ``hand``: a palm joint ``hand`` (root, along +X) and four fingers ``f0..f3`` side by side
  (z = -0.03 .. 0.03 m), each a chain ``f<i>_proximal`` -> ``f<i>_middle`` -> ``f<i>_distal``
  with identity rest rotations (bones along +X; curl about -Z, spread about Y, twist about X).
  Each finger is its own tube, bound to the palm at its base, so fingers share no vertices:
  the case weighted PSD was made for.

Every rig gets one clip, ``Quality``: key ``k`` at time ``k * KEY_DT`` holds the k-th pose of
the list it is built with (LINEAR), so the baked file's clip passes exactly through the
benchmark's held-out and far poses.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fixtures import rigs as fr

ROOT = Path(__file__).resolve().parent.parent

#: seconds between the keys of the ``Quality`` clip
KEY_DT = 0.5

FOREARM = {
    "length": 1.2,  # elbow (x=0) to the end of the hand stub
    "wrist": 0.8,  # the wrist joint
    "radius": 0.1,
    "segments": 24,
    "rings": 49,
    "blend": 0.35,  # half-width of the forearm/wrist blend: twist spread along the forearm
}

HAND = {
    "palm": 0.08,  # palm root (x=0) to the knuckles
    "lengths": (0.045, 0.028, 0.022),  # proximal, middle, distal
    "radius": 0.008,
    "spacing": 0.02,  # finger spacing along z
    "fingers": 4,
    "segments": 12,
    "rings": 40,
    "blend": 0.006,
}


def build_forearm() -> fr.Rig:
    p = FOREARM
    pos, nrm, tri, s = fr.tube(
        np.zeros(3), fr.X, fr.Y, p["length"], p["radius"], int(p["segments"]), int(p["rings"])
    )
    joints, weights = fr.chain_weights(s, [p["wrist"]], p["blend"])
    rest = np.tile(fr.IDENTITY_QUAT, (2, 1))
    return fr.Rig(
        name="forearm",
        node_name="Forearm",
        mesh_name="Forearm",
        joint_names=["forearm", "wrist"],
        joint_parents=[-1, 0],
        joint_translations=np.array([[0.0, 0.0, 0.0], [p["wrist"], 0.0, 0.0]]),
        joint_rotations=rest,
        primitives=[fr.Primitive(pos, nrm, joints, weights, tri)],
        clip=fr.Clip("Quality", []),
    )


def hand_joint_names() -> list[str]:
    names = ["hand"]
    for i in range(int(HAND["fingers"])):
        names += [f"f{i}_proximal", f"f{i}_middle", f"f{i}_distal"]
    return names


def build_hand() -> fr.Rig:
    p = HAND
    n_f = int(p["fingers"])
    palm = float(p["palm"])
    lengths = [float(v) for v in p["lengths"]]
    total = palm + sum(lengths)
    names = hand_joint_names()
    parents = [-1]
    translations = [[0.0, 0.0, 0.0]]
    pos_all, nrm_all, tri_all, j_all, w_all = [], [], [], [], []
    offset = 0
    for i in range(n_f):
        z = (i - (n_f - 1) / 2.0) * float(p["spacing"])
        base = 1 + 3 * i
        parents += [0, base, base + 1]
        translations += [[palm, 0.0, z], [lengths[0], 0.0, 0.0], [lengths[1], 0.0, 0.0]]
        pos, nrm, tri, s = fr.tube(
            np.array([0.0, 0.0, z]),
            fr.X,
            fr.Y,
            total,
            float(p["radius"]),
            int(p["segments"]),
            int(p["rings"]),
        )
        boundaries = list(np.cumsum([palm, *lengths[:-1]]))
        joints, weights = fr.chain_weights(s, boundaries, float(p["blend"]))
        remap = np.array([0, base, base + 1, base + 2])
        joints = np.where(weights != 0.0, remap[joints], 0)
        pos_all.append(pos)
        nrm_all.append(nrm)
        tri_all.append(tri + offset)
        j_all.append(joints)
        w_all.append(weights)
        offset += len(pos)
    prim = fr.Primitive(
        np.concatenate(pos_all),
        np.concatenate(nrm_all),
        np.concatenate(j_all),
        np.concatenate(w_all),
        np.concatenate(tri_all),
    )
    return fr.Rig(
        name="hand",
        node_name="Hand",
        mesh_name="Hand",
        joint_names=names,
        joint_parents=parents,
        joint_translations=np.array(translations),
        joint_rotations=np.tile(fr.IDENTITY_QUAT, (len(names), 1)),
        primitives=[prim],
        clip=fr.Clip("Quality", []),
    )


BUILDERS = {
    "elbow": fr.build_elbow,
    "forearm": build_forearm,
    "shoulder": fr.build_shoulder,
    "finger": fr.build_finger,
    "hand": build_hand,
}


def quality_clip(rig: fr.Rig, poses: list[dict[str, np.ndarray]]) -> fr.Clip:
    """Clip ``Quality``: key k (time k * KEY_DT) = poses[k] ({joint: parent-space delta
    quaternion}, ``local = delta * rest``; joints not listed at rest)."""
    times = KEY_DT * np.arange(len(poses))
    moved = sorted({j for pose in poses for j in pose}, key=rig.joint_names.index)
    channels = []
    for name in moved:
        j = rig.joint_names.index(name)
        deltas = [pose.get(name, fr.IDENTITY_QUAT) for pose in poses]
        channels.append(fr.rotation_channel(name, times, deltas, rig.joint_rotations[j]))
    return fr.Clip("Quality", channels)


def write_rig(name: str, poses: list[dict[str, np.ndarray]], out_dir: Path) -> Path:
    """Build rig ``name`` with the ``Quality`` clip through ``poses``; write its .glb."""
    rig = BUILDERS[name]()
    rig.clip = quality_clip(rig, poses)
    path = Path(out_dir) / name / f"{name}.glb"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(fr.rig_glb(rig))
    return path

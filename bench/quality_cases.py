"""The procedural rigs' cases of ``make quality``: examples, held-out and far poses.

Each :class:`Case` names a rig of ``bench/quality_rigs.py``, its control joints, the example
poses per number of examples N, the poses held out between the examples and the far poses
(another motion, where a corrective must do no harm). Poses are parent-space delta
quaternions per joint (``local = delta * rest``). Split from ``bench/quality.py`` (issue 28).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bench import quality_rigs as qr
from fixtures import rigs as fr
from fixtures.truth import Bulge

PARAMS = ["rotvec", "swing_twist", "quaternion"]

X, Y, Z = np.eye(3)
MZ = -Z


def q(axis: np.ndarray, deg: float) -> np.ndarray:
    return fr.quat_axis_angle(axis, deg)


def qm(*qs: np.ndarray) -> np.ndarray:
    """Product q1 * q2 * ... (the last is applied first)."""
    out = qs[0]
    for b in qs[1:]:
        out = fr.quat_mul(out, b)
    return out


Pose = dict[str, np.ndarray]  # joint -> parent-space delta quaternion (local = delta * rest)


# ----------------------------------------------------------------------------- cases
@dataclass
class Case:
    name: str
    mesh: str
    joints: list[str]  # control joints
    twist_axis: str
    examples: Callable[[int], list[tuple[str, Pose]]]
    n_values: list[int]  # argument of ``examples``
    n_default: int
    held_out: list[tuple[str, Pose]]
    far: list[tuple[str, Pose]]
    bulges: tuple[Bulge, ...] = ()
    params: list[str] = field(default_factory=lambda: list(PARAMS))
    bake_methods: tuple[str, ...] = ("psd",)
    note: str = ""


def _elbow() -> Case:
    def examples(n: int) -> list[tuple[str, Pose]]:
        return [(f"flex_{a:.0f}", {"lowerarm": q(Z, a)}) for a in 140.0 * np.arange(1, n + 1) / n]

    held = [(f"flex_{a}", {"lowerarm": q(Z, a)}) for a in (13, 29, 44, 61, 77, 92, 108, 123, 136)]
    far = [
        ("twist_90", {"lowerarm": q(X, 90)}),
        ("side_90", {"lowerarm": q(Y, 90)}),
        ("hyperextend_45", {"lowerarm": q(Z, -45)}),
        ("side_60_twist_60", {"lowerarm": qm(q(Y, 60), q(X, 60))}),
    ]
    return Case(
        "elbow",
        "Arm",
        ["lowerarm"],
        "x",
        examples,
        [1, 2, 3, 4, 6, 8],
        4,
        held,
        far,
        (Bulge("lowerarm", 0.03),),
        bake_methods=("psd", "wpsd"),
        note="flex about z, examples evenly in (0, 140] deg",
    )


def _forearm() -> Case:
    def examples(n: int) -> list[tuple[str, Pose]]:
        m = n // 2
        angles = [s * 150.0 * k / m for k in range(1, m + 1) for s in (1, -1)]
        return [(f"twist_{a:+.0f}", {"wrist": q(X, a)}) for a in angles]

    held = [
        (f"twist_{a:+d}", {"wrist": q(X, a)})
        for a in (-140, -115, -95, -60, -35, -15, 20, 40, 55, 85, 110, 130)
    ]
    far = [
        ("flex_80", {"wrist": q(Z, 80)}),
        ("extend_70", {"wrist": q(Z, -70)}),
        ("deviate_40", {"wrist": q(Y, 40)}),
        ("flex_60_deviate_30", {"wrist": qm(q(Y, 30), q(Z, 60))}),
    ]
    return Case(
        "forearm",
        "Forearm",
        ["wrist"],
        "x",
        examples,
        [2, 4, 6, 8],
        4,
        held,
        far,
        params=[*PARAMS, "twist"],
        note="twist about the bone axis, examples at +-150 k/m deg (DQS truth, no bulge)",
    )


def _halton(i: int, base: int) -> float:
    f, r = 1.0, 0.0
    while i > 0:
        f /= base
        r += f * (i % base)
        i //= base
    return r


def _arm(a: float, b: float) -> np.ndarray:
    """Shoulder delta: raise a (about +Z), then swing forward b (about -Y)."""
    return qm(q(Y, -b), q(Z, a))


def _shoulder() -> Case:
    def examples(n: int) -> list[tuple[str, Pose]]:
        out = []
        for i in range(1, n + 1):
            a, b = 80.0 * _halton(i, 2), -60.0 + 120.0 * _halton(i, 3)
            out.append((f"raise_{a:.0f}_swing_{b:+.0f}", {"upperarm": _arm(a, b)}))
        return out

    held = [
        (f"raise_{a}_swing_{b:+d}", {"upperarm": _arm(a, b)})
        for a in (10, 30, 50, 70)
        for b in (-45, -15, 15, 45)
    ]
    far = [
        ("twist_90", {"upperarm": q(X, 90)}),
        ("down_60", {"upperarm": _arm(-60, 0)}),
        ("raise_150", {"upperarm": _arm(150, 0)}),
        ("back_110", {"upperarm": _arm(0, -110)}),
    ]
    return Case(
        "shoulder",
        "Body",
        ["upperarm"],
        "y",
        examples,
        [2, 4, 6, 9, 12],
        6,
        held,
        far,
        (Bulge("upperarm", 0.015),),
        note="raise 0..80 x swing -60..60 deg (Halton examples, 4x4 grid held out)",
    )


FINGER_MAX = (90.0, 100.0, 70.0)  # proximal, middle, distal curl


def _single_joint_examples(chains: list[list[str]], k: int) -> list[tuple[str, Pose]]:
    out = []
    for chain in chains:
        for joint, peak in zip(chain, FINGER_MAX, strict=True):
            for j in range(1, k + 1):
                a = peak * j / k
                out.append((f"{joint}_{a:.0f}", {joint: q(MZ, a)}))
    return out


def _curl(chain: list[str], angles: tuple[float, float, float]) -> Pose:
    return {j: q(MZ, a) for j, a in zip(chain, angles, strict=True) if a}


def _finger() -> Case:
    chain = ["finger_proximal", "finger_middle", "finger_distal"]
    held = [
        ("prox_30", _curl(chain, (30, 0, 0))),
        ("mid_60", _curl(chain, (0, 60, 0))),
        ("dist_25", _curl(chain, (0, 0, 25))),
        ("hook", _curl(chain, (0, 90, 60))),
        ("fist", _curl(chain, (70, 90, 60))),
        ("half_fist", _curl(chain, (35, 45, 30))),
        ("prox_50_mid_30", _curl(chain, (50, 30, 0))),
        ("prox_80_dist_40", _curl(chain, (80, 0, 40))),
    ]
    # phalanges: bone along local +Y (Blender), curl about -Z, spread about X, twist about Y
    far = [
        ("hyperextend_30", {j: q(Z, 30) for j in chain}),
        ("spread_30", {chain[0]: q(X, 30)}),
        ("twist_60", {chain[0]: q(Y, 60)}),
        ("spread_30_twist_45", {chain[0]: qm(q(X, 30), q(Y, 45))}),
    ]
    return Case(
        "finger",
        "Finger",
        chain,
        "y",
        lambda k: _single_joint_examples([chain], k),
        [1, 2, 3, 4],
        2,
        held,
        far,
        (
            Bulge("finger_proximal", 0.002),
            Bulge("finger_middle", 0.0015),
            Bulge("finger_distal", 0.001),
        ),
        bake_methods=("psd", "wpsd"),
        note="examples curl one joint at a time (k angles per joint, N = 3k); held "
        "out: single joints between them and combinations",
    )


def _hand() -> Case:
    names = qr.hand_joint_names()[1:]
    chains = [names[3 * i : 3 * i + 3] for i in range(4)]

    def pose(angles: list[tuple[float, float, float]]) -> Pose:
        out: Pose = {}
        for chain, a in zip(chains, angles, strict=True):
            out.update(_curl(chain, a))
        return out

    rng = np.random.default_rng(6)
    held = [
        ("fist", pose([(70, 90, 60)] * 4)),
        ("half_fist", pose([(35, 45, 30)] * 4)),
        ("point", pose([(0, 0, 0)] + [(80, 95, 65)] * 3)),
        ("roll", pose([(20, 20, 10), (40, 50, 30), (60, 70, 45), (80, 95, 65)])),
        ("pinch", pose([(45, 50, 30), (0, 0, 0), (0, 0, 0), (0, 0, 0)])),
    ]
    for i in range(5):
        held.append(
            (
                f"random_{i}",
                pose(
                    [
                        tuple(float(v) for v in rng.uniform(0, 1, 3) * np.array(FINGER_MAX))
                        for _ in range(4)
                    ]
                ),
            )
        )
    spread = (-20, -7, 7, 20)
    far = [
        ("spread", {c[0]: q(Y, s) for c, s in zip(chains, spread, strict=True)}),
        ("hyperextend_25", {j: q(Z, 25) for j in names}),
        ("twist_40", {c[0]: q(X, 40) for c in chains}),
        (
            "spread_fist",
            {
                **pose([(70, 90, 60)] * 4),
                **{c[0]: qm(q(Y, s), q(MZ, 70)) for c, s in zip(chains, spread, strict=True)},
            },
        ),
    ]
    return Case(
        "hand",
        "Hand",
        names,
        "x",
        lambda k: _single_joint_examples(chains, k),
        [1, 2, 3],
        2,
        held,
        far,
        tuple(Bulge(j, g) for c in chains for j, g in zip(c, (0.002, 0.0015, 0.001), strict=True)),
        bake_methods=("psd", "wpsd"),
        note="4 fingers x 3 joints; examples curl one joint at a time (N = 12k); "
        "held out: several joints and fingers at once",
    )


CASES = [_elbow, _forearm, _shoulder, _finger, _hand]

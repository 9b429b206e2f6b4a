"""Deformation quality: LBS alone vs PSD vs WPSD on held-out and far poses (``make quality``).

For each procedural rig (``bench/quality_rigs.py``: elbow, candy-wrapper forearm, shoulder,
three-joint finger, four-finger hand) the true deformation is dual-quaternion skinning plus
the crease bulge of ``fixtures/truth.py``. N example sculpts are sampled from the truth;
each is pulled back through the skin (``psdbake.rig.skinning.invert_lbs``) to a bind-space
corrective; the solver core (``psdbake.psd``) predicts the corrective at

* **held-out** poses: between the examples (the motion the examples sample), and
* **far** poses: another motion (other axes / other joints), where a corrective must do
  no harm: error no worse than LBS alone,

then the mesh is posed morph-then-LBS and compared with the truth. Errors are vertex
distances relative to the bind-pose bounding-box diagonal: RMS over every vertex of every
pose of the set, and the max.

Sweeps: kernels x sigma rules x rotation parameterizations x numbers of examples N.
WPSD runs with two sigma bases: ``row`` (the core's default: per skin-weight row mean
pairwise weighted distance) and ``global`` (one sigma for all rows, the PSD auto sigma:
what ``psdbake bake`` passes).

Bake path: one configuration per rig is baked by ``psdbake.bake.pipeline.bake_file`` from
sculpt files and a spec written to ``bench/out/quality/``, read back with psdbake's rig
layer and posed morph-then-skin at the ``Quality`` clip's key times (the held-out and far
poses), and compared with the in-memory result of the same configuration.

Then :mod:`quality_defaults`: falloff, normalization, kernel and sigma candidates on the
Khronos sample rigs (skipped when ``../shared`` is absent) and on these rigs, and the bound
on the chain rig (``bench/out/quality/defaults.md`` / ``defaults.json``).

Outputs: ``bench/out/quality/results.json`` (every configuration), ``tables.md`` (the
tables of bench/README.md), plots in ``bench/plots/`` (matplotlib optional).
Run: ``.venv/bin/python -m bench.quality [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from bench import quality_rigs as qr
from fixtures import rigs as fr
from fixtures.truth import Bulge, FixtureRig, load_rig, skinning_inputs, truth_pose
from psdbake.bake.spec.model import SolverSpec
from psdbake.errors import PsdbakeError
from psdbake.psd import wpsd
from psdbake.psd.kernels import kernel_info
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.psd.solve import IllConditionedWarning
from psdbake.psd.solve import build as psd_build
from psdbake.psd.solve import solve as psd_solve
from psdbake.rig.skinning import apply_blend, blend_matrices, invert_lbs

ROOT = Path(__file__).resolve().parent.parent

OUT = ROOT / "bench" / "out" / "quality"
PLOTS = ROOT / "bench" / "plots"

RIDGE = SolverSpec.model_fields["regularization"].default  # the spec's, not a copy
KERNELS = ["gaussian", "inverse_multiquadric", "wendland", "thin_plate", "cubic", "linear"]
SIGMA_RULES = ["mean", "0.5mean", "2mean", "nn"]
PARAMS = ["rotvec", "swing_twist", "quaternion"]
#: a far pose is "harmed" when the method's RMS or max error there exceeds LBS's by this
HARM_RATIO = 1.05
PLOT_LINES = [
    ("psd", None, "gaussian", "mean", "o-"),
    ("psd", None, "gaussian", "nn", "o--"),
    ("psd", None, "wendland", "mean", "o:"),
    ("wpsd", "row", "gaussian", "mean", "s-"),
    ("wpsd", "row", "gaussian", "nn", "s--"),
    ("wpsd", "global", "gaussian", "mean", "^-"),
]
#: (kernel, sigma rule) rows of the number-of-examples table
N_TABLE_CONFIGS = [
    ("gaussian", "mean"),
    ("gaussian", "nn"),
    ("inverse_multiquadric", "nn"),
    ("wendland", "mean"),
]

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


# ----------------------------------------------------------------------------- evaluation
@dataclass
class PoseSet:
    names: list[str]
    values: list[np.ndarray]  # per control (P, 4) relative rotations
    blends: np.ndarray  # (P, V, 3, 4)
    base: np.ndarray  # (P, V, 3) morphed bind positions
    truth: np.ndarray  # (P, V, 3)
    lbs_err: np.ndarray  # (P, V) relative LBS error


def node_pose(rig: FixtureRig, pose: Pose):
    out = rig.skeleton.rest_pose()
    for joint, delta in pose.items():
        node = rig.skeleton.names.index(joint)
        out = out.with_rotation(node, fr.quat_mul(delta, rig.skeleton.rest_rotation[node]))
    return out


def relative_values(rig: FixtureRig, joints: list[str], nodepose) -> list[np.ndarray]:
    """Per control joint: q_rest^-1 q_local (T, 4), like the bake's PoseSpaceBinding."""
    out = []
    for joint in joints:
        node = rig.skeleton.names.index(joint)
        rest = Rotation.from_quat(rig.skeleton.rest_rotation[node])
        out.append((rest.inv() * Rotation.from_quat(nodepose.rotation[:, node])).as_quat())
    return out


class RigData:
    """One case loaded: rig, pose sets, examples per N with correctives."""

    def __init__(self, case: Case, glb: Path) -> None:
        self.case = case
        self.rig = load_rig(glb, case.mesh)
        self.diag = self.rig.bbox_diagonal()
        mesh = self.rig.mesh
        self.vertices = mesh.vertex_count
        slots = {int(n): s for s, n in enumerate(self.rig.skin.joints)}
        self.skin_weights = np.zeros((mesh.vertex_count, len(case.joints)))
        for c, joint in enumerate(case.joints):
            slot = slots[self.rig.skeleton.names.index(joint)]
            self.skin_weights[:, c] = np.where(mesh.joints == slot, mesh.weights, 0.0).sum(1)
        self.held = self.pose_set(case.held_out)
        self.far = self.pose_set(case.far)
        self._examples: dict[int, tuple[list[str], list[np.ndarray], np.ndarray, int]] = {}

    def pose_set(self, poses: list[tuple[str, Pose]]) -> PoseSet:
        mesh = self.rig.mesh
        values, blends, bases, truths = [], [], [], []
        for _, pose in poses:
            npose = node_pose(self.rig, pose)
            mats, base = skinning_inputs(self.rig, npose)
            values.append(relative_values(self.rig, self.case.joints, npose))
            blends.append(blend_matrices(mesh.joints, mesh.weights, mats))
            bases.append(base)
            truths.append(truth_pose(self.rig, npose, self.case.bulges))
        vals = [np.concatenate([v[c] for v in values]) for c in range(len(self.case.joints))]
        blends_a, base_a, truth_a = np.stack(blends), np.stack(bases), np.stack(truths)
        lbs = np.stack([apply_blend(b, p) for b, p in zip(blends_a, base_a, strict=True)])
        err = np.linalg.norm(lbs - truth_a, axis=2) / self.diag
        return PoseSet([n for n, _ in poses], vals, blends_a, base_a, truth_a, err)

    def examples(self, n: int) -> tuple[list[str], list[np.ndarray], np.ndarray, int]:
        """(names, per-control values (N, 4), correctives (N+1, V, 3) rest first, regularized
        vertex count over all examples)."""
        if n not in self._examples:
            mesh = self.rig.mesh
            names, values, corr, regularized = [], [], [np.zeros((self.vertices, 3))], 0
            for name, pose in self.case.examples(n):
                npose = node_pose(self.rig, pose)
                mats, base = skinning_inputs(self.rig, npose)
                sculpt = truth_pose(self.rig, npose, self.case.bulges)
                sculpt = sculpt.astype(np.float32).astype(np.float64)  # as a sculpt file
                delta, report = invert_lbs(sculpt, base, mesh.joints, mesh.weights, mats)
                names.append(name)
                values.append(relative_values(self.rig, self.case.joints, npose))
                corr.append(delta)
                regularized += report.count
            vals = [np.concatenate([v[c] for v in values]) for c in range(len(self.case.joints))]
            self._examples[n] = (names, vals, np.stack(corr), regularized)
        return self._examples[n]

    def space(self, param: str) -> PoseSpace:
        return PoseSpace(
            [
                Control(j, parameterization=param, twist_axis=self.case.twist_axis)
                for j in self.case.joints
            ]
        )


def errors(ps: PoseSet, deltas: np.ndarray, diag: float) -> np.ndarray:
    posed = np.einsum("pvab,pvb->pva", ps.blends[..., :3], ps.base + deltas) + ps.blends[..., 3]
    return np.linalg.norm(posed - ps.truth, axis=2) / diag


def rule_sigma(rule: str, dist: np.ndarray) -> float:
    """Sigma from the (N, N) example distance matrix (rest included)."""
    n = dist.shape[0]
    iu = np.triu_indices(n, k=1)
    mean = float(np.mean(dist[iu]))
    if rule.endswith("mean"):  # "mean", "0.5mean", "2mean", ...
        return float(rule.removesuffix("mean") or 1.0) * mean
    if rule == "nn":
        d = dist + np.diag(np.full(n, np.inf))
        return float(np.mean(d.min(axis=1)))
    raise ValueError(rule)


def wpsd_row_sigma(system: wpsd.WPSDSystem, rule: str) -> np.ndarray:
    """Per-row sigma for ``rule``, on the per-row weighted distances (the core's default
    ``row`` base is rule ``mean``)."""
    mean = system.row_sigma / wpsd.AUTO_SIGMA_SCALE  # the plain per-row mean distance
    if rule.endswith("mean"):
        return mean * float(rule.removesuffix("mean") or 1.0)
    out = mean.copy()
    d2 = system.example_sq_distances
    for u in range(system.rows.shape[0]):
        reps = system.structures[int(system.row_structure[u])].reps
        if reps.size < 2:
            continue
        r = np.sqrt(np.einsum("abc,c->ab", d2[np.ix_(reps, reps)], system.rows[u]))
        np.fill_diagonal(r, np.inf)
        out[u] = float(np.mean(r.min(axis=1)))
    return out


@dataclass
class Solved:
    held: np.ndarray  # (P, V, 3) deltas
    far: np.ndarray
    weight_range: tuple[float, float] | None
    sigma: float
    condition: float
    ill: bool


def solve_config(
    data: RigData,
    method: str,
    kernel: str,
    rule: str,
    param: str,
    n: int,
    base: str | None,
    held: PoseSet | None = None,
    far: PoseSet | None = None,
    clamp: bool = False,
) -> Solved:
    names, values, corr, _ = data.examples(n)
    held = held or data.held
    far = far or data.far
    space = data.space(param)
    fx = space.features(values)
    fh, ff = space.features(held.values), space.features(far.values)
    allx = np.concatenate([space.rest_features()[None], fx])
    dist = space.distance_matrix(allx, allx)
    sigma = rule_sigma(rule, dist)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", IllConditionedWarning)
        if method == "psd":
            solver = psd_solve(
                psd_build(
                    fx, names, space=space, kernel=kernel, sigma=sigma, ridge=RIDGE, clamp=clamp
                )
            )
            wh, wf = solver.evaluate(fh), solver.evaluate(ff)
            dh = solver.evaluate_deltas(fh, corr)
            df = solver.evaluate_deltas(ff, corr)
            both = np.concatenate([wh, wf])
            wr = (float(both.min()), float(both.max()))
            cond = solver.condition
        else:
            system = wpsd.build(
                fx,
                names,
                data.skin_weights,
                space=space,
                kernel=kernel,
                sigma=None if base == "row" else sigma,
                ridge=RIDGE,
            )
            if base == "row":
                system = replace(system, row_sigma=wpsd_row_sigma(system, rule))
            solver = wpsd.solve(system)
            dh = solver.evaluate_deltas(fh, corr)
            df = solver.evaluate_deltas(ff, corr)
            wr, cond = None, solver.worst_condition
    ill = any(issubclass(w.category, IllConditionedWarning) for w in caught)
    return Solved(dh, df, wr, sigma, float(cond), ill)


def summarize(err: np.ndarray, lbs: np.ndarray) -> dict[str, float]:
    rms_p = np.sqrt(np.mean(err**2, axis=1))
    lrms_p = np.sqrt(np.mean(lbs**2, axis=1))
    max_p, lmax_p = err.max(axis=1), lbs.max(axis=1)
    harmed = (rms_p > HARM_RATIO * lrms_p) | (max_p > HARM_RATIO * lmax_p)
    return {
        "rms": float(np.sqrt(np.mean(err**2))),
        "max": float(err.max()),
        "harmed": int(harmed.sum()),
        "worst_ratio": float(np.max(rms_p / lrms_p)),
    }


def run_config(
    data: RigData,
    method: str,
    kernel: str,
    rule: str,
    param: str,
    n: int,
    base: str | None,
    clamp: bool = False,
) -> dict:
    row = {
        "rig": data.case.name,
        "method": method,
        "kernel": kernel,
        "sigma_rule": rule,
        "param": param,
        "n": len(data.examples(n)[0]),
        "n_arg": n,
        "sigma_base": base,
        "clamp": clamp,
    }
    try:
        s = solve_config(data, method, kernel, rule, param, n, base, clamp=clamp)
    except PsdbakeError as exc:
        row["status"] = f"n/a: {exc.message if hasattr(exc, 'message') else exc}"[:160]
        return row
    eh = errors(data.held, s.held, data.diag)
    ef = errors(data.far, s.far, data.diag)
    sh, sf = summarize(eh, data.held.lbs_err), summarize(ef, data.far.lbs_err)
    row.update(
        status="ill-conditioned" if s.ill else "ok",
        sigma=s.sigma,
        condition=s.condition,
        weight_range=s.weight_range,
        held_rms=sh["rms"],
        held_max=sh["max"],
        far_rms=sf["rms"],
        far_max=sf["max"],
        far_harmed=sf["harmed"],
        far_worst_ratio=sf["worst_ratio"],
        far_poses=len(data.far.names),
        held_per_pose=np.sqrt(np.mean(eh**2, axis=1)).tolist(),
        far_per_pose=np.sqrt(np.mean(ef**2, axis=1)).tolist(),
    )
    return row


def lbs_row(data: RigData) -> dict:
    sh = summarize(data.held.lbs_err, data.held.lbs_err)
    sf = summarize(data.far.lbs_err, data.far.lbs_err)
    return {
        "rig": data.case.name,
        "method": "lbs",
        "status": "ok",
        "held_rms": sh["rms"],
        "held_max": sh["max"],
        "far_rms": sf["rms"],
        "far_max": sf["max"],
        "far_harmed": 0,
        "far_worst_ratio": 1.0,
        "far_poses": len(data.far.names),
        "held_per_pose": np.sqrt(np.mean(data.held.lbs_err**2, axis=1)).tolist(),
        "far_per_pose": np.sqrt(np.mean(data.far.lbs_err**2, axis=1)).tolist(),
    }


def sweep(data: RigData, quick: bool) -> list[dict]:
    case = data.case
    rows = [lbs_row(data)]
    n0 = case.n_default
    kernels = ["gaussian", "wendland"] if quick else KERNELS
    rules = ["mean"] if quick else SIGMA_RULES
    params = ["rotvec"] if quick else case.params
    seen = set()

    def add(
        method: str,
        kernel: str,
        rule: str,
        param: str,
        n: int,
        base: str | None,
        clamp: bool = False,
    ) -> None:
        key = (method, kernel, rule, param, n, base, clamp)
        if key in seen:
            return
        seen.add(key)
        rows.append(run_config(data, method, kernel, rule, param, n, base, clamp))

    for param in params:  # the grid at the default N
        for kernel in kernels:
            for rule in rules:
                add("psd", kernel, rule, param, n0, None)
                for base in ("row", "global"):
                    add("wpsd", kernel, rule, param, n0, base)
    for n in case.n_values if not quick else [n0]:  # every N: kernels x sigma rules
        for param in params:
            for kernel in kernels:
                for rule in rules:
                    add("psd", kernel, rule, param, n, None)
                    for base in ("row", "global"):
                        add("wpsd", kernel, rule, param, n, base)
    if not quick:  # PSD with clamp: true (weights clipped to [0, 1])
        for n in case.n_values:
            for kernel in ("gaussian", "inverse_multiquadric", "wendland"):
                for rule in ("mean", "0.5mean"):
                    add("psd", kernel, rule, "rotvec", n, None, clamp=True)
    return rows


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
    s = solve_config(
        data,
        method,
        "gaussian",
        # = sigma: auto (per row for WPSD, the multiple leave-one-out chose, which the
        # report names; the kernel's auto_scale x the mean for PSD)
        f"{report.sigma_scale:g}mean"
        if method == "wpsd"
        else f"{kernel_info('gaussian').auto_scale:g}mean",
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


# ----------------------------------------------------------------------------- plots
def plot_error_vs_n(rows: list[dict], datas: dict[str, RigData]) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed (pip install '.[plots]'): skipping plots")
        return None
    fig, axes = plt.subplots(2, len(datas), figsize=(4 * len(datas), 6.5), squeeze=False)
    for col, name in enumerate(datas):
        lbs = next(r for r in rows if r["rig"] == name and r["method"] == "lbs")
        for rowi, key in enumerate(("held_rms", "far_rms")):
            ax = axes[rowi, col]
            for method, base, kernel, rule, style in PLOT_LINES:
                sel = sorted(
                    (
                        r
                        for r in rows
                        if r["rig"] == name
                        and r["method"] == method
                        and r.get("sigma_base") == base
                        and r.get("kernel") == kernel
                        and r.get("sigma_rule") == rule
                        and r.get("param") == "rotvec"
                        and not r.get("clamp")
                        and ok(r)
                    ),
                    key=lambda r: r["n"],
                )
                label = method.upper() + (f" {base}" if base else "") + f" {kernel} {rule}"
                ax.plot([r["n"] for r in sel], [r[key] for r in sel], style, label=label)
            ax.axhline(lbs[key], color="k", lw=1, ls=":", label="LBS alone")
            ax.set_yscale("log")
            ax.set_title(f"{name}: {'held-out' if rowi == 0 else 'far'} poses", fontsize=10)
            ax.set_xlabel("examples N")
            if col == 0:
                ax.set_ylabel("RMS vertex error / bbox diagonal")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(
        "Error against number of examples (rotvec; WPSD row = per-row sigma, "
        "global = one sigma, what the bake passes)"
    )
    fig.tight_layout()
    PLOTS.mkdir(parents=True, exist_ok=True)
    path = PLOTS / "error_vs_examples.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_driver_weights(datas: dict[str, RigData]) -> Path | None:
    """Elbow: PSD cardinal weights over the fixture's Flex clip (0 -> 120 -> 0 deg) for three
    kernel / sigma choices; and the fixture elbow spec baked, its weights channel read back."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    from psdbake.bake.pipeline import bake_file
    from psdbake.gltf.document import load
    from psdbake.rig.clips import find_clip, read_clips, sample_channel, sample_clip
    from psdbake.rig.mesh import find_mesh, read_mesh

    fixture = load_rig(ROOT / "fixtures" / "elbow" / "elbow.glb", "Arm")
    clip = find_clip(fixture.clips, "Flex")
    t = np.linspace(clip.start, clip.start + clip.duration, 241)
    values = relative_values(fixture, ["lowerarm"], sample_clip(fixture.skeleton, clip, t))
    data = datas["elbow"]
    names, ex_values, _, _ = data.examples(data.case.n_default)
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    panels = (("gaussian", "mean"), ("gaussian", "0.5mean"), ("wendland", "mean"))
    for ax, (kernel, rule) in zip(axes[:3], panels, strict=True):
        space = data.space("rotvec")
        fx = space.features(ex_values)
        allx = np.concatenate([space.rest_features()[None], fx])
        sigma = rule_sigma(rule, space.distance_matrix(allx, allx))
        solver = psd_solve(
            psd_build(fx, names, space=space, kernel=kernel, sigma=sigma, ridge=RIDGE)
        )
        w = solver.evaluate(space.features(values))
        for k, n in enumerate(solver.names):
            ax.plot(t, w[:, k], label=n)
        ax.set_title(f"elbow PSD N=4, {kernel}, sigma {rule} = {sigma:.2f} rad", fontsize=10)
        ax.set_xlabel("Flex clip time (s): 0 -> 120 deg -> 0")
        ax.axhline(0, color="k", lw=0.5)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("driver weight c_k(x(t))")
    axes[0].legend(fontsize=7)
    # the fixture spec (5 examples, swing_twist) baked: curve keys as written vs exact
    out = OUT / "elbow_fixture_psd_baked.glb"
    bake_file(
        ROOT / "fixtures" / "elbow" / "elbow.glb",
        ROOT / "fixtures" / "elbow" / "elbow.psd.yaml",
        out,
        force=True,
    )
    doc = load(out)
    mesh = read_mesh(doc, find_mesh(doc, "Arm"))
    baked_clip = find_clip(read_clips(doc), "Flex")
    ch = next(c for c in baked_clip.channels if c.path == "weights")
    keys = ch.values()
    dense = sample_channel(ch, t)
    block = doc.json["meshes"][mesh.index]["extras"]["psdbake"]
    first = block.get("first_target", mesh.target_count - keys.shape[1])
    ax = axes[3]
    for m in range(first, mesh.target_count):
        (line,) = ax.plot(t, dense[:, m], lw=1, label=mesh.target_names[m])
        ax.plot(ch.input, keys[:, m], ".", color=line.get_color(), ms=4)
    ax.set_title(
        "fixture elbow.psd.yaml baked: weights channel\n(lines: LINEAR playback, "
        f"dots: {len(ch.input)} keys)",
        fontsize=9,
    )
    ax.set_xlabel("Flex clip time (s)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = PLOTS / "driver_weights.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- tables
def fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2e}"


def pick(rows: list[dict], **kw) -> dict | None:
    """First row matching ``kw`` (clamped PSD rows only when asked for with clamp=True)."""
    for r in rows:
        if r.get("clamp") and not kw.get("clamp"):
            continue
        if all(r.get(k) == v for k, v in kw.items()):
            return r
    return None


def ok(r: dict | None) -> bool:
    return r is not None and not r["status"].startswith("n/a")


def cell(r: dict | None) -> str:
    if not ok(r):
        return "n/a"
    return (
        f"{r['held_rms']:.2e} / {r['held_max']:.2e} | {r['far_rms']:.2e} / "
        f"{r['far_max']:.2e} | {r['far_harmed']}/{r['far_poses']}"
    )


def tables(rows: list[dict], bakes: list[dict], datas: dict[str, RigData]) -> str:
    out: list[str] = []
    add = out.append
    add("### Headline: default N, sigma auto (gaussian unless named)\n")
    add(
        "Vertex error relative to the bbox diagonal. Far harmed: far poses where the method's "
        "RMS or max error exceeds LBS alone's by more than 5%.\n"
    )
    add("| rig | N | method | held-out RMS | held-out max | far RMS | far max | far harmed |")
    add("|---|---|---|---|---|---|---|---|")
    for name, data in datas.items():
        n0 = data.case.n_default
        base = dict(rig=name, kernel="gaussian", sigma_rule="mean", n_arg=n0)
        entries = [
            ("LBS alone", pick(rows, rig=name, method="lbs")),
            ("PSD rotvec", pick(rows, method="psd", param="rotvec", **base)),
            ("PSD swing_twist", pick(rows, method="psd", param="swing_twist", **base)),
            (
                "WPSD rotvec, row sigma (core default)",
                pick(rows, method="wpsd", param="rotvec", sigma_base="row", **base),
            ),
            (
                "WPSD rotvec, global sigma (what bake does)",
                pick(rows, method="wpsd", param="rotvec", sigma_base="global", **base),
            ),
            (
                "PSD rotvec, wendland",
                pick(rows, method="psd", param="rotvec", **{**base, "kernel": "wendland"}),
            ),
            (
                "WPSD rotvec, wendland, row sigma",
                pick(
                    rows,
                    method="wpsd",
                    param="rotvec",
                    sigma_base="row",
                    **{**base, "kernel": "wendland"},
                ),
            ),
        ]
        for label, r in entries:
            if not ok(r):
                add(f"| {name} | {len(data.examples(n0)[0])} | {label} | n/a | | | | |")
                continue
            add(
                f"| {name} | {len(data.examples(n0)[0])} | {label} | {r['held_rms']:.2e} | "
                f"{r['held_max']:.2e} | {r['far_rms']:.2e} | {r['far_max']:.2e} | "
                f"{r['far_harmed']}/{r['far_poses']} |"
            )
    add("")

    # kernel x sigma grid per rig (rotvec, default N): held-out RMS and far harm
    add("### Kernels x sigma rules (rotvec, default N)\n")
    add(
        "Held-out RMS (far RMS); `!k` = k far poses harmed; n/a = not solvable (WPSD has no "
        "linear tail; ill-conditioned). LBS alone in the first row.\n"
    )
    for name, data in datas.items():
        lbs = pick(rows, rig=name, method="lbs")
        n0 = data.case.n_default
        add(f"**{name}** (LBS alone: {lbs['held_rms']:.2e} ({lbs['far_rms']:.2e}))\n")
        add("| method | kernel | " + " | ".join(SIGMA_RULES) + " |")
        add("|---|---|" + "---|" * len(SIGMA_RULES))
        for method, base in (("psd", None), ("wpsd", "row"), ("wpsd", "global")):
            for kernel in KERNELS:
                cells = []
                for rule in SIGMA_RULES:
                    r = pick(
                        rows,
                        rig=name,
                        method=method,
                        sigma_base=base,
                        kernel=kernel,
                        sigma_rule=rule,
                        param="rotvec",
                        n_arg=n0,
                    )
                    if not ok(r):
                        cells.append("n/a")
                        continue
                    harm = f" !{r['far_harmed']}" if r["far_harmed"] else ""
                    cells.append(f"{r['held_rms']:.2e} ({r['far_rms']:.2e}){harm}")
                if all(c == "n/a" for c in cells) and method == "wpsd":
                    continue
                label = method.upper() + (f" {base}" if base else "")
                add(f"| {label} | {kernel} | " + " | ".join(cells) + " |")
        add("")

    add("### Rotation parameterizations (gaussian, sigma auto, default N)\n")
    add("Held-out RMS (far RMS), `!k` far poses harmed.\n")
    add("| rig | method | " + " | ".join([*PARAMS, "twist"]) + " |")
    add("|---|---|" + "---|" * (len(PARAMS) + 1))
    for name, data in datas.items():
        for method, base in (("psd", None), ("wpsd", "row"), ("wpsd", "global")):
            cells = []
            for param in [*PARAMS, "twist"]:
                r = pick(
                    rows,
                    rig=name,
                    method=method,
                    sigma_base=base,
                    kernel="gaussian",
                    sigma_rule="mean",
                    param=param,
                    n_arg=data.case.n_default,
                )
                if r is None:
                    cells.append("")
                elif not ok(r):
                    cells.append("n/a")
                else:
                    harm = f" !{r['far_harmed']}" if r["far_harmed"] else ""
                    cells.append(f"{r['held_rms']:.2e} ({r['far_rms']:.2e}){harm}")
            add(
                f"| {name} | {method.upper()}{' ' + base if base else ''} | "
                + " | ".join(cells)
                + " |"
            )
    add("")

    add("### Number of examples (rotvec)\n")
    add("Held-out RMS (far RMS), `!k` far poses harmed.\n")
    for name, data in datas.items():
        ns = data.case.n_values
        labels = [str(len(data.examples(n)[0])) for n in ns]
        add(f"**{name}**\n")
        add("| method | " + " | ".join(f"N={x}" for x in labels) + " |")
        add("|---|" + "---|" * len(ns))
        lbs = pick(rows, rig=name, method="lbs")
        add(
            "| LBS alone | "
            + " | ".join(f"{lbs['held_rms']:.2e} ({lbs['far_rms']:.2e})" for _ in ns)
            + " |"
        )
        for method, base in (("psd", None), ("wpsd", "row"), ("wpsd", "global")):
            for kernel, rule in N_TABLE_CONFIGS:
                cells = []
                for n in ns:
                    r = pick(
                        rows,
                        rig=name,
                        method=method,
                        sigma_base=base,
                        kernel=kernel,
                        sigma_rule=rule,
                        param="rotvec",
                        n_arg=n,
                    )
                    if not ok(r):
                        cells.append("n/a")
                        continue
                    harm = f" !{r['far_harmed']}" if r["far_harmed"] else ""
                    cells.append(f"{r['held_rms']:.2e} ({r['far_rms']:.2e}){harm}")
                add(
                    f"| {method.upper()}{' ' + base if base else ''} {kernel} {rule} | "
                    + " | ".join(cells)
                    + " |"
                )
        add("")

    add("### Defaults across rigs\n")
    add(
        "Per configuration (default N): geometric mean over the 5 rigs of held-out RMS / LBS "
        "held-out RMS (lower is better), worst far RMS / LBS far RMS over rigs, far poses "
        "harmed in total (of " + str(sum(len(d.far.names) for d in datas.values())) + ").\n"
    )
    add(
        "| method | kernel | sigma | param | held/LBS (geo-mean) | worst far/LBS | far harmed |"
        " rigs solved |"
    )
    add("|---|---|---|---|---|---|---|---|")
    agg = aggregate(rows, datas)
    for a in sorted(agg, key=lambda a: (a["method"], a["sigma_base"] or "", a["geo"])):
        add(
            f"| {a['method'].upper()}{' ' + a['sigma_base'] if a['sigma_base'] else ''} | "
            f"{a['kernel']} | {a['sigma_rule']} | {a['param']} | {a['geo']:.3f} | "
            f"{a['worst_far']:.2f} | {a['harmed']} | {a['solved']}/{a['total']} |"
        )
    add("")

    add("### Defaults across rigs and every N\n")
    add(
        "Same measures over every (rig, N) pair of the sweep ("
        + str(sum(len(d.case.n_values) for d in datas.values()))
        + " pairs): geometric mean "
        "of held-out RMS / LBS, worst far RMS / LBS, far poses harmed (of "
        + str(sum(len(d.case.n_values) * len(d.far.names) for d in datas.values()))
        + "), pairs solved.\n"
    )
    add(
        "| method | kernel | sigma | param | held/LBS (geo-mean) | worst far/LBS | far harmed |"
        " pairs solved |"
    )
    add("|---|---|---|---|---|---|---|---|")
    agg = aggregate(rows, datas, every_n=True)
    for a in sorted(agg, key=lambda a: (a["method"], a["sigma_base"] or "", a["geo"])):
        add(
            f"| {a['method'].upper()}{' ' + a['sigma_base'] if a['sigma_base'] else ''} | "
            f"{a['kernel']} | {a['sigma_rule']} | {a['param']} | {a['geo']:.3f} | "
            f"{a['worst_far']:.2f} | {a['harmed']} | {a['solved']}/{a['total']} |"
        )
    add("")

    if bakes:
        add(
            "### Bake path (glTF written by bake_file, read back, morph-then-skin at the "
            "clip keys)\n"
        )
        add(
            "| rig | method | N | targets | clip keys checked | max \\|baked - in-memory\\| | "
            "tolerance | within | held-out RMS (baked) | far RMS (baked) | bake s |"
        )
        add("|---|---|---|---|---|---|---|---|---|---|---|")
        for b in bakes:
            add(
                f"| {b['rig']} | {b['method'].upper()} | {b['n']} | {b['targets']} | "
                f"{b['frames']} | {b['max_diff']:.2e} ({b['max_diff_rel']:.1e} diag) | "
                f"{b['tolerance']:.2e} | {'yes' if b['within'] else 'NO'} | "
                f"{b['held_rms_baked']:.2e} | {b['far_rms_baked']:.2e} | {b['seconds']:.1f} |"
            )
        add("")
    return "\n".join(out)


def aggregate(rows: list[dict], datas: dict[str, RigData], every_n: bool = False) -> list[dict]:
    """Per configuration over rigs (default N) or over every (rig, N) pair."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["method"] == "lbs" or r.get("param") == "twist":
            continue
        if not every_n and r["n_arg"] != datas[r["rig"]].case.n_default:
            continue
        key = (
            r["method"] + (" clamp" if r.get("clamp") else ""),
            r["sigma_base"],
            r["kernel"],
            r["sigma_rule"],
            r["param"],
        )
        groups.setdefault(key, []).append(r)
    out = []
    for (method, base, kernel, rule, param), rs in groups.items():
        good = [r for r in rs if ok(r)]
        if not good:
            continue
        ratios, far = [], []
        for r in good:
            lbs = pick(rows, rig=r["rig"], method="lbs")
            ratios.append(r["held_rms"] / lbs["held_rms"])
            far.append(r["far_rms"] / lbs["far_rms"])
        out.append(
            {
                "method": method,
                "sigma_base": base,
                "kernel": kernel,
                "sigma_rule": rule,
                "param": param,
                "solved": len(good),
                "total": len(rs),
                "geo": float(math.exp(np.mean(np.log(ratios))))
                if len(good) == len(rs)
                else float("nan"),
                "worst_far": float(max(far)),
                "harmed": sum(r["far_harmed"] for r in good),
            }
        )
    return [a for a in out if a["solved"] == a["total"]] + [
        a for a in out if a["solved"] < a["total"]
    ]


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="gaussian/wendland, auto sigma, rotvec, default N only"
    )
    parser.add_argument("--no-bake", action="store_true", help="skip the bake path")
    parser.add_argument("--rigs", nargs="*", default=None, help="subset of rigs")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    OUT.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    datas: dict[str, RigData] = {}
    glbs: dict[str, Path] = {}
    for make in CASES:
        case = make()
        if args.rigs and case.name not in args.rigs:
            continue
        poses = [{}] + [p for _, p in case.held_out] + [p for _, p in case.far]
        glbs[case.name] = qr.write_rig(case.name, poses, OUT)
        data = RigData(case, glbs[case.name])
        datas[case.name] = data
        t1 = time.perf_counter()
        rs = sweep(data, args.quick)
        rows += rs
        print(
            f"{case.name}: {data.vertices} vertices, {len(rs)} configurations, "
            f"{time.perf_counter() - t1:.1f} s",
            flush=True,
        )
    bakes = []
    if not args.no_bake:
        for name, data in datas.items():
            for method in data.case.bake_methods:
                b = bake_check(data, glbs[name], method)
                bakes.append(b)
                print(
                    f"bake {name} {method}: max |baked - in-memory| = {b['max_diff']:.3g} "
                    f"(tolerance {b['tolerance']:.3g}), {b['targets']} targets, "
                    f"{b['seconds']:.1f} s",
                    flush=True,
                )
    text = tables(rows, bakes, datas)
    (OUT / "tables.md").write_text(text + "\n", encoding="utf-8")
    with open(OUT / "results.json", "w", encoding="utf-8") as fh:
        json.dump(
            {
                "rows": rows,
                "bakes": bakes,
                "cases": {
                    n: {
                        "note": d.case.note,
                        "vertices": d.vertices,
                        "held_out": d.held.names,
                        "far": d.far.names,
                        "diag": d.diag,
                    }
                    for n, d in datas.items()
                },
            },
            fh,
            indent=1,
            default=float,
        )
    print(text)
    # falloff, normalization and the defaults on the real rigs and the chain
    from bench import quality_defaults

    print(quality_defaults.run(datas, quick=args.quick), flush=True)
    if not args.quick and len(datas) == len(CASES):
        for p in (plot_error_vs_n(rows, datas), plot_driver_weights(datas)):
            if p is not None:
                print(f"wrote {p.relative_to(ROOT)}")
    print(
        f"results: {(OUT / 'results.json').relative_to(ROOT)}, tables: "
        f"{(OUT / 'tables.md').relative_to(ROOT)}; {time.perf_counter() - t0:.1f} s total"
    )


if __name__ == "__main__":
    main()

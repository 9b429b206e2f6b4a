"""The in-memory sweep of ``make quality``: each configuration solved and scored.

:class:`RigData` loads one case (rig, pose sets, examples per N pulled back through the skin
with ``invert_lbs``); :func:`solve_config` predicts the correctives at the held-out and far
poses with PSD or WPSD; :func:`run_config` scores them against the truth (vertex error
relative to the bind-pose bbox diagonal; a far pose is harmed when the RMS or max error
exceeds LBS alone's by ``HARM_RATIO``); :func:`sweep` runs the grid of kernels x sigma rules x
parameterizations x N. Split from ``bench/quality.py`` (issue 28).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from bench.quality_cases import Case, Pose
from fixtures import rigs as fr
from fixtures.truth import FixtureRig, load_rig, skinning_inputs, truth_pose
from psdbake.bake.spec.model import SolverSpec
from psdbake.errors import PsdbakeError
from psdbake.psd import wpsd
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.psd.solve import IllConditionedWarning
from psdbake.psd.solve import build as psd_build
from psdbake.psd.solve import solve as psd_solve
from psdbake.rig.skinning import apply_blend, blend_matrices, invert_lbs

RIDGE = SolverSpec.model_fields["regularization"].default  # the spec's, not a copy
KERNELS = ["gaussian", "inverse_multiquadric", "wendland", "thin_plate", "cubic", "linear"]
SIGMA_RULES = ["mean", "0.5mean", "2mean", "nn"]
#: a far pose is "harmed" when the method's RMS or max error there exceeds LBS's by this
HARM_RATIO = 1.05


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

"""The PSD system a bake solves (also the WPSD drivers' live fallback), with the spec's
``sigma: auto`` resolved.

``sigma: auto`` is, for the kernels of :data:`psdbake.psd.sigma_loo.LOO_KERNELS` (the
Gaussian), the multiple of the kernel's automatic sigma with the least leave-one-out
error of the examples (:mod:`psdbake.psd.sigma_loo`); for the others None (the solver's
fixed ``auto_scale`` x the mean pairwise example distance). The ridge may move an
example by at most ``TOLERANCE_SHARE`` of the bake tolerance, as for WPSD.
"""

from __future__ import annotations

import numpy as np

from psdbake.bake.examples.correctives import Example, stacked_correctives
from psdbake.bake.spec.model import SolverSpec, Spec
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding
from psdbake.psd.falloff import rest_metric_weights, uses_rest_metric
from psdbake.psd.pose_space import PoseSpace
from psdbake.psd.sigma_loo import LOO_KERNELS, choose_sigma
from psdbake.psd.solve import PSDSolver
from psdbake.psd.solve import build as build_psd
from psdbake.psd.solve import solve as solve_psd
from psdbake.psd.wpsd.loo import TOLERANCE_SHARE


def psd_sigma(
    solver: SolverSpec,
    space: PoseSpace,
    features: np.ndarray,
    examples: list[Example],
    tolerance: float,
) -> float | None:
    """Sigma (feature units) for :func:`psdbake.psd.solve.build`, or None for its own
    automatic rule. ``features`` (N, D) of the sculpted ``examples``, in order."""
    if solver.sigma != "auto":
        return float(solver.sigma)
    if solver.kernel not in LOO_KERNELS or not examples:
        return None
    block = stacked_correctives(examples)  # (1 + N, V, 3), rest row zeros
    if block is None:
        block = np.zeros((1 + len(examples), *np.asarray(examples[0].corrective).shape))
        for k, e in enumerate(examples):
            block[1 + k] = e.corrective
    return choose_sigma(
        features,
        [e.name for e in examples],
        block if solver.rest_example else block[1:],
        space=space,
        kernel=solver.kernel,
        degree=solver.polynomial,
        ridge=solver.regularization,
        include_rest=solver.rest_example,
        max_offset=TOLERANCE_SHARE * tolerance,
    ).sigma


def solve_psd_system(
    spec: Spec,
    binding: PoseSpaceBinding,
    rig: BakeRig,
    examples: list[Example],
    notes: list[str],
    tolerance: float,
) -> PSDSolver:
    """The cardinal PSD system over the examples; its ill-conditioning note is appended
    to ``notes`` (reported, not printed). ``tolerance``: the bake's (model units)."""
    s = spec.solver
    features = np.concatenate([binding.features(rig, e.pose) for e in examples])
    metric = None
    if examples and uses_rest_metric(s.method, s.kernel):  # WPSD's fallback keeps its own
        block = stacked_correctives(examples)  # rest row zeros: adds nothing
        if block is None:
            block = np.stack([np.asarray(e.corrective) for e in examples])
        metric = rest_metric_weights(block, binding.skin_weights(rig))
    system = build_psd(
        features,
        [e.name for e in examples],
        space=binding.space,
        kernel=s.kernel,
        sigma=psd_sigma(s, binding.space, features, examples, tolerance),
        degree=s.polynomial,
        ridge=s.regularization,
        include_rest=s.rest_example,
        clamp=s.clamp,
        normalize=s.normalize_mode() if s.method == "psd" else "none",
        falloff=s.falloff,
        rest_metric=metric,
    )
    solver = solve_psd(system, warn=False)  # its warning is reported, not printed
    if solver.condition_note is not None:
        notes.append(solver.condition_note)
    return solver

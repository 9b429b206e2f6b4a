"""From solved pose-space deformation to plain morph targets and per-frame target weights.

PSD (exact). In cardinal form ``delta_i(x) = sum_k c_k(x) d_ik``: each non-rest example's
corrective ``d_k`` is one morph target and ``c_k(x(t))`` is its weight at frame t. Nothing
is approximated; the only losses are float32 storage and the curve reduction.

WPSD (encoded). Each vertex has its own cardinal weights ``c_ik(x)``, which plain morph
targets cannot express: :mod:`psdbake.bake.encode.wpsd` factors the exact per-frame field
into a basis chosen per bake by its measured error.
"""

from __future__ import annotations

import numpy as np

from psdbake.bake.encode import lowrank
from psdbake.bake.encode.encoding import Encoding, support_of
from psdbake.bake.threads import worker_count
from psdbake.psd.solve import PSDSolver

__all__ = ["encode_psd"]


def encode_psd(solver: PSDSolver, correctives: np.ndarray, frames: np.ndarray) -> Encoding:
    """One target per non-rest example; weights are the cardinal weights.

    ``correctives`` (N, V, 3) in the solver's example order (rest row zeros); ``frames``
    (F, D) pose features.
    """
    keep = [k for k in range(solver.n_examples) if k != solver.rest_index]
    support = support_of(correctives)
    # keep is a run of rows (the rest row first or absent): slice it, so only the support
    # rows are copied, not every example's whole mesh first
    rows = (
        correctives[keep[0] : keep[-1] + 1]
        if keep and keep == list(range(keep[0], keep[-1] + 1))
        else correctives[keep]
    )
    targets = np.take(rows, support, axis=1)  # C-contiguous: no second (N, S, 3) copy
    exact = solver.evaluate(frames)[:, keep]
    # What the drivers give at each example pose: one-hot up to the ridge, clamp and
    # normalization, which the example residuals must include.
    example_weights = solver.evaluate(solver.features)[:, keep]
    flat = targets.reshape(len(keep), -1)

    def error_of(weights: np.ndarray) -> lowrank.Errors:
        # the error of weights w is (w - exact) T: measured against a zero field
        diff = weights - exact[: len(weights)]
        return lowrank.measure(None, -diff, flat, support.size, workers=worker_count())

    return Encoding(
        support=support,
        targets=targets,
        frame_weights=exact,
        example_weights=example_weights,
        mixing=np.eye(solver.n_examples)[:, keep],
        exact_error=0.0,
        error_of=error_of,
    )

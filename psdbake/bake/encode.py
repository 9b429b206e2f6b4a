"""From solved pose-space deformation to plain morph targets and per-frame target weights.

PSD (exact). In cardinal form ``delta_i(x) = sum_k c_k(x) d_ik``: each non-rest example's
corrective ``d_k`` is one morph target and ``c_k(x(t))`` is its weight at frame t. Nothing
is approximated; the only losses are float32 storage and the curve reduction.

WPSD (encoded). Each vertex has its own cardinal weights ``c_ik(x)``, which plain morph
targets cannot express: :mod:`psdbake.bake.encode_wpsd` factors the exact per-frame field
into a basis chosen per bake by its measured error.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psdbake.bake import lowrank
from psdbake.bake.encode_wpsd import encode_wpsd
from psdbake.bake.threads import worker_count
from psdbake.psd.solve import PSDSolver

if TYPE_CHECKING:
    from psdbake.bake.encode_unit import UnitMap

__all__ = ["Encoding", "encode_psd", "encode_wpsd", "support_of"]


@dataclass(frozen=True)
class Encoding:
    """Targets and their weights, on the support vertices.

    ``support`` (S,) vertex indices; ``targets`` (M, S, 3) bind-space POSITION deltas;
    ``frame_weights`` (F, M) target weights at every frame (clip samples then example
    poses); ``example_weights`` (N, M) the target weights the bake gives at each example
    pose (rows in the solver's example order, rest included; what the example residuals
    are measured with); ``mixing`` (N, M) the matrix E of live evaluation, target weights
    = c(x) E with c the PSD cardinal weights: for PSD the selection of each example's own
    target (exactly the baked curves), for WPSD the basis coefficients at each example;
    ``exact_error`` max vertex error of the encoding itself over all frames (0 for PSD);
    ``error_of(weights)`` measures the errors (per-frame max and sum of squares over the
    support vertices) of other weights (the reduced, float32 curves) against the exact
    result; ``name`` the encoding (``psd``, ``svd``, ``weighted_svd``); ``lower_bound``
    the max error no encoding with this many targets can beat (0 for PSD); ``offset``
    (M,) live target weights = c(x) E + offset (None: zeros; ``output.weights: unit``
    gives each target its weight at signed weight 0, and the default weights are
    :attr:`defaults`); ``unit`` the unit map (:mod:`psdbake.bake.encode_unit`) or None.
    """

    support: np.ndarray
    targets: np.ndarray
    frame_weights: np.ndarray
    example_weights: np.ndarray
    mixing: np.ndarray
    exact_error: float
    error_of: Callable[[np.ndarray], lowrank.Errors]
    name: str = "psd"
    lower_bound: float = 0.0
    offset: np.ndarray | None = None
    unit: UnitMap | None = None

    @property
    def defaults(self) -> np.ndarray:
        """(M,) the default weights of the targets (``mesh.weights``): the rest pose."""
        m = self.targets.shape[0]
        return np.zeros(m) if self.offset is None else np.asarray(self.offset, dtype=float)


def support_of(correctives: np.ndarray) -> np.ndarray:
    """Vertices (S,) moved by any example; correctives (N, V, 3). One example at a time
    (``np.any(c != 0, axis=(0, 2))`` made an (N, V, 3) bool temporary and reduced it
    over a short axis: 5x slower at 500k x 33)."""
    n, v = correctives.shape[0], correctives.shape[1]
    flat = np.zeros(v * 3, dtype=bool)
    for k in range(n):
        flat |= np.not_equal(correctives[k], 0.0).reshape(-1)
    return np.flatnonzero(flat[0::3] | flat[1::3] | flat[2::3])


def empty_encoding(n_examples: int, n_frames: int) -> Encoding:
    """No example moves anything: no targets."""
    empty = np.zeros((n_examples, 0))

    def error_of(w: np.ndarray) -> lowrank.Errors:
        return lowrank.Errors(np.zeros(w.shape[0]), np.zeros(0), np.zeros(w.shape[0]))

    return Encoding(
        support=np.zeros(0, dtype=np.int64),
        targets=np.zeros((0, 0, 3)),
        frame_weights=np.zeros((n_frames, 0)),
        example_weights=empty,
        mixing=empty,
        exact_error=0.0,
        error_of=error_of,
    )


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

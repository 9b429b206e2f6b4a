"""What the encode stage hands the targets stage: :class:`Encoding` (targets, their weights
per frame and per example, the mixing matrix of live evaluation, and the measured error),
shared by the PSD (:mod:`psdbake.bake.encode.psd`) and WPSD
(:mod:`psdbake.bake.encode.wpsd`) encoders."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from psdbake.bake.encode import lowrank

__all__ = ["Encoding", "UnitMap", "empty_encoding", "support_of"]


@dataclass(frozen=True)
class UnitMap:
    """``output.weights: unit`` (:mod:`psdbake.bake.encode.unit`): ``low`` (M,) = a_k, ``span``
    (M,) = s_k of the signed targets; ``constant``: whether the encoding has the
    constant target (last, index M)."""

    low: np.ndarray
    span: np.ndarray
    constant: bool

    def signed(self, u: np.ndarray) -> np.ndarray:
        """The signed weights (P, M) that unit weights ``u`` (P, M [+ 1]) play."""
        m = self.low.size
        u = np.asarray(u, dtype=np.float64)
        held = u[:, m] if self.constant else np.ones(u.shape[0])
        return u[:, :m] * self.span + held[:, None] * self.low

    @property
    def offset(self) -> np.ndarray:
        """The live drivers' offset o (M [+ 1],): the unit weight at signed weight 0."""
        o = -self.low / self.span
        return np.append(o, 1.0) if self.constant else o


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
    the max error no encoding with this many targets can beat (0 for PSD). WPSD only
    (None for PSD), measured over every row system the encoder solved: ``sigma_range``
    (smallest, largest) row kernel width (``sigma_scale`` included, feature units) and
    ``condition_range`` (lowest, highest) row condition number, ``condition_note`` the
    worst row's ill-conditioning warning (None: every row well conditioned). ``offset``
    (M,): live target weights = c(x) E + offset (None: zeros; ``output.weights: unit``
    gives each target its weight at signed weight 0, and the default weights are
    :attr:`defaults`); ``unit`` the unit map (:mod:`psdbake.bake.encode.unit`) or None.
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
    sigma_range: tuple[float, float] | None = None
    condition_range: tuple[float, float] | None = None
    condition_note: str | None = None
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

"""From solved pose-space deformation to plain morph targets and per-frame target weights.

PSD (exact). In cardinal form ``delta_i(x) = sum_k c_k(x) d_ik``: each non-rest example's
corrective ``d_k`` is one morph target and ``c_k(x(t))`` is its weight at frame t. Nothing
is approximated; the only losses are float32 storage and the curve reduction.

WPSD (encoded). Each vertex has its own cardinal weights ``c_ik(x)``, which plain morph
targets cannot express. The exact per-frame correctives ``Delta`` (F frames x 3|S| values,
S = the vertices any example moves; frames = every sample of every baked clip plus every
example pose) are factored with a truncated SVD, ``Delta ~ U_r (U_r^T Delta)``: r basis
targets ``T = U_r^T Delta`` and per-frame weights ``U_r``. ``U_r^T Delta`` is accumulated
through the Gram matrix ``G = Delta Delta^T`` (F x F) over vertex chunks, so memory is
bounded by F^2 plus one chunk, not F x 3V (the exact chunks are kept, as float32, between
passes when they fit in ``CACHE_BYTES``; otherwise every pass recomputes them). r is the
smallest rank whose *max vertex error* over every frame is within the budget (found by
bisection, each step measured exactly, not bounded through the Frobenius norm), capped by
``max_targets``. Columns are rescaled
so each weight curve peaks at magnitude 1, which keeps the weights artist-readable.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from psdbake.errors import BakeFailed
from psdbake.psd import wpsd
from psdbake.psd.pose_space import PoseSpace
from psdbake.psd.solve import PSDSolver

#: bytes of exact WPSD correctives kept in memory between passes, as float32 (rounding 6e-8
#: relative, far below any tolerance); larger ones are recomputed every pass
CACHE_BYTES = 3 << 30
#: bytes of one vertex chunk of exact correctives (float64 while it is computed)
CHUNK_BYTES = 128 << 20
#: bytes of the temporaries of one error-measuring product
BLOCK_BYTES = 32 << 20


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
    ``error_of(weights)`` measures the max vertex error of other weights (the reduced,
    float32 curves) against the exact result.
    """

    support: np.ndarray
    targets: np.ndarray
    frame_weights: np.ndarray
    example_weights: np.ndarray
    mixing: np.ndarray
    exact_error: float
    error_of: Callable[[np.ndarray], np.ndarray]


def support_of(correctives: np.ndarray) -> np.ndarray:
    """Vertices (S,) moved by any example; correctives (N, V, 3)."""
    return np.flatnonzero(np.any(correctives != 0.0, axis=(0, 2)))


def encode_psd(solver: PSDSolver, correctives: np.ndarray, frames: np.ndarray) -> Encoding:
    """One target per non-rest example; weights are the cardinal weights.

    ``correctives`` (N, V, 3) in the solver's example order (rest row zeros); ``frames``
    (F, D) pose features.
    """
    keep = [k for k in range(solver.n_examples) if k != solver.rest_index]
    support = support_of(correctives)
    targets = np.ascontiguousarray(correctives[keep][:, support])
    exact = solver.evaluate(frames)[:, keep]
    # What the drivers give at each example pose: one-hot up to the ridge, clamp and
    # normalization, which the example residuals must include.
    example_weights = solver.evaluate(solver.features)[:, keep]
    flat = targets.reshape(len(keep), -1)

    def error_of(weights: np.ndarray) -> np.ndarray:
        diff = weights - exact[: len(weights)]
        worst = np.zeros(len(weights))
        step = 3 * _vertices_per_block(len(weights))
        for lo in range(0, flat.shape[1], step):  # bounded memory: (F, block) at a time
            worst = np.maximum(worst, _max_vertex_norm(diff @ flat[:, lo : lo + step]))
        return worst

    return Encoding(
        support, targets, exact, example_weights, np.eye(solver.n_examples)[:, keep], 0.0, error_of
    )


def _vertices_per_block(frames: int) -> int:
    return max(1, BLOCK_BYTES // (24 * max(frames, 1)))


def _max_vertex_norm(flat: np.ndarray) -> np.ndarray:
    """Per-frame max over vertices of |delta| for (F, 3S) rows."""
    if flat.shape[1] == 0:
        return np.zeros(flat.shape[0])
    d = flat.reshape(flat.shape[0], -1, 3)
    return np.sqrt(np.einsum("fvi,fvi->fv", d, d).max(axis=1))


class _ExactWPSD:
    """Exact WPSD correctives (F, |chunk|, 3) over vertex chunks, cached when they fit."""

    def __init__(
        self,
        build: Callable[[np.ndarray], wpsd.WPSDSolver],
        frames: np.ndarray,
        correctives: np.ndarray,
        support: np.ndarray,
    ) -> None:
        self.build, self.frames, self.support = build, frames, support
        self.correctives = correctives
        per_vertex = frames.shape[0] * 3 * 8
        size = max(1, CHUNK_BYTES // per_vertex)
        self.chunks = [support[i : i + size] for i in range(0, support.size, size)]
        total = support.size * per_vertex // 2  # float32
        self.cache: list[np.ndarray] | None = [] if total <= CACHE_BYTES else None

    def __iter__(self) -> Iterator[tuple[slice, np.ndarray]]:
        """(columns, block (F, 3 |chunk|)): float64 when just computed, float32 from the
        cache; callers cast as their accuracy needs."""
        start = 0
        for i, verts in enumerate(self.chunks):
            if self.cache is not None and i < len(self.cache):
                block = self.cache[i]
            else:
                solver = self.build(verts)
                block = solver.evaluate_deltas(self.frames, self.correctives[:, verts])
                block = block.reshape(self.frames.shape[0], -1)
                if self.cache is not None:
                    self.cache.append(block.astype(np.float32))
            yield slice(3 * start, 3 * (start + verts.size)), block
            start += verts.size


def encode_wpsd(
    space: PoseSpace,
    names: list[str],
    example_features: np.ndarray,
    correctives: np.ndarray,
    skin_weights: np.ndarray,
    frames: np.ndarray,
    n_clip_frames: int,
    *,
    budget: float,
    max_targets: int,
    solver_options: dict,
) -> Encoding:
    """Low-rank encoding of exact WPSD (see the module docstring).

    ``example_features`` (N, D) without rest (the solver adds it per ``solver_options``);
    ``correctives`` (N', V, 3) in solver order (rest row included when the solver has one);
    ``frames`` (F, D): clip samples first (``n_clip_frames``), then the example poses in
    solver order. ``budget``: the max vertex error allowed for the encoding (model units).
    """
    support = support_of(correctives)
    n_frames = frames.shape[0]
    if support.size == 0:  # no example moves anything: nothing to encode
        empty = np.zeros((correctives.shape[0], 0))
        return Encoding(
            support,
            np.zeros((0, 0, 3)),
            np.zeros((n_frames, 0)),
            empty,
            empty,
            0.0,
            lambda w: np.zeros(w.shape[0]),
        )

    def build(verts: np.ndarray) -> wpsd.WPSDSolver:
        return wpsd.solve(
            wpsd.build(example_features, names, skin_weights[verts], space=space, **solver_options)
        )

    exact = _ExactWPSD(build, frames, correctives, support)
    gram = np.zeros((n_frames, n_frames))
    for _, block in exact:
        b = block.astype(np.float64, copy=False)
        gram += b @ b.T
    eigenvalues, vectors = np.linalg.eigh(gram)
    order = np.argsort(eigenvalues)[::-1]
    eigenvalues, vectors = eigenvalues[order], vectors[:, order]
    # An eigenvector's sign is arbitrary (LAPACK builds differ): fix it so that each
    # column's largest-magnitude entry is positive, which makes the basis reproducible.
    peak = vectors[np.argmax(np.abs(vectors), axis=0), np.arange(vectors.shape[1])]
    vectors = vectors * np.where(peak < 0, -1.0, 1.0)
    numeric_rank = int(np.sum(eigenvalues > eigenvalues[0] * 1e-24)) if n_frames else 0

    measured: dict[int, np.ndarray] = {}

    def errors(rank: int) -> np.ndarray:
        """Per-frame max vertex error of the rank-``rank`` reconstruction (memoized)."""
        if rank not in measured:
            # float32 products: their rounding (~1e-7 of the correctives) is far below any
            # budget, and they halve the time of the passes the search makes
            u = vectors[:, :rank].astype(np.float32)
            worst = np.zeros(n_frames)
            step = 3 * _vertices_per_block(n_frames)
            for _, block in exact:
                for lo in range(0, block.shape[1], step):
                    b = block[:, lo : lo + step].astype(np.float32, copy=False)
                    worst = np.maximum(worst, _max_vertex_norm(b - u @ (u.T @ b)))
            measured[rank] = worst
        return measured[rank]

    # The Frobenius norm of the residual bounds its max vertex error: the smallest rank
    # whose discarded energy sqrt(sum of the other eigenvalues) is within budget needs no
    # measuring, and bounds the search from above.
    tail = np.sqrt(np.maximum(np.cumsum(np.maximum(eigenvalues, 0.0)[::-1])[::-1], 0.0))
    tail = np.append(tail, 0.0)  # tail[r] = energy left with r components
    frobenius_rank = int(np.argmax(tail <= budget))
    lo, hi = 0, min(max(numeric_rank, 1), max_targets, max(frobenius_rank, 1))
    if hi < frobenius_rank and errors(hi).max() > budget:
        raise BakeFailed(
            f"WPSD needs more than {hi} targets to stay within {budget:.3g} model units "
            f"(error with {hi}: {errors(hi).max():.3g}); raise output.max_targets or "
            "output.tolerance, or use method: psd"
        )
    while hi - lo > 1:  # smallest rank within budget; errors(rank) is non-increasing
        mid = (lo + hi) // 2
        if errors(mid).max() <= budget:
            hi = mid
        else:
            lo = mid
    rank = hi
    cap = min(max(numeric_rank, 1), max_targets)
    while errors(rank).max() > budget and rank < cap:  # eigenvalue rounding at the bound
        rank += 1
    u = vectors[:, :rank]
    scale = np.abs(u).max(axis=0)
    scale[scale == 0] = 1.0
    weights = u / scale
    targets = np.zeros((rank, 3 * support.size))
    for cols, block in exact:
        targets[:, cols] = (u.T @ block.astype(np.float64, copy=False)) * scale[:, None]
    exact_error = float(errors(rank).max())

    def error_of(w: np.ndarray) -> np.ndarray:
        worst = np.zeros(w.shape[0])
        step = 3 * _vertices_per_block(w.shape[0])
        for cols, block in exact:
            t = targets[:, cols]
            for lo in range(0, block.shape[1], step):
                b = block[: w.shape[0], lo : lo + step].astype(np.float64, copy=False)
                worst = np.maximum(worst, _max_vertex_norm(b - w @ t[:, lo : lo + step]))
        return worst

    example_weights = weights[n_clip_frames:]
    return Encoding(
        support,
        targets.reshape(rank, support.size, 3),
        weights,
        example_weights,
        example_weights,
        exact_error,
        error_of,
    )

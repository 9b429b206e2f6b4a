"""Low-rank factorizations of a frames x vertices field, judged by their max vertex error.

The field is ``A`` (F frames x 3S values: S vertices, xyz), read as column blocks from an
iterable (it may be too large to hold, or recomputed on every pass). Every factorization
here is written in one frame of reference: the top-K left singular vectors ``U_K`` of A
(from the Gram matrix ``G = A A^T``) and the coefficients ``C = U_K^T A`` (K x 3S, held in
memory). A reconstruction is ``A ~ Wc C`` with ``Wc`` (F x K); r targets are ``R C`` for
an r x K matrix R, and their per-frame weights W give ``Wc = W R``.

Error measures (model units): per (frame, vertex) the Euclidean norm of the residual
vertex; ``frame_max`` (F,) its max over vertices, ``vertex_max`` (S,) its max over frames,
``frame_sumsq`` (F,) the sum over vertices of its square (for RMS).

Spectrum bounds. With eigenvalues ``l_1 >= l_2 >= ...`` of G, every rank-r factorization
``W T`` has ``|A - W T|_F^2 >= tail_r = sum_{i > r} l_i`` (Eckart-Young). Since the max of
the F*S vertex errors is at least their RMS, **max error >= sqrt(tail_r / (F S))**, a
lower bound valid for any encoding with r targets and free per-frame weights; and the
truncated SVD's max error is at most its Frobenius norm sqrt(tail_r) (an upper bound).

Weighted SVD (a minimax heuristic). The truncated SVD minimizes the sum of squares, which
leaves its largest errors on the few vertices and frames that the dominant modes fit
worst. Reweighting frames by p (F,) and vertices by q (S,) and solving
``min |P^1/2 (A - W T) Q^1/2|_F`` (closed form: top-r eigenvectors of
``P^1/2 A Q A^T P^1/2``) moves the basis towards them; IRLS multiplies p and q by each
frame's and vertex's max error over its mean, and the best iterate (by the measured max
error) wins. Within the K-subspace ``A Q A^T ~ U_K (C Q C^T) U_K^T``, so an iteration
costs one K x K x 3S product and one exact error pass, not an F x F Gram pass.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

#: bytes of the temporaries of one error-measuring product
BLOCK_BYTES = 32 << 20
#: IRLS iterations of the weighted SVD (measured on the chain rig: the best iterate is
#: the 3rd to 6th; more rarely helps and each costs one exact pass)
WEIGHTED_ITERATIONS = 5

#: eigenvalues of G = A A^T below this fraction of the largest are rounding (G squares
#: the condition number: float64 resolves singular values down to ~1e-8 of the largest)
GRAM_NOISE = 1e-14

Blocks = Iterable[tuple[slice, np.ndarray]]


@dataclass(frozen=True)
class Spectrum:
    """Eigen-decomposition of ``G = A A^T`` (descending), for ``entries`` = F * S vertices."""

    values: np.ndarray
    vectors: np.ndarray
    entries: int

    @property
    def numeric_rank(self) -> int:
        v = self.values
        return int(np.sum(v > v[0] * 1e-24)) if v.size and v[0] > 0 else 0

    def tail(self, rank: int) -> float:
        """Squared Frobenius norm left by the best rank-``rank`` approximation; eigenvalues
        below ``GRAM_NOISE`` of the largest are the Gram matrix's rounding, counted as 0."""
        v = self.values[rank:]
        floor = GRAM_NOISE * self.values[0] if self.values.size else 0.0
        return float(v[v > floor].sum())

    def lower_bound(self, rank: int) -> float:
        """Max vertex error no rank-``rank`` encoding can beat (the optimal RMS)."""
        return float(np.sqrt(self.tail(rank) / max(self.entries, 1)))

    def upper_bound(self, rank: int) -> float:
        """Max vertex error the rank-``rank`` SVD cannot exceed (its Frobenius norm)."""
        return float(np.sqrt(self.tail(rank)))

    def rank_for(self, error: float, *, upper: bool) -> int:
        """Smallest rank whose upper (or lower) bound is within ``error``."""
        bound = self.upper_bound if upper else self.lower_bound
        for r in range(self.values.size + 1):  # F is small (hundreds): a scan is cheap
            if bound(r) <= error:
                return r
        return self.values.size


def spectrum(blocks: Blocks, n_frames: int, n_vertices: int) -> Spectrum:
    """Gram matrix over the blocks, eigenvectors sign-fixed (largest entry positive) so
    the basis does not depend on the LAPACK build."""
    gram = np.zeros((n_frames, n_frames))
    for _, block in blocks:
        b = block.astype(np.float64, copy=False)
        gram += b @ b.T
    values, vectors = np.linalg.eigh(gram)
    order = np.argsort(values)[::-1]
    values, vectors = values[order], vectors[:, order]
    peak = vectors[np.argmax(np.abs(vectors), axis=0), np.arange(vectors.shape[1])]
    vectors = vectors * np.where(peak < 0, -1.0, 1.0)
    return Spectrum(values, vectors, n_frames * n_vertices)


def coefficients(blocks: Blocks, basis: np.ndarray, width: int) -> np.ndarray:
    """``C = basis^T A`` (K x width) in one pass."""
    out = np.zeros((basis.shape[1], width))
    for cols, block in blocks:
        out[:, cols] = basis.T @ block.astype(np.float64, copy=False)
    return out


@dataclass(frozen=True)
class Errors:
    frame_max: np.ndarray
    vertex_max: np.ndarray
    frame_sumsq: np.ndarray

    @property
    def max(self) -> float:
        return float(self.frame_max.max(initial=0.0))


def vertex_norms(flat: np.ndarray) -> np.ndarray:
    """(F, c) vertex norms of (F, 3c) rows."""
    return np.sqrt(_vertex_squares(flat))


def _vertex_squares(flat: np.ndarray) -> np.ndarray:
    sq = np.square(flat)
    return sq[:, 0::3] + sq[:, 1::3] + sq[:, 2::3]  # strided adds beat einsum here


def measure(
    blocks: Blocks | None,
    coeffs: np.ndarray,
    targets: np.ndarray,
    n_vertices: int,
    *,
    workers: int = 1,
) -> Errors:
    """Errors of ``A[:P] - coeffs @ targets`` (coeffs (P, M), targets (M, 3S)); float32
    products, whose rounding (~1e-7 relative) is far below any tolerance. ``blocks``
    None: A = 0 (the error of a weight difference on exact targets); then ``workers``
    threads take the column steps (each computed alike, the sums added in step order:
    the same bits on any count)."""
    p = coeffs.shape[0]
    if blocks is None:
        blocks = [(slice(0, targets.shape[1]), None)]  # type: ignore[list-item]  # A = 0
    frame_max, frame_sumsq = np.zeros(p), np.zeros(p)
    vertex_max = np.zeros(n_vertices)
    w = coeffs.astype(np.float32)
    t32 = targets.astype(np.float32)
    step = 3 * max(1, BLOCK_BYTES // (24 * max(p, 1)))

    def part(cols: slice, block: np.ndarray | None, lo: int) -> np.ndarray:
        hi = min(cols.stop - cols.start, lo + step)
        r = w @ t32[:, cols.start + lo : cols.start + hi]
        if block is not None:
            np.subtract(block[:p, lo:hi], r, out=r)
        return _vertex_squares(r)

    def add(e2: np.ndarray, v0: int) -> None:
        nonlocal frame_max
        if e2.size:
            frame_max = np.maximum(frame_max, e2.max(axis=1))
            frame_sumsq[...] += e2.sum(axis=1, dtype=np.float64)
            seg = vertex_max[v0 : v0 + e2.shape[1]]
            np.maximum(seg, e2.max(axis=0), out=seg)

    for cols, block in blocks:
        starts = range(0, cols.stop - cols.start, step)
        if block is None and workers > 1 and len(starts) > 1:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=workers) as pool:
                for i in range(0, len(starts), workers):  # a few steps at a time: bounded
                    batch = starts[i : i + workers]
                    done = pool.map(part, [cols] * len(batch), [None] * len(batch), batch)
                    for lo, e2 in zip(batch, done, strict=True):
                        add(e2, (cols.start + lo) // 3)
            continue
        for lo in starts:
            add(part(cols, block, lo), (cols.start + lo) // 3)
    return Errors(np.sqrt(frame_max), np.sqrt(vertex_max), frame_sumsq)


def weighted_svd(
    blocks: Blocks, spec: Spectrum, coeffs: np.ndarray, rank: int
) -> tuple[np.ndarray, np.ndarray, Errors]:
    """IRLS weighted SVD at ``rank`` (module docstring): (W (F, r), R (r, K), errors).

    ``coeffs`` is C = U_K^T A with K = coeffs.shape[0] >= rank.
    """
    k = coeffs.shape[0]
    basis = spec.vectors[:, :k]
    n_vertices = coeffs.shape[1] // 3
    p, q = np.ones(basis.shape[0]), np.ones(n_vertices)
    best: tuple[np.ndarray, np.ndarray, Errors] | None = None
    stale = 0
    for _ in range(WEIGHTED_ITERATIONS):
        h = (coeffs * np.repeat(q, 3)[None]) @ coeffs.T  # C Q C^T (K x K)
        qy, ry = np.linalg.qr(np.sqrt(p)[:, None] * basis)  # P^1/2 U_K = Qy Ry
        values, vectors = np.linalg.eigh(ry @ h @ ry.T)
        u = qy @ vectors[:, np.argsort(values)[::-1][:rank]]  # (F, r), orthonormal
        r_mat = u.T @ (np.sqrt(p)[:, None] * basis)  # targets T = R C
        gram_t = r_mat @ h @ r_mat.T  # T Q T^T
        # per-frame weights: q-weighted least squares of each frame on the targets
        w = np.linalg.lstsq(gram_t, (basis @ h @ r_mat.T).T, rcond=None)[0].T
        err = measure(blocks, w, r_mat @ coeffs, n_vertices)
        if best is None or err.max < best[2].max:
            best, stale = (w, r_mat, err), 0
        elif (stale := stale + 1) >= 2:  # two iterations without progress: done
            break
        q = q * _relative(err.vertex_max)
        p = p * _relative(err.frame_max)
        q, p = q / q.mean(), p / p.mean()
    assert best is not None
    return best


def _relative(values: np.ndarray) -> np.ndarray:
    """values / mean, floored so that no weight collapses to zero."""
    mean = values.mean() if values.size else 0.0
    if mean <= 0:
        return np.ones_like(values)
    return np.maximum(values / mean, 1e-3)

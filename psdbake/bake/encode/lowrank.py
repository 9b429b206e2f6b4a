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

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from psdbake.bake.threads import ThreadBuffers, ordered_map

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
    parts = getattr(blocks, "gram_parts", None)  # the field may compute them itself
    for part in parts() if parts is not None else _gram_parts(blocks):
        gram += part
    values, vectors = np.linalg.eigh(gram)
    order = np.argsort(values)[::-1]
    values, vectors = values[order], vectors[:, order]
    peak = vectors[np.argmax(np.abs(vectors), axis=0), np.arange(vectors.shape[1])]
    vectors = vectors * np.where(peak < 0, -1.0, 1.0)
    return Spectrum(values, vectors, n_frames * n_vertices)


def _gram_parts(blocks: Blocks) -> Iterator[np.ndarray]:
    for _, block in blocks:
        b = block.astype(np.float64, copy=False)
        yield b @ b.T


def coefficients(
    blocks: Blocks, basis: np.ndarray, width: int, norms: np.ndarray | None = None
) -> np.ndarray:
    """``C = basis^T A`` (K x width) in one pass (blocks on several threads, each column
    block computed alone: the same bits on any thread count). ``norms`` (width / 3,), if
    given, receives each vertex's ``sum_f |A_fv|^2`` (float64, for :func:`svd_bounds`)."""
    out = np.zeros((basis.shape[1], width))
    buffers = ThreadBuffers()

    def one(item: tuple[slice, np.ndarray]) -> None:
        cols, block = item
        b = block
        if block.dtype != np.float64:  # the float64 copy in a reused buffer
            b = buffers.get(block.shape, np.float64)
            np.copyto(b, block)
        out[:, cols] = basis.T @ b
        if norms is not None:
            sq = np.einsum("fc,fc->c", b, b)
            norms[cols.start // 3 : cols.stop // 3] = sq[0::3] + sq[1::3] + sq[2::3]

    for _ in ordered_map(one, blocks):
        pass
    return out


#: relative float64 rounding allowed on sum_f |A_fv|^2 - sum_k C_kv^2 (sums of <= ~1e3
#: terms round at ~1e-13 of the larger; 10x that)
_CANCEL = 1e-12
#: slack on the float32 rounding model of :func:`measure` in :func:`svd_bounds`
_MEASURE_SLACK = 4.0


def svd_bounds(
    norms: np.ndarray, coeffs: np.ndarray, rank: int, n_frames: int
) -> tuple[float, float]:
    """(lower, upper) bounds on what :func:`measure` returns as the max error of the
    truncated SVD at ``rank`` over all ``n_frames`` frames (weights ``U_r``, targets
    ``C[:rank]``), without a pass over A.

    For orthonormal ``U_r`` and ``C = U^T A`` the residual of vertex v over the F frames
    has ``sum_f |R_fv|^2 = |A_v|^2 - |C_rv|^2 =: s_v`` (``norms`` holds |A_v|^2), so its
    max over frames lies in [sqrt(s_v / F), sqrt(s_v)]. :func:`measure` rounds to float32:
    per coordinate the product ``u_f . c`` is off by at most about (rank + 2) 2^-24
    |u_f| |c| <= (rank + 2) 2^-24 |A_v| (|u_f| <= 1, |c| <= |A_v|), so a vertex's
    measured error is within dev_v = sqrt(3) (rank + 2) 2^-24 |A_v| (times
    ``_MEASURE_SLACK``) of the exact one. A lower bound above a budget means the
    measurement would exceed it too; an upper bound within it, that it would not.
    """
    low, high, _ = svd_vertex_bounds(norms, coeffs, rank, n_frames)
    rel = 1e-6  # the float32 squares, sums and the final sqrt: ~4e-7 relative
    return float(low.max(initial=0.0)) * (1 - rel), float(high.max(initial=0.0)) * (1 + rel)


def svd_vertex_bounds(
    norms: np.ndarray, coeffs: np.ndarray, rank: int, n_frames: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per vertex (S,): the lower and upper bounds of :func:`svd_bounds` on its measured
    max error over frames, and dev_v, how far float32 rounding may move it."""
    c = coeffs[:rank]
    c2 = np.einsum("kc,kc->c", c, c)
    resid = norms - (c2[0::3] + c2[1::3] + c2[2::3])
    slack = _CANCEL * norms
    dev = _MEASURE_SLACK * np.sqrt(3.0) * (rank + 2) * 2.0**-24 * np.sqrt(norms)
    low = np.sqrt(np.maximum(resid - slack, 0.0) / max(n_frames, 1)) - dev
    high = np.sqrt(np.maximum(resid + slack, 0.0)) + dev
    return low, high, dev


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


def _vertex_squares_inplace(flat: np.ndarray) -> np.ndarray:
    """:func:`_vertex_squares` (the same bits: (x^2 + y^2) + z^2), squaring ``flat``
    in place: one temporary fewer."""
    np.square(flat, out=flat)
    e2 = flat[:, 0::3] + flat[:, 1::3]
    e2 += flat[:, 2::3]
    return e2


#: one sub-block's share of :class:`Errors`: (frame max of squares, frame sum of squares,
#: first vertex, vertex max of squares), or None when it is empty
_Part = tuple[np.ndarray, np.ndarray, int, np.ndarray] | None


def measure(
    blocks: Blocks | None,
    coeffs: np.ndarray,
    targets: np.ndarray,
    n_vertices: int,
    mix: np.ndarray | None = None,
    *,
    workers: int | None = None,
) -> Errors:
    """Errors of ``A[:P] - coeffs @ targets`` (coeffs (P, M), targets (M, 3S)); float32
    products, whose rounding (~1e-7 relative) is far below any tolerance. ``blocks``
    None: A = 0 (the error of a weight difference on exact targets). ``mix`` (M, K): the
    targets are ``mix @ targets`` (targets then (K, 3S)), formed column block by column
    block (each column's product is the same whatever the columns beside it: the bits of
    forming them whole, without the (M, 3S) temporaries).

    Column sub-blocks are measured on ``workers`` threads (default
    :func:`~psdbake.bake.threads.worker_count`); the frame sums are added in sub-block
    order and maxima do not depend on order, so the bits do not depend on the count.
    """
    p = coeffs.shape[0]
    if blocks is None:
        blocks = [(slice(0, targets.shape[1]), None)]  # type: ignore[list-item]  # A = 0
    frame_max, frame_sumsq = np.zeros(p), np.zeros(p)
    vertex_max = np.zeros(n_vertices)
    w = coeffs.astype(np.float32)
    step = 3 * max(1, BLOCK_BYTES // (24 * max(p, 1)))

    def parts() -> Iterator[tuple[int, int, np.ndarray | None]]:
        for cols, block in blocks:
            width = cols.stop - cols.start
            for lo in range(0, width, step):
                hi = min(width, lo + step)
                yield cols.start + lo, cols.start + hi, None if block is None else block[:p, lo:hi]

    def one(item: tuple[int, int, np.ndarray | None]) -> _Part:
        lo, hi, a = item
        t = targets[:, lo:hi] if mix is None else mix @ targets[:, lo:hi]
        r = w @ t.astype(np.float32)
        if a is not None:
            np.subtract(a, r, out=r)
        e2 = _vertex_squares_inplace(r)
        if not e2.size:
            return None
        return e2.max(axis=1), e2.sum(axis=1, dtype=np.float64), lo // 3, e2.max(axis=0)

    for part in ordered_map(one, parts(), workers):
        if part is None:
            continue
        f_max, f_sum, v0, v_max = part
        np.maximum(frame_max, f_max, out=frame_max)
        frame_sumsq += f_sum
        seg = vertex_max[v0 : v0 + v_max.size]
        np.maximum(seg, v_max, out=seg)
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
    scaled = np.empty_like(coeffs)  # C Q, reused: a fresh (K, 3S) page-faults every time
    for _ in range(WEIGHTED_ITERATIONS):
        h = np.multiply(coeffs, np.repeat(q, 3)[None], out=scaled) @ coeffs.T  # C Q C^T
        qy, ry = np.linalg.qr(np.sqrt(p)[:, None] * basis)  # P^1/2 U_K = Qy Ry
        values, vectors = np.linalg.eigh(ry @ h @ ry.T)
        u = qy @ vectors[:, np.argsort(values)[::-1][:rank]]  # (F, r), orthonormal
        r_mat = u.T @ (np.sqrt(p)[:, None] * basis)  # targets T = R C
        gram_t = r_mat @ h @ r_mat.T  # T Q T^T
        # per-frame weights: q-weighted least squares of each frame on the targets
        w = np.linalg.lstsq(gram_t, (basis @ h @ r_mat.T).T, rcond=None)[0].T
        err = measure(blocks, w, coeffs, n_vertices, mix=r_mat)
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

"""The per-vertex inverse of linear blend skinning: posed sculpts -> bind-space deltas.

LBS is affine per vertex (:mod:`psdbake.rig.skinning`): ``A_i [p_i + e_i; 1] = A_i [p_i; 1]
+ L_i e_i``, so the pre-skinning corrective of a sculpt ``s_i`` is ``e_i = L_i^-1 r_i`` with
``r_i = s_i - A_i [p_i; 1]`` (mesh units), regularized where ``L_i`` is near-singular.
:func:`invert_lbs_many` does it for every example in one pass over the vertices, in
structure-of-arrays form (one contiguous row per matrix entry), on several threads; the
per-row arithmetic is :mod:`psdbake.rig.inversion_rows`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

from psdbake.rig.inversion_rows import SCRATCH_ROWS, Rows, invert_rows
from psdbake.rig.skinning import DEFAULT_CHUNK, chunks, influence_matrix

_T = TypeVar("_T")

#: Default bound on cond(L_i) above which ``invert_lbs`` regularizes a vertex. cond(L_i) is the
#: worst-case amplification of the posed-space residual into the bind-space delta: 1e3 flags a
#: 50/50 two-joint blend twisted beyond ~179.9 degrees (cond ~ 1/cos(theta/2)).
DEFAULT_COND_LIMIT = 1e3
#: Rows (examples x vertices) per chunk of :func:`invert_lbs_many`: each temporary is a
#: 128 kB row of float64, so the ~100 of them of a chunk stay in the CPU caches (on the
#: 500k x 32 bench rig, one thread: inversion CPU 4.3-4.5 s at 8192-16384 rows, 5.5 s at
#: 32768, 8.0 s at 131072; the chunk size does not change any bit).
MANY_ROWS = 16384


@dataclass(frozen=True)
class InversionReport:
    """What ``invert_lbs`` had to regularize.

    ``condition`` holds cond(L_i) = sigma_max / sigma_min per vertex (inf when singular, NaN
    where a ``floor`` let ``invert_lbs`` skip the vertex), or None when the caller asked
    only for the summaries (``keep_condition=False``: the bake, where it is E x V float64).
    ``regularized`` lists the vertices with cond above ``cond_limit`` (their deltas are damped,
    so ``lbs(p + e)`` misses the sculpt there by up to ``max_residual``, in mesh units).
    ``zero_residual``: the largest posed residual ``|s_i - lbs(p_i)|`` among vertices left
    with ``e_i = 0`` (what the sculpt asked there and the result does not do), mesh units.
    ``worst_condition`` / ``worst_vertex``: the largest cond (inf included, NaN skipped;
    0.0 / None when none was computed) and its first vertex; ``finite_condition``: the
    largest finite cond (1.0 when none), what the bake reports.
    """

    vertex_count: int
    cond_limit: float
    condition: np.ndarray | None = field(repr=False)
    regularized: np.ndarray
    max_residual: float
    zero_residual: float = 0.0
    worst_condition: float = 0.0
    worst_vertex: int | None = None
    finite_condition: float = 1.0

    @property
    def count(self) -> int:
        """Number of regularized vertices."""
        return int(self.regularized.size)


@dataclass(frozen=True)
class _Summary:
    """One chunk's condition summaries, (E,) per example (vertex indices are global)."""

    worst: np.ndarray  # nanmax (inf counts), -inf where every row is NaN
    worst_at: np.ndarray  # its first vertex, -1 where none
    finite: np.ndarray  # max finite cond, 1.0 where none
    regularized: list[np.ndarray]

    @staticmethod
    def of(cond: np.ndarray, start: int, cond_limit: float) -> _Summary:
        """Of (E, c) condition numbers of vertices start..start+c (nanargmax's rule:
        NaN read as -inf, the first maximum)."""
        filled = np.where(np.isnan(cond), -np.inf, cond)
        at = filled.argmax(axis=1)
        worst = filled[np.arange(len(cond)), at]
        none = np.isnan(cond).all(axis=1)
        finite = np.maximum(np.where(np.isfinite(cond), cond, -np.inf).max(axis=1), 1.0)
        rows, cols = np.nonzero(cond > cond_limit)
        if rows.size:
            split = np.searchsorted(rows, np.arange(1, len(cond)))
            regularized = np.split(cols + start, split)
        else:  # the common chunk: no E-way split (31k views in Python at 500k x 32)
            regularized = [cols] * len(cond)
        return _Summary(
            np.where(none, -np.inf, worst),
            np.where(none, -1, at + start),
            finite,
            regularized,
        )


def _invert_rows(
    m: np.ndarray, sculpt: np.ndarray, positions: np.ndarray, cond_limit: float, floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Invert n blends against n sculpts, structure of arrays: ``m`` (12, n) holds
    ``A[a, b]`` in row ``4 a + b``, ``sculpt`` and ``positions`` (3, n).

    Returns deltas (3, n), cond (n,) (NaN where skipped), and per row the residual the
    damped inverse leaves and the residual left where the delta is zero (else 0): the row
    kernel of :mod:`psdbake.rig.inversion_rows` on fresh scratch (the sums ordered as
    numpy's einsum orders them for the (n, 3, 4) layout, so the deltas keep its bits).
    """
    n = m.shape[1]
    rows = Rows(np.empty(SCRATCH_ROWS * n), n)
    rows.fill_blends(m)
    np.copyto(rows.sculpt, sculpt)
    d, cond, damped, zero, _ = invert_rows(
        rows, np.asarray(positions, dtype=np.float64)[:, None, :], (1, n), cond_limit, floor
    )
    return d.copy(), cond, damped, zero


def invert_lbs(
    sculpt: np.ndarray,
    positions: np.ndarray,
    joints: np.ndarray,
    weights: np.ndarray,
    joint_mats: np.ndarray,
    *,
    cond_limit: float = DEFAULT_COND_LIMIT,
    chunk: int = DEFAULT_CHUNK,
    floor: float = 0.0,
) -> tuple[np.ndarray, InversionReport]:
    """Bind-space deltas ``e_i`` such that ``lbs(p + e) == sculpt``.

    LBS is affine per vertex, ``A_i [p_i + e_i; 1] = A_i [p_i; 1] + L_i e_i``, so the exact
    pre-skinning corrective is ``e_i = L_i^-1 r_i`` with ``r_i = s_i - A_i [p_i; 1]`` (posed
    residual, mesh units). Solved in closed form, batched: ``L^-1 = cof(L)^T / det(L)``.

    Where ``cond(L_i) > cond_limit`` (strong twists collapse the blend: a 50/50 blend of two
    joints twisted 180 degrees apart has rank 1) the exact solve would amplify the residual
    without bound, so those vertices use a damped pseudo-inverse ``L^+ = V diag(f(s)) U^T``
    with ``f(s) = 1/s`` for ``s >= s_floor`` and ``f(s) = s / s_floor^2`` below, where
    ``s_floor = sigma_max / cond_limit``: exact along well-determined directions, continuous
    at the floor, and zero along fully collapsed ones (which no delta can reach anyway).
    A vertex with an all-zero blend (no weight) gets ``e = 0`` and ``cond = inf``.

    ``floor`` (mesh units, default 0): deltas shorter than it are set to exactly 0, and
    vertices whose exact delta is shorter are not examined further (``condition`` NaN: not
    computed); damping only shortens a delta, so their result is zero either way. A sculpt
    usually moves a region, so this skips the conditioning work on most of the mesh.

    One example of :func:`invert_lbs_many`. Returns ``(deltas (V, 3), InversionReport)``.
    """
    mats = np.asarray(joint_mats, dtype=np.float64)
    return invert_lbs_many(
        [sculpt],
        [positions],
        joints,
        weights,
        mats[None],
        cond_limit=cond_limit,
        chunk=chunk,
        floor=floor,
    )[0]


def invert_lbs_many(
    sculpts: Sequence[np.ndarray],
    positions: Sequence[np.ndarray],
    joints: np.ndarray,
    weights: np.ndarray,
    joint_mats: np.ndarray,
    *,
    cond_limit: float = DEFAULT_COND_LIMIT,
    chunk: int | None = None,
    floor: float = 0.0,
    workers: int = 1,
    out: Sequence[np.ndarray] | None = None,
    keep_condition: bool = True,
    moves: np.ndarray | None = None,
) -> list[tuple[np.ndarray, InversionReport]]:
    """:func:`invert_lbs` of E sculpts at E poses in one pass over the vertices.

    ``sculpts[e]`` and ``positions[e]`` (V, 3) (any float dtype: memory-mapped float32
    sculpts are read one chunk at a time), ``joint_mats`` (E, J, 4, 4). Per vertex chunk
    the blend matrices of every example come from one sparse product
    ``W @ [M_1 .. M_E]`` (:func:`influence_matrix`: the same sums as
    :func:`blend_matrices`), and every example's rows are inverted together. ``workers``
    threads take chunks, each computed alike: the result does not depend on their number.
    ``chunk``: vertices per chunk (default: :data:`MANY_ROWS` / E). ``out``: E (V, 3)
    zero-filled float64 arrays to write the deltas into (returned; a chunk whose deltas
    are all +0.0 is not written), else new ones. ``keep_condition`` False: the reports hold
    per-example summaries of the condition numbers (``condition`` None), not E x V float64.
    ``moves``: a (V,) float64 array to receive, per vertex, the largest length of its
    deltas over the examples (``numpy.linalg.norm`` along a row gives the same bits).
    """
    mats = np.asarray(joint_mats, dtype=np.float64)
    n_ex, n = len(sculpts), np.asarray(joints).shape[0]
    _check_many(sculpts, positions, mats, n, cond_limit)
    # plain views: slicing an np.memmap costs ~4 us in its Python __getitem__, 31k times
    sculpts = [np.asarray(x) for x in sculpts]
    influence = influence_matrix(joints, weights, mats.shape[1])
    chunk = max(1, int(chunk or MANY_ROWS // max(n_ex, 1)))
    stacked = np.ascontiguousarray(mats[:, :, :3, :].transpose(1, 0, 2, 3)).reshape(
        mats.shape[1], -1
    )  # (J, E * 12)

    deltas = [np.zeros((n, 3)) for _ in range(n_ex)] if out is None else list(out)
    conditions = [np.empty(n) for _ in range(n_ex)] if keep_condition else None
    first = np.asarray(positions[0]).__array_interface__ if n_ex else None
    one_base = all(np.asarray(x).__array_interface__ == first for x in positions)

    scratch = threading.local()  # one scratch array per worker, reused from block to block

    def block(s: int) -> tuple[np.ndarray, np.ndarray, _Summary]:
        """Invert vertices s..s+chunk of every example into its rows of the outputs;
        returns the chunk's (E,) largest damped and zero-delta residuals and per example
        its condition summary."""
        e = min(s + chunk, n)
        c = e - s
        rows = _scratch_rows(scratch, n_ex * c)
        # (c, E * 12) -> (12, E, c): one row per blend entry, examples one after another
        rows.fill_blends((influence[s:e] @ stacked).reshape(c, n_ex, 12).transpose(2, 1, 0))
        ps = _fill_inputs(rows, sculpts, positions if not one_base else positions[:1], s, e)
        d, cond, damped, zero, length = invert_rows(
            rows, ps, (n_ex, c), cond_limit, floor, lengths=moves is not None
        )
        if moves is not None and length is not None:
            length.reshape(n_ex, c).max(axis=0, out=moves[s:e])
        _write_deltas(d.reshape(3, n_ex, c), deltas, s)
        cond = cond.reshape(n_ex, c)
        if conditions is not None:
            for k in range(n_ex):
                conditions[k][s:e] = cond[k]
        return (
            damped.reshape(n_ex, c).max(axis=1, initial=0.0),
            zero.reshape(n_ex, c).max(axis=1, initial=0.0),
            _Summary.of(cond, s, cond_limit),
        )

    maxima = _map_chunks(block, list(chunks(n, chunk)), workers)
    return _many_results(deltas, conditions, maxima, n, cond_limit)


def _map_chunks(block: Callable[[int], _T], starts: list[int], workers: int) -> list[_T]:
    """``block(s)`` for every chunk start, in order, on ``workers`` threads."""
    if workers > 1 and len(starts) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(block, starts))
    return [block(s) for s in starts]


def _fill_inputs(
    rows: Rows, sculpts: Sequence[np.ndarray], positions: Sequence[np.ndarray], s: int, e: int
) -> np.ndarray:
    """Rows s..e of every sculpt into ``rows.sculpt`` (3, E, c) as float64 (the values of
    a whole conversion); returns the bind positions (3, E, c), or (3, 1, c) when one
    base serves every example (``positions`` of length 1: a mesh without targets)."""
    sc = rows.sculpt.reshape(3, len(sculpts), e - s)
    for k, x in enumerate(sculpts):
        sc[:, k] = x[s:e].T
    if len(positions) == 1:
        return np.asarray(positions[0][s:e], dtype=np.float64).T[:, None, :]
    return np.stack([np.asarray(x[s:e], dtype=np.float64).T for x in positions], axis=1)


def _write_deltas(d: np.ndarray, deltas: list[np.ndarray], s: int) -> None:
    """(3, E, c) deltas into rows s..s+c of each example's (V, 3) output. All-zero bits
    need no write into the zero-filled outputs: their pages stay untouched (calloc'ed), so
    a sculpt moving a region costs RSS for that region only."""
    for w in np.flatnonzero(d.view(np.uint64).any(axis=(0, 2))).tolist():
        deltas[w][s : s + d.shape[2]] = d[:, w].T


def _scratch_rows(local: threading.local, n: int) -> Rows:
    """:class:`Rows` for n blends on this thread's scratch (grown when too small): a
    fresh array per block would be page-faulted in each time."""
    buf = getattr(local, "buf", None)
    if buf is None or buf.size < SCRATCH_ROWS * n:
        buf = local.buf = np.empty(SCRATCH_ROWS * n)
    return Rows(buf, n)


def _check_many(
    sculpts: Sequence[np.ndarray],
    positions: Sequence[np.ndarray],
    mats: np.ndarray,
    n: int,
    cond_limit: float,
) -> None:
    """ValueError (a caller bug) unless E sculpts, positions (n, 3) and (E, J, 4, 4) agree."""
    n_ex = len(sculpts)
    if mats.ndim != 4 or mats.shape[0] != n_ex or len(positions) != n_ex:
        raise ValueError(f"{n_ex} sculpts, {len(positions)} positions, mats {mats.shape}")
    for sc, p in zip(sculpts, positions, strict=True):
        if sc.shape != (n, 3) or p.shape != (n, 3):
            raise ValueError(f"sculpt {sc.shape} and positions {p.shape} differ from ({n}, 3)")
    if not cond_limit > 1:
        raise ValueError(f"cond_limit must be > 1, got {cond_limit}")


def _many_results(
    deltas: list[np.ndarray],
    conditions: list[np.ndarray] | None,
    maxima: list[tuple[np.ndarray, np.ndarray, _Summary]],
    n: int,
    cond_limit: float,
) -> list[tuple[np.ndarray, InversionReport]]:
    """(delta, report) per example from the per-chunk residual maxima and condition
    summaries (chunks in vertex order: the first worst vertex wins a tie, as nanargmax)."""
    damped_max = np.max([m[0] for m in maxima], axis=0, initial=0.0) if maxima else None
    zero_max = np.max([m[1] for m in maxima], axis=0, initial=0.0) if maxima else None
    n_ex = len(deltas)
    worst = np.array([m[2].worst for m in maxima]).reshape(-1, n_ex)  # (chunks, E)
    worst_at = np.array([m[2].worst_at for m in maxima]).reshape(-1, n_ex)
    finite = np.array([m[2].finite for m in maxima]).reshape(-1, n_ex)
    first = worst.argmax(axis=0) if len(worst) else np.zeros(n_ex, dtype=np.int64)
    results = []
    for k, delta in enumerate(deltas):
        at = int(worst_at[first[k], k]) if len(worst) else -1  # argmax keeps the first
        report = InversionReport(
            vertex_count=n,
            cond_limit=float(cond_limit),
            condition=None if conditions is None else conditions[k],
            regularized=np.concatenate([m[2].regularized[k] for m in maxima])
            if maxima
            else np.zeros(0, dtype=np.int64),
            max_residual=0.0 if damped_max is None else float(damped_max[k]),
            zero_residual=0.0 if zero_max is None else float(zero_max[k]),
            worst_condition=0.0 if at < 0 else float(worst[first[k], k]),
            worst_vertex=None if at < 0 else at,
            finite_condition=float(finite[:, k].max(initial=1.0)),
        )
        results.append((delta, report))
    return results

"""The per-vertex inverse of linear blend skinning: posed sculpts -> bind-space deltas.

A frozen copy of ``psdbake.rig.inversion`` before its row kernel was rewritten (issue 11
part E); it imports nothing from psdbake.

LBS is affine per vertex (:mod:`psdbake.rig.skinning`): ``A_i [p_i + e_i; 1] = A_i [p_i; 1]
+ L_i e_i``, so the pre-skinning corrective of a sculpt ``s_i`` is ``e_i = L_i^-1 r_i`` with
``r_i = s_i - A_i [p_i; 1]`` (mesh units), regularized where ``L_i`` is near-singular.
:func:`invert_lbs_many` does it for every example in one pass over the vertices, in
structure-of-arrays form (one contiguous row per matrix entry), on several threads.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

# Frozen copies of what this reference took from psdbake.rig.skinning (issue 28): a
# reference that imports the package it checks moves with it and stops being an oracle.
DEFAULT_CHUNK = 65536


def _chunks(n: int, chunk: int) -> range:
    return range(0, n, max(int(chunk), 1))


def influence_matrix(joints: np.ndarray, weights: np.ndarray, joint_count: int):
    """The skin weights as a (V, J) sparse matrix: row i holds ``w_ik`` at column ``j_ik``
    (every influence stored, zero weights at joint 0, in influence order)."""
    import scipy.sparse

    joints = np.asarray(joints)
    weights = np.asarray(weights, dtype=np.float64)
    if joints.shape != weights.shape or joints.ndim != 2:
        raise ValueError(f"joints {joints.shape} and weights {weights.shape} must both be (V, K)")
    used = weights != 0
    if used.any() and (joints[used].min() < 0 or joints[used].max() >= joint_count):
        raise ValueError("joint index out of range")
    v, k = weights.shape
    safe = np.where(weights != 0, joints, 0).astype(np.int32)
    return scipy.sparse.csr_matrix(
        (weights.reshape(-1), safe.reshape(-1), np.arange(0, v * k + 1, k, dtype=np.int64)),
        shape=(v, joint_count),
    )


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
        split = np.searchsorted(rows, np.arange(1, len(cond)))
        return _Summary(
            np.where(none, -np.inf, worst),
            np.where(none, -1, at + start),
            finite,
            np.split(cols + start, split),
        )


def _invert_rows(
    m: np.ndarray, sculpt: np.ndarray, positions: np.ndarray, cond_limit: float, floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Invert n blends against n sculpts, structure of arrays: ``m`` (12, n) holds
    ``A[a, b]`` in row ``4 a + b``, ``sculpt`` and ``positions`` (3, n).

    Returns deltas (3, n), cond (n,) (NaN where skipped), and per row the residual the
    damped inverse leaves and the residual left where the delta is zero (else 0).
    The sums are ordered as numpy's einsum orders them for the (n, 3, 4) layout this
    replaced, so the deltas are bit for bit the ones it gave.
    """
    n = m.shape[1]
    col = [[m[4 * k + j] for k in range(3)] for j in range(3)]  # col[j][k] = L[k, j]
    resid = [
        sculpt[a]
        - (
            ((m[4 * a] * positions[0] + m[4 * a + 2] * positions[2]) + m[4 * a + 1] * positions[1])
            + m[4 * a + 3]
        )
        for a in range(3)
    ]
    cof = [_cross3(col[1], col[2]), _cross3(col[2], col[0]), _cross3(col[0], col[1])]
    det = (col[0][0] * cof[0][0] + col[0][1] * cof[0][1]) + col[0][2] * cof[0][2]
    with np.errstate(divide="ignore", invalid="ignore"):
        exact = np.stack(
            [
                ((cof[a][0] * resid[0] + cof[a][1] * resid[1]) + cof[a][2] * resid[2]) / det
                for a in range(3)
            ]
        )
    damped = np.zeros(n)
    if floor > 0:
        # The damped inverse never lengthens a delta (f(s) <= 1/s), so a vertex whose
        # exact delta is below the floor ends at zero either way: skip it.
        sq = exact * exact
        active = ~((sq[0] + sq[2]) + sq[1] < floor * floor)  # NaN (singular) stays active
    else:
        active = np.ones(n, dtype=bool)
    # Gathering rows costs as much as computing them: compact only a sparse active set.
    condition = np.full(n, np.nan)
    if active.sum() >= n // 2:
        cond = _condition_soa(m, cof, det, cond_limit)
        condition[active] = cond[active]
    else:
        rows = np.flatnonzero(active)
        condition[rows] = _condition_soa(
            m[:, rows], [[c[rows] for c in cc] for cc in cof], det[rows], cond_limit
        )
    ok = condition <= cond_limit
    deltas = np.where(ok, exact, 0.0)  # e = L^-1 r = cof(L)^T r / det(L)
    bad = np.flatnonzero(active & ~ok)
    if bad.size:
        lin = m[:, bad].reshape(3, 4, -1).transpose(2, 0, 1)[:, :, :3]
        r = np.stack([x[bad] for x in resid], axis=1)
        d = _damped_solve(lin, r, cond_limit)
        deltas[:, bad] = d.T
        damped[bad] = np.linalg.norm(r - np.einsum("vab,vb->va", lin, d), axis=1)
    zero = np.zeros(n)
    if floor > 0:
        sq = deltas * deltas
        below = np.sqrt((sq[0] + sq[1]) + sq[2]) < floor
        below |= np.isnan(condition)
        deltas[:, below] = 0.0
        r2 = [x[below] * x[below] for x in resid]
        zero[below] = np.sqrt((r2[0] + r2[1]) + r2[2])
    return deltas, condition, damped, zero


def _cross3(a: list[np.ndarray], b: list[np.ndarray]) -> list[np.ndarray]:
    """``a x b`` for 3-vectors given as three arrays (numpy's own cross, term order)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _condition_soa(
    m: np.ndarray, cof: list[list[np.ndarray]], det: np.ndarray, cond_limit: float
) -> np.ndarray:
    """2-norm condition numbers (n,) of the 3x3 parts of (12, n) blends, given their
        cofactors and determinants (structure of arrays).
    2-norm condition numbers (n,) of 3x3 ``lin``, given its cofactors and determinants.

        A batched SVD is the slow part of inverting a skin, so it is kept for the few vertices
        that need it. The Frobenius condition ``||L||_F ||cof L||_F / |det L|`` bounds cond_2
        from above (cond_2 <= cond_F <= 3 cond_2); where it is within ``cond_limit`` the exact
        cond_2 = sqrt(l_max / l_min) comes from the closed-form eigenvalues of the symmetric
        L^T L (Smith 1961), with l_min = det(L)^2 / (l_max l_mid) to avoid cancellation; it is
        accurate there because l_max / l_min <= cond_limit^2. The others get the SVD.
    """
    lin = [[m[4 * a + b] for b in range(3)] for a in range(3)]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        fro = sum(x * x for row in lin for x in row)
        fro_cof = sum(x * x for row in cof for x in row)
        bound = np.sqrt(fro) * np.sqrt(fro_cof) / np.abs(det)
    cond = np.full(det.shape, np.inf)
    easy = np.flatnonzero(np.isfinite(bound) & (bound <= cond_limit))
    if easy.size:
        cond[easy] = _closed_form_condition([[x[easy] for x in row] for row in lin], det[easy])
    hard = np.flatnonzero(~(np.isfinite(bound) & (bound <= cond_limit)))
    if hard.size:
        sv = np.linalg.svd(
            m[:, hard].reshape(3, 4, -1).transpose(2, 0, 1)[:, :, :3], compute_uv=False
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            cond[hard] = np.where(sv[:, 2] > 0, sv[:, 0] / sv[:, 2], np.inf)
    return cond


def _closed_form_condition(lin: list[list[np.ndarray]], det: np.ndarray) -> np.ndarray:
    """cond_2 = sqrt(l_max / l_min) from the closed-form eigenvalues of L^T L (Smith 1961),
    l_min = det(L)^2 / (l_max l_mid) to avoid cancellation (``lin[a][b]`` = L[a, b])."""
    a = [[sum(lin[k][i] * lin[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    q = (a[0][0] + a[1][1] + a[2][2]) / 3.0
    off = a[0][1] ** 2 + a[0][2] ** 2 + a[1][2] ** 2
    d = [a[i][i] - q for i in range(3)]
    p = np.sqrt((d[0] ** 2 + d[1] ** 2 + d[2] ** 2 + 2.0 * off) / 6.0)
    inv = 1.0 / np.where(p > 0, p, 1.0)
    b = [[(d[i] if i == j else a[i][j]) * inv for j in range(3)] for i in range(3)]
    det_b = (
        b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1])
        - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
        + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0])
    )
    phi = np.arccos(np.clip(det_b / 2.0, -1.0, 1.0)) / 3.0
    l_max = np.where(p > 0, q + 2.0 * p * np.cos(phi), q)
    l_mid = np.where(p > 0, q + 2.0 * p * np.cos(phi + 4.0 * np.pi / 3.0), q)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(l_max / (det**2 / (l_max * l_mid)))


def _damped_solve(lin: np.ndarray, resid: np.ndarray, cond_limit: float) -> np.ndarray:
    """``L^+ r`` with the damped pseudo-inverse of :func:`invert_lbs`."""
    u, sig, vt = np.linalg.svd(lin)
    s_floor = sig[:, :1] / cond_limit
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(sig >= s_floor, 1.0 / sig, sig / s_floor**2)
    f = np.where((sig > 0) & np.isfinite(f), f, 0.0)
    coeff = np.einsum("vba,vb->va", u, resid) * f  # U^T r scaled by f(s)
    return np.einsum("vab,va->vb", vt, coeff)  # V coeff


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
    """
    mats = np.asarray(joint_mats, dtype=np.float64)
    n_ex, n = len(sculpts), np.asarray(joints).shape[0]
    _check_many(sculpts, positions, mats, n, cond_limit)
    influence = influence_matrix(joints, weights, mats.shape[1])
    chunk = max(1, int(chunk or MANY_ROWS // max(n_ex, 1)))
    stacked = np.ascontiguousarray(mats[:, :, :3, :].transpose(1, 0, 2, 3)).reshape(
        mats.shape[1], -1
    )  # (J, E * 12)

    deltas = [np.zeros((n, 3)) for _ in range(n_ex)] if out is None else list(out)
    conditions = [np.empty(n) for _ in range(n_ex)] if keep_condition else None
    first = np.asarray(positions[0]).__array_interface__ if n_ex else None
    one_base = all(np.asarray(x).__array_interface__ == first for x in positions)

    def block(s: int) -> tuple[np.ndarray, np.ndarray, _Summary]:
        """Invert vertices s..s+chunk of every example into its rows of the outputs;
        returns the chunk's (E,) largest damped and zero-delta residuals and per example
        its condition summary."""
        e = min(s + chunk, n)
        c = e - s
        # (c, E * 12) -> (12, E * c): one row per blend entry, examples one after another
        blend = (influence[s:e] @ stacked).reshape(c, n_ex, 12).transpose(2, 1, 0)
        blend = np.ascontiguousarray(blend).reshape(12, n_ex * c)
        sc = np.concatenate([np.asarray(x[s:e], dtype=np.float64).T for x in sculpts], axis=1)
        if one_base:  # the same bind positions for every example (a mesh without targets)
            ps = np.tile(np.asarray(positions[0][s:e], dtype=np.float64).T, n_ex)
        else:
            ps = np.concatenate([np.asarray(x[s:e], dtype=np.float64).T for x in positions], axis=1)
        d, cond, damped, zero = _invert_rows(blend, sc, ps, cond_limit, floor)
        d = d.reshape(3, n_ex, c)
        cond = cond.reshape(n_ex, c)
        # all-zero bits need no write into the zero-filled outputs: their pages stay
        # untouched (calloc'ed), so a sculpt moving a region costs RSS for that region only
        for w in np.flatnonzero(d.view(np.uint64).any(axis=(0, 2))).tolist():
            deltas[w][s:e] = d[:, w].T
        if conditions is not None:
            for k in range(n_ex):
                conditions[k][s:e] = cond[k]
        return (
            damped.reshape(n_ex, c).max(axis=1, initial=0.0),
            zero.reshape(n_ex, c).max(axis=1, initial=0.0),
            _Summary.of(cond, s, cond_limit),
        )

    starts = list(_chunks(n, chunk))
    if workers > 1 and len(starts) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            maxima = list(pool.map(block, starts))
    else:
        maxima = [block(s) for s in starts]
    return _many_results(deltas, conditions, maxima, n, cond_limit)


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

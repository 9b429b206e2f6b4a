"""Weighted PSD (Kurihara & Miyata 2004): one kernel system per unique skin-weight row.

Math. Vertex i has non-negative weights w_ic on the C controls (the caller maps joint skin
weights to controls, and chooses the weight of scalar / translation controls). With the
per-control squared distances d_c(x, x_k)^2 of :meth:`PoseSpace.control_sq_distances`:

    r_ik(x)   = sqrt( sum_c w_ic d_c(x, x_k)^2 )             (feature units)
    Phi_i,ab  = phi(r_i(x_a, x_b) / sigma_i) + lambda [a == b]
    c_i(x)    = Phi_i^-1 phi_i(x)          (degree -1)        or the [[Phi, 1], [1^T, 0]]
                                                              system for degree 0
    c_i(x)   <- c_i(x) / sum_k c_ik(x)     (``normalize``: "always" per K&M; "above_one"
                                              only where the sum exceeds 1; "bounded":
                                              by a C1 max(1, sum_k |c_ik|), see solve)
    c_i(x)   <- f_i(x) c_i(x)              (``falloff``: coverage in row i's own metric,
                                              :mod:`psdbake.psd.falloff`)
    delta_i(x) = sum_k c_ik(x) d_ik

Bound. With "bounded", sum_k |c_ik(x)| <= 1.048 at every pose, so |delta_i(x)| <= 1.048
max_k |d_ik| whatever the conditioning of row i's system: the weight explosions of an
ill-conditioned Gaussian row (a vertex that barely sees a control) cannot move it further
than its largest example corrective.

Equal rows on every control (w_ic = w for all c) give r = sqrt(w) * (the PSD distance),
so WPSD then equals normalized PSD with sigma_PSD = sigma_WPSD / sqrt(w).

Kernel scale. An explicit ``sigma`` is used for every vertex. The default (``sigma=None``)
is a per-row automatic scale: sigma_i = mean pairwise weighted distance r_i(x_a, x_b) over
the examples vertex i can tell apart. Why: a vertex bound to one joint sees only that
joint's spread of the examples, which is much smaller than the full pose-space spread; a
global sigma makes its Gaussian system nearly singular (condition numbers ~1e16 were seen
on a 1-control row with 7 examples). With equal rows the per-row scale is sqrt(w) times
PSD's automatic sigma, so the reduction to normalized PSD above holds for the defaults too.

Sharing. Vertices whose rows agree after rounding to ``row_tolerance`` (default 1e-9,
absolute, on the weights) share one system: U unique rows, usually U << V for painted
skins. The rows are found by hashing the rounded rows (verified exactly, falling back to
``np.unique(axis=0)`` on a hash collision) because ``np.unique(axis=0)`` sorts whole rows
and takes seconds for 1M vertices.

Examples a vertex cannot tell apart. For a vertex bound only to the elbow, two examples that
differ only at the shoulder are at distance 0 in its metric and Phi_i is singular. Such
examples (distance on the vertex's *supported* controls <= duplicate_tolerance * sigma) are
merged for that vertex: one system row per group, and the group's weight goes to the rest
example when the group contains it (the rest pose stays untouched), else it is split
equally (their correctives are averaged there: the least-squares answer for conflicting
sculpts). Exact interpolation then holds for every example up to this merging;
:attr:`WPSDSolver.merged_rows` counts the rows affected. A vertex with no weight on any
control is therefore not driven at all (all weight on rest).

Memory (8-byte floats; N examples, P poses, C controls, U unique rows):
- build: ~3 * V * C * 8 bytes for the unique-row search (rounded int64 rows, hash
  temporaries): measured ~400 MB peak for V = 1M, C = 16 (bench/README.md);
- solve: the stored per-row matrices U * N * N * 8 bytes when that fits ``cache_bytes``
  (else they are recomputed chunk by chunk at evaluation), plus ~6 * chunk_rows * N * N * 8
  bytes of work space with chunk_rows = chunk_bytes / (6 N^2 8).
- evaluate_deltas: the output P * V * 3 * 8 (pass ``out`` to reuse it) plus at most about
  ``chunk_bytes`` of work space (weights of a chunk of rows, gathered correctives) plus the
  (V,) ordering arrays: peak ~ out + cache + 2 * chunk_bytes + 16 V.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from psdbake.errors import InputError
from psdbake.psd.falloff import coverage, exclude_rest, parse_falloff
from psdbake.psd.kernels import (
    DEFAULT_KERNEL,
    auto_sigma,
    kernel_info,
    resolve_degree,
    validate_sigma,
)
from psdbake.psd.pose_space import PoseSpace
from psdbake.psd.solve import (
    DEFAULT_REST_NAME,
    DUPLICATE_TOLERANCE,
    MAX_CONDITION,
    NORMALIZE_MODES,
    WARN_CONDITION,
    Examples,
    check_condition,
    check_duplicates,
    postprocess,
    prepare_examples,
)
from psdbake.psd.wpsd_rows import (
    ROW_TOLERANCE,
    Structure,
    merge_structure,
    row_auto_sigma,
    row_radii,
    structure_runs,
    unique_rows,
)

__all__ = ["ROW_TOLERANCE", "WPSDSolver", "WPSDSystem", "build", "solve", "unique_rows"]

#: Kurihara & Miyata normalize always; "above_one" keeps their partition of unity wherever
#: the weights overshoot but lets them fade to zero away from the examples, which answers
#: Lewis's objection (normalized weights saturate on the nearest, however far, example) and
#: keeps compactly supported kernels continuous: with "always", a pose at the edge of the
#: last support still gets that example's full corrective, and one step further none.
DEFAULT_NORMALIZE = "above_one"
CHUNK_BYTES = 64 * 2**20
CACHE_BYTES = 512 * 2**20
#: rows with at least this many vertices are applied with one BLAS product each; smaller
#: ones are gathered into batched products.
_LARGE_GROUP = 16


@contextmanager
def _single_blas_thread() -> Iterator[None]:
    """Limit BLAS to one thread while thousands of small products run.

    Measured on the 2-vCPU bench machine: 4300 products of (100 x 33) x (33 x 600) took 45 s
    with OpenBLAS's 2 threads and 6 s with 1 (thread hand-off dominates small products,
    worse when other processes share the CPUs).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


@dataclass(frozen=True)
class WPSDSystem:
    """Validated WPSD inputs, unique rows and merge structures. Create with :func:`build`."""

    examples: Examples
    kernel: str
    sigma: float  # full-space scale: the duplicate test, and every row when given explicitly
    degree: int
    ridge: float
    normalize: str  # none | always | above_one
    clamp: bool
    example_sq_distances: np.ndarray  # (N, N, C)
    rows: np.ndarray  # (U, C) unique rows, sorted by structure
    row_index: np.ndarray  # (V,) vertex -> unique row
    row_structure: np.ndarray  # (U,) -> index into structures
    structures: tuple[Structure, ...]
    row_sigma: np.ndarray  # (U,) kernel scale per unique row
    row_radii: np.ndarray | None = None  # (U, N) falloff radii h_ik (None: no falloff)
    row_widths: np.ndarray | None = None  # (U, N) falloff widths w_ik


def build(
    features: ArrayLike,
    names: Sequence[str],
    skin_weights: ArrayLike,
    *,
    space: PoseSpace | None = None,
    kernel: str = DEFAULT_KERNEL,
    sigma: float | None = None,
    degree: int | None = None,
    ridge: float = 0.0,
    include_rest: bool = True,
    rest_features: ArrayLike | None = None,
    rest_name: str = DEFAULT_REST_NAME,
    normalize: bool | str = DEFAULT_NORMALIZE,
    clamp: bool = False,
    falloff: str | float | None = "none",
    row_tolerance: float = ROW_TOLERANCE,
    duplicate_tolerance: float = DUPLICATE_TOLERANCE,
) -> WPSDSystem:
    """Validate, find the unique weight rows and how examples merge for each.

    ``features`` (N, D) example features in ``space`` (Euclidean columns = controls when
    ``space`` is None); ``skin_weights`` (V, C) non-negative per-control weights.
    ``sigma`` None: a per-row automatic scale (see the module docstring). ``falloff``:
    auto | none | a width, applied in each row's weighted metric
    (:mod:`psdbake.psd.falloff`). Kernels are
    limited to polynomial degree <= 0 (a constant), because higher tails would need a
    per-vertex weighted feature embedding. Raises :class:`SolveError` for duplicate poses.
    """
    kernel_info(kernel)  # validates the name
    deg = resolve_degree(kernel, degree)
    if deg > 0:
        raise InputError(
            f"WPSD supports polynomial degree -1 or 0; kernel {kernel!r} with degree {deg} "
            "needs a linear tail: use gaussian, inverse_multiquadric, wendland, linear or "
            "multiquadric"
        )

    mode = {True: "always", False: "none"}.get(normalize, normalize)  # type: ignore[call-overload]
    if mode not in NORMALIZE_MODES:
        raise InputError(
            f"normalize must be one of {', '.join(NORMALIZE_MODES)}, got {normalize!r}"
        )
    lam = float(ridge)
    if not np.isfinite(lam) or lam < 0.0:
        raise InputError(f"ridge lambda must be >= 0, got {ridge!r}")
    tol = float(row_tolerance)
    if not np.isfinite(tol) or tol <= 0.0:
        raise InputError(f"row_tolerance must be > 0, got {row_tolerance!r}")
    ex = prepare_examples(
        features,
        names,
        space,
        include_rest=include_rest,
        rest_features=rest_features,
        rest_name=rest_name,
    )
    w = np.asarray(skin_weights, dtype=np.float64)
    c = ex.space.n_controls
    if w.ndim != 2 or w.shape[1] != c:
        raise InputError(
            f"skin weights must be (V, {c}) for controls {', '.join(ex.space.control_names)}, "
            f"got {w.shape}"
        )
    if not np.all(np.isfinite(w)):
        raise InputError("skin weights must be finite")
    if w.size and w.min() < -tol:
        v = int(np.argmin(w.min(axis=1)))
        raise InputError(f"skin weights must be >= 0 (vertex {v} has {w[v].min():.3g})")
    w = np.clip(w, 0.0, None)

    d2 = ex.space.control_sq_distances(ex.features, ex.features)
    dist = np.sqrt(d2.sum(axis=-1))
    s = auto_sigma(dist) if sigma is None else validate_sigma(sigma)
    check_duplicates(dist, ex.names, duplicate_tolerance * s)

    rows, row_index = unique_rows(w, tol)
    support = rows > 0.0
    supports, support_index = unique_rows(support.astype(np.float64), 0.5)
    tol2 = (duplicate_tolerance * s) ** 2
    structures: list[Structure] = []
    keys: dict[bytes, int] = {}
    support_structure = np.empty(supports.shape[0], dtype=np.int64)
    for i, sup in enumerate(supports > 0.5):  # loop over support patterns, not vertices
        st = merge_structure(d2[:, :, sup].sum(axis=-1), tol2, ex.rest_index)
        key = st.labels.tobytes()
        if key not in keys:
            keys[key] = len(structures)
            structures.append(st)
        support_structure[i] = keys[key]
    row_structure = support_structure[support_index]
    # sort rows by structure so that chunks of consecutive rows share few structures
    order = np.argsort(row_structure, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    rows, row_structure = rows[order], row_structure[order]
    if sigma is None:
        row_sigma = row_auto_sigma(d2, rows, row_structure, structures)
    else:
        row_sigma = np.full(rows.shape[0], s)
    rule = parse_falloff(falloff)
    radii = widths = None
    if rule.active:
        h = row_radii(d2, rows, duplicate_tolerance * s)
        radii, widths = exclude_rest(h, rule.widths(h), ex.rest_index)
    return WPSDSystem(
        examples=ex,
        kernel=kernel,
        sigma=s,
        degree=deg,
        ridge=lam,
        normalize=mode,
        clamp=bool(clamp),
        example_sq_distances=d2,
        rows=rows,
        row_index=rank[row_index],
        row_structure=row_structure,
        structures=tuple(structures),
        row_sigma=row_sigma,
        row_radii=radii,
        row_widths=widths,
    )


def _row_matrices(
    system: WPSDSystem, start: int, stop: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cardinal matrices of unique rows start..stop: A (u, N, N), b (u, N), cond (u,).

    Row form: c_row(x) = phi_row(x) @ A_u + b_u, before normalization.
    """
    kfun = kernel_info(system.kernel).function
    n = system.examples.features.shape[0]
    u = stop - start
    a_full = np.zeros((u, n, n))
    b_full = np.zeros((u, n))
    cond = np.empty(u)
    struct_ids = system.row_structure[start:stop]
    for lo, hi in structure_runs(struct_ids):  # rows are sorted by structure
        st = system.structures[int(struct_ids[lo])]
        reps = st.reps
        k = reps.size
        d2 = system.example_sq_distances[np.ix_(reps, reps)]  # (K, K, C)
        w = system.rows[start + lo : start + hi]  # (h, C)
        r2 = np.einsum("abc,uc->uab", d2, w)
        sig = system.row_sigma[start + lo : start + hi, None, None]
        phi = kfun(np.sqrt(r2) / sig)
        if system.ridge:
            phi += system.ridge * np.eye(k)
        if system.degree == 0:
            m = np.ones((hi - lo, k + 1, k + 1))
            m[:, :k, :k] = phi
            m[:, k, k] = 0.0
        else:
            m = phi
        try:
            inv = np.linalg.inv(m)
        except np.linalg.LinAlgError:
            inv = np.full_like(m, np.inf)
        # 1-norm condition number estimate from the inverse we need anyway
        cond[lo:hi] = np.abs(m).sum(axis=1).max(axis=1) * np.abs(inv).sum(axis=1).max(axis=1)
        a_red = inv[:, :k, :k]  # symmetric: rows = kernel entries, columns = groups
        # expand groups to examples: example j gets share_j of its group's weight
        a_full[lo:hi][:, reps, :] = a_red[:, :, st.labels] * st.share
        if system.degree == 0:
            b_full[lo:hi] = inv[:, k, :k][:, st.labels] * st.share
    return a_full, b_full, cond


def solve(
    system: WPSDSystem,
    *,
    chunk_bytes: int = CHUNK_BYTES,
    cache_bytes: int = CACHE_BYTES,
    warn_condition: float = WARN_CONDITION,
    max_condition: float = MAX_CONDITION,
) -> WPSDSolver:
    """Factor every unique row's system (batched, chunked); check their conditioning.

    The per-row matrices are kept when U * N^2 * 8 <= ``cache_bytes``; otherwise they are
    recomputed chunk by chunk at every evaluation (same results, bounded memory).
    Raises :class:`SolveError` naming a vertex, its weights and its closest examples when a
    row's condition number exceeds ``max_condition``.
    """
    n = system.examples.features.shape[0]
    u_total = system.rows.shape[0]
    chunk_rows = max(1, int(chunk_bytes // (6 * n * n * 8)))
    keep = u_total * n * n * 8 <= cache_bytes
    a_cache = np.empty((u_total, n, n)) if keep else None
    b_cache = np.empty((u_total, n)) if keep else None
    worst, worst_row = 0.0, -1
    for start in range(0, u_total, chunk_rows):
        stop = min(u_total, start + chunk_rows)
        a, b, cond = _row_matrices(system, start, stop)
        bad = ~np.isfinite(cond)
        i = int(np.argmax(np.where(bad, np.inf, cond)))
        if bad[i] or cond[i] > worst:
            worst, worst_row = (np.inf if bad[i] else float(cond[i])), start + i
        if keep:
            a_cache[start:stop] = a  # type: ignore[index]
            b_cache[start:stop] = b  # type: ignore[index]
    solver = WPSDSolver(system, a_cache, b_cache, worst, chunk_bytes)
    if worst_row >= 0:
        check_condition(worst, _describe_row(system, worst_row), warn_condition, max_condition)
    return solver


def _describe_row(system: WPSDSystem, row: int) -> str:
    vertex = int(np.flatnonzero(system.row_index == row)[0])
    w = system.rows[row]
    names = system.examples.space.control_names
    weights = ", ".join(f"{names[c]}={w[c]:.3g}" for c in np.flatnonzero(w))
    r2 = np.einsum("abc,c->ab", system.example_sq_distances, w)
    np.fill_diagonal(r2, np.inf)
    a, b = np.unravel_index(np.argmin(r2), r2.shape)
    ex = system.examples.names
    return (
        f"the WPSD system of vertex {vertex} (weights {weights or 'none'}; closest examples "
        f"{ex[a]!r} and {ex[b]!r} at weighted distance {np.sqrt(r2[a, b]):.3g})"
    )


class WPSDSolver:
    """Per-unique-row cardinal weights and chunked evaluation of WPSD correctives.

    ``rows`` (U, C), ``row_index`` (V,) vertex -> row, ``names`` / ``rest_index`` of the
    examples, ``sigma`` (full-space), ``row_sigma`` (U,), ``kernel``, ``max_condition``
    (worst 1-norm condition number over the rows).
    """

    def __init__(
        self,
        system: WPSDSystem,
        a_cache: np.ndarray | None,
        b_cache: np.ndarray | None,
        max_condition: float,
        chunk_bytes: int,
    ) -> None:
        self.system = system
        self._a = a_cache
        self._b = b_cache
        self.max_condition = max_condition
        self.chunk_bytes = int(chunk_bytes)
        order = np.argsort(system.row_index, kind="stable")
        counts = np.bincount(system.row_index, minlength=system.rows.shape[0])
        self._vertex_order = order
        self._row_offsets = np.concatenate([[0], np.cumsum(counts)])

    # -- properties ---------------------------------------------------------------------

    @property
    def space(self) -> PoseSpace:
        return self.system.examples.space

    @property
    def features(self) -> np.ndarray:
        return self.system.examples.features

    @property
    def names(self) -> tuple[str, ...]:
        return self.system.examples.names

    @property
    def rest_index(self) -> int | None:
        return self.system.examples.rest_index

    @property
    def rows(self) -> np.ndarray:
        return self.system.rows

    @property
    def row_index(self) -> np.ndarray:
        return self.system.row_index

    @property
    def sigma(self) -> float:
        return self.system.sigma

    @property
    def row_sigma(self) -> np.ndarray:
        return self.system.row_sigma

    @property
    def kernel(self) -> str:
        return self.system.kernel

    @property
    def n_examples(self) -> int:
        return self.features.shape[0]

    @property
    def n_vertices(self) -> int:
        return self.system.row_index.shape[0]

    @property
    def cached(self) -> bool:
        return self._a is not None

    @property
    def merged_rows(self) -> int:
        """Unique rows for which some examples were merged (indistinguishable)."""
        merged = np.array([s.merged for s in self.system.structures], dtype=bool)
        return int(merged[self.system.row_structure].sum()) if merged.size else 0

    # -- evaluation ---------------------------------------------------------------------

    def _matrices(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        if self._a is not None and self._b is not None:
            return self._a[start:stop], self._b[start:stop]
        a, b, _ = _row_matrices(self.system, start, stop)
        return a, b

    def _chunk_rows(self, n_poses: int) -> int:
        n = self.n_examples
        # ~8 (u, P, N) temporaries live at once in _weights_chunk (r2, phi, products, ...)
        per_row = 8 * n * (8 * n_poses + (0 if self.cached else 6 * n))
        return max(1, int(self.chunk_bytes // per_row))

    def _weights_chunk(self, dq: np.ndarray, start: int, stop: int) -> np.ndarray:
        """Weights (u, P, N) for rows start..stop from query distances dq (P, N, C)."""
        p, n, c = dq.shape
        w = self.system.rows[start:stop]
        r2 = (dq.reshape(p * n, c) @ w.T).T.reshape(stop - start, p, n)
        sig = self.system.row_sigma[start:stop, None, None]
        phi = kernel_info(self.kernel).function(np.sqrt(np.maximum(r2, 0.0)) / sig)
        a, b = self._matrices(start, stop)
        cw = np.matmul(phi, a)
        cw += b[:, None, :]
        cw = postprocess(cw, self.system.clamp, self.system.normalize)
        h, wid = self.system.row_radii, self.system.row_widths
        if h is not None and wid is not None:
            r = np.sqrt(np.maximum(r2, 0.0))
            cw *= coverage(r, h[start:stop, None, :], wid[start:stop, None, :])[..., None]
        return cw

    def evaluate_weights(self, x: ArrayLike, rows: ArrayLike | None = None) -> np.ndarray:
        """Cardinal weights (P, U', N) at query features x (P, D) for unique ``rows``.

        ``rows`` indexes :attr:`rows` (default: all U); a vertex v uses row
        ``row_index[v]``. Memory: the output P * U' * N * 8 bytes plus one chunk.
        """
        xq = self.space.check_features(x, "query features")
        dq = self.space.control_sq_distances(xq, self.features)
        u_total = self.system.rows.shape[0]
        sel = np.arange(u_total) if rows is None else np.asarray(rows, dtype=np.int64)
        if sel.size and (sel.min() < 0 or sel.max() >= u_total):
            raise InputError(f"rows must index the {u_total} unique weight rows")
        out = np.empty((xq.shape[0], sel.size, self.n_examples))
        step = self._chunk_rows(xq.shape[0])
        order = np.argsort(sel, kind="stable")
        sorted_sel = sel[order]
        # compute contiguous row ranges covering the requested rows, chunk by chunk
        i = 0
        while i < sorted_sel.size:
            start = int(sorted_sel[i])
            stop = min(u_total, start + step)
            j = int(np.searchsorted(sorted_sel, stop, side="left"))
            cw = self._weights_chunk(dq, start, stop)
            out[:, order[i:j], :] = cw[sorted_sel[i:j] - start].transpose(1, 0, 2)
            i = j
        return out

    def evaluate_vertex_weights(self, x: ArrayLike, vertices: ArrayLike) -> np.ndarray:
        """Cardinal weights (P, len(vertices), N) for a few vertices."""
        v = np.asarray(vertices, dtype=np.int64)
        return self.evaluate_weights(x, self.system.row_index[v])

    def evaluate_deltas(
        self,
        x: ArrayLike,
        correctives: ArrayLike,
        *,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """WPSD correctives delta_i(x) = sum_k c_ik(x) d_ik: (P, V, 3).

        ``correctives`` (N, V, 3), one row per example (rest included, usually zeros).
        Chunked over unique rows and vertices: peak memory ~ output + cache + 2 chunk_bytes
        (see the module docstring), independent of P * V * N.
        """
        d = np.asarray(correctives, dtype=np.float64)
        n, v_total = self.n_examples, self.n_vertices
        if d.ndim != 3 or d.shape != (n, v_total, 3):
            raise InputError(
                f"correctives must be (N={n}, V={v_total}, 3) (one row per example, rest "
                f"included), got {d.shape}"
            )
        xq = self.space.check_features(x, "query features")
        p = xq.shape[0]
        shape = (p, v_total, 3)
        if out is None:
            out = np.empty(shape)
        elif out.shape != shape:
            raise InputError(f"out must have shape {shape}, got {out.shape}")
        dq = self.space.control_sq_distances(xq, self.features)
        step = self._chunk_rows(p)
        big_piece = max(1, int(self.chunk_bytes // (8 * 3 * (n + p))))
        gather = np.empty(n * big_piece * 3)  # reused: fresh buffers page-fault every call
        result = np.empty(p * big_piece * 3)
        with _single_blas_thread():
            self._apply_rows(dq, d, out, step, big_piece, gather, result)
        return out

    def _apply_rows(
        self,
        dq: np.ndarray,
        d: np.ndarray,
        out: np.ndarray,
        step: int,
        big_piece: int,
        gather: np.ndarray,
        result: np.ndarray,
    ) -> None:
        n, p = self.n_examples, dq.shape[0]
        offsets, order = self._row_offsets, self._vertex_order
        counts = np.diff(offsets)
        u_total = self.system.rows.shape[0]
        piece = max(1, int(self.chunk_bytes // (8 * (3 * n + p * n + 3 * p))))
        for start in range(0, u_total, step):
            stop = min(u_total, start + step)
            cw = self._weights_chunk(dq, start, stop)  # (u, P, N)
            large = np.flatnonzero(counts[start:stop] >= _LARGE_GROUP)
            for r in large:  # one BLAS product per shared row (pieces bound the gather)
                verts = order[offsets[start + r] : offsets[start + r + 1]]
                for lo in range(0, verts.size, big_piece):
                    vv = verts[lo : lo + big_piece]
                    g = gather[: n * vv.size * 3].reshape(n, vv.size, 3)
                    np.take(d, vv, axis=1, out=g)
                    res = result[: p * vv.size * 3].reshape(p, vv.size * 3)
                    np.matmul(cw[r], g.reshape(n, -1), out=res)
                    out[:, vv, :] = res.reshape(p, vv.size, 3)
            # the remaining vertices of this chunk (rows shared by few vertices): gathered
            # into batched (P, N) x (N, 3) products
            verts = order[offsets[start] : offsets[stop]]
            verts = verts[counts[self.system.row_index[verts]] < _LARGE_GROUP]
            for lo in range(0, verts.size, piece):
                vv = verts[lo : lo + piece]
                wv = cw[self.system.row_index[vv] - start]  # (nv, P, N)
                res = np.matmul(wv, d[:, vv, :].transpose(1, 0, 2))  # (nv, P, 3)
                out[:, vv, :] = res.transpose(1, 0, 2)

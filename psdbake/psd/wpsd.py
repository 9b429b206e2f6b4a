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
is a per-row automatic scale: sigma_i = ``sigma_scale`` (AUTO_SIGMA_SCALE = 1.5 unless the
caller passes one; the bake's ``sigma: auto`` chooses it by leave-one-out,
:mod:`psdbake.psd.wpsd_loo`) x the mean pairwise weighted distance r_i(x_a, x_b) over the
examples vertex i can tell apart. Why per row: a vertex
bound to one joint sees only that joint's spread of the examples, which is much smaller
than the full pose-space spread; a global sigma makes its Gaussian system nearly singular
(condition numbers ~1e16 were seen on a 1-control row with 7 examples). With equal rows
the per-row scale is sqrt(w) times PSD's automatic sigma (times ``sigma_scale``), so the
reduction to normalized PSD above holds for the defaults too.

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

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from psdbake.errors import InputError
from psdbake.psd.falloff import exclude_rest, parse_falloff
from psdbake.psd.kernels import (
    DEFAULT_KERNELS,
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
    check_condition,
    check_duplicates,
    prepare_examples,
)
from psdbake.psd.wpsd_rows import (
    ROW_TOLERANCE,
    Structure,
    merge_structure,
    row_auto_sigma,
    row_radii,
    unique_rows,
)
from psdbake.psd.wpsd_solver import WPSDSolver, WPSDSystem, row_matrices

__all__ = ["ROW_TOLERANCE", "WPSDSolver", "WPSDSystem", "build", "solve", "unique_rows"]

#: Kurihara & Miyata normalize always; "above_one" keeps their partition of unity wherever
#: the weights overshoot but lets them fade to zero away from the examples, which answers
#: Lewis's objection (normalized weights saturate on the nearest, however far, example) and
#: keeps compactly supported kernels continuous: with "always", a pose at the edge of the
#: last support still gets that example's full corrective, and one step further none.
DEFAULT_NORMALIZE = "above_one"
#: ``sigma=None`` without a ``sigma_scale``: each row's scale is this times its mean
#: pairwise weighted example distance (the library default and the scale of an empty score;
#: the bake chooses the multiple from the data: psd.wpsd_loo, docs/defaults.md)
AUTO_SIGMA_SCALE = 1.5
CHUNK_BYTES = 64 * 2**20
CACHE_BYTES = 512 * 2**20


def build(
    features: ArrayLike,
    names: Sequence[str],
    skin_weights: ArrayLike,
    *,
    space: PoseSpace | None = None,
    kernel: str = DEFAULT_KERNELS["wpsd"],
    sigma: float | None = None,
    sigma_scale: float = AUTO_SIGMA_SCALE,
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
    ``sigma`` None: per row, ``sigma_scale`` x its mean pairwise weighted example distance
    (the bake's multiple: :mod:`psdbake.psd.wpsd_loo`). ``falloff``: auto | none | a
    width, in each row's weighted metric (:mod:`psdbake.psd.falloff`). Kernels are
    limited to polynomial degree <= 0 (a constant), because higher tails would need a
    per-vertex weighted feature embedding. Raises :class:`SolveError` for duplicate poses.
    """
    deg, mode, lam, tol = _check_options(kernel, degree, normalize, ridge, row_tolerance)
    _check_scale(sigma_scale)
    ex = prepare_examples(
        features,
        names,
        space,
        include_rest=include_rest,
        rest_features=rest_features,
        rest_name=rest_name,
    )
    w = _checked_weights(skin_weights, ex.space, tol)

    d2 = ex.space.control_sq_distances(ex.features, ex.features)
    dist = np.sqrt(d2.sum(axis=-1))
    s = auto_sigma(dist) if sigma is None else validate_sigma(sigma)
    check_duplicates(dist, ex.names, duplicate_tolerance * s)

    rows, row_index = unique_rows(w, tol)
    row_structure, structures = _row_structures(d2, rows, duplicate_tolerance * s, ex.rest_index)
    # sort rows by structure so that chunks of consecutive rows share few structures
    order = np.argsort(row_structure, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    rows, row_structure = rows[order], row_structure[order]
    if sigma is None:
        row_sigma = float(sigma_scale) * row_auto_sigma(d2, rows, row_structure, structures)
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
        structures=structures,
        row_sigma=row_sigma,
        row_radii=radii,
        row_widths=widths,
    )


def _check_options(
    kernel: str, degree: int | None, normalize: bool | str, ridge: float, row_tolerance: float
) -> tuple[int, str, float, float]:
    """(degree, normalize mode, ridge, row tolerance) validated, or :class:`InputError`."""
    kernel_info(kernel)  # validates the name
    deg = resolve_degree(kernel, degree)
    if deg > 0:
        raise InputError(
            f"WPSD supports polynomial degree -1 or 0; kernel {kernel!r} with degree {deg} "
            "needs a linear tail: use gaussian, inverse_multiquadric, wendland, linear or "
            "multiquadric"
        )
    mode = normalize if isinstance(normalize, str) else ("always" if normalize else "none")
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
    return deg, mode, lam, tol


def _check_scale(sigma_scale: float) -> None:
    if not (np.isfinite(sigma_scale) and sigma_scale > 0.0):
        raise InputError(f"sigma_scale must be > 0, got {sigma_scale!r}")


def _checked_weights(skin_weights: ArrayLike, space: PoseSpace, tol: float) -> np.ndarray:
    """(V, C) finite, non-negative per-control weights (tiny negatives clipped to 0)."""
    w = np.asarray(skin_weights, dtype=np.float64)
    c = space.n_controls
    if w.ndim != 2 or w.shape[1] != c:
        raise InputError(
            f"skin weights must be (V, {c}) for controls {', '.join(space.control_names)}, "
            f"got {w.shape}"
        )
    if not np.all(np.isfinite(w)):
        raise InputError("skin weights must be finite")
    if w.size and w.min() < -tol:
        v = int(np.argmin(w.min(axis=1)))
        raise InputError(f"skin weights must be >= 0 (vertex {v} has {w[v].min():.3g})")
    return np.clip(w, 0.0, None)


def _row_structures(
    d2: np.ndarray, rows: np.ndarray, tolerance: float, rest_index: int | None
) -> tuple[np.ndarray, tuple[Structure, ...]]:
    """Per unique row, the index of its merge structure, and the distinct structures.

    Examples closer than ``tolerance`` on a row's supported controls merge; rows with the
    same support pattern share a structure (the loop is over patterns, not vertices).
    """
    supports, support_index = unique_rows((rows > 0.0).astype(np.float64), 0.5)
    structures: list[Structure] = []
    keys: dict[bytes, int] = {}
    support_structure = np.empty(supports.shape[0], dtype=np.int64)
    for i, sup in enumerate(supports > 0.5):
        st = merge_structure(d2[:, :, sup].sum(axis=-1), tolerance**2, rest_index)
        key = st.labels.tobytes()
        if key not in keys:
            keys[key] = len(structures)
            structures.append(st)
        support_structure[i] = keys[key]
    return support_structure[support_index], tuple(structures)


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
        a, b, cond = row_matrices(system, start, stop)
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

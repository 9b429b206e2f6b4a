"""Weighted PSD's ``build`` (options validated, unique rows, merge structures, per-row
scales and falloff) and ``solve`` (every row's system factored, its conditioning checked).
The math is in the package docstring, :mod:`psdbake.psd.wpsd`."""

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
    DUPLICATE_TOLERANCE,
    check_condition,
    check_duplicates,
    check_options,
    prepare_examples,
)
from psdbake.psd.wpsd.rows import (
    ROW_TOLERANCE,
    Structure,
    merge_structure,
    row_auto_sigma,
    row_radii,
    unique_rows,
)
from psdbake.psd.wpsd.solver import WPSDSolver, WPSDSystem, row_matrices

#: Kurihara & Miyata normalize always; "above_one" keeps their partition of unity wherever
#: the weights overshoot but lets them fade to zero away from the examples, which answers
#: Lewis's objection (normalized weights saturate on the nearest, however far, example) and
#: keeps compactly supported kernels continuous: with "always", a pose at the edge of the
#: last support still gets that example's full corrective, and one step further none.
DEFAULT_NORMALIZE = "above_one"
#: ``sigma=None`` without a ``sigma_scale``: each row's scale is this times its mean
#: pairwise weighted example distance (the library default and the scale of an empty score;
#: the bake chooses the multiple from the data: psd.wpsd.loo, docs/defaults.md)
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
    normalize: str = DEFAULT_NORMALIZE,
    clamp: bool = False,
    falloff: str | float | None = "none",
) -> WPSDSystem:
    """Validate, find the unique weight rows and how examples merge for each.

    ``features`` (N, D) example features in ``space`` (Euclidean columns = controls when
    ``space`` is None); ``skin_weights`` (V, C) non-negative per-control weights.
    ``sigma`` None: per row, ``sigma_scale`` x its mean pairwise weighted example distance
    (the bake's multiple: :mod:`psdbake.psd.wpsd.loo`). ``falloff``: auto | none | a
    width, in each row's weighted metric (:mod:`psdbake.psd.falloff`). Kernels are
    limited to polynomial degree <= 0 (a constant), because higher tails would need a
    per-vertex weighted feature embedding. Raises :class:`SolveError` for duplicate poses.
    """
    deg = _check_degree(kernel, degree)
    lam, mode = check_options(ridge, normalize)
    _check_scale(sigma_scale)
    tol = ROW_TOLERANCE
    ex = prepare_examples(features, names, space, include_rest=include_rest)
    w = _checked_weights(skin_weights, ex.space, tol)

    d2 = ex.space.control_sq_distances(ex.features, ex.features)
    dist = np.sqrt(d2.sum(axis=-1))
    s = auto_sigma(dist) if sigma is None else validate_sigma(sigma)
    check_duplicates(dist, ex.names, DUPLICATE_TOLERANCE * s)

    rows, row_index = unique_rows(w, tol)
    row_structure, structures = _row_structures(d2, rows, DUPLICATE_TOLERANCE * s, ex.rest_index)
    # sort rows by structure so that chunks of consecutive rows share few structures
    order = np.argsort(row_structure, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    rows, row_structure = rows[order], row_structure[order]
    if sigma is None:
        row_sigma = float(sigma_scale) * row_auto_sigma(d2, rows, row_structure, structures)
    else:
        row_sigma = np.full(rows.shape[0], s)
    rule = parse_falloff(falloff, "wpsd", kernel)
    radii = widths = None
    if rule.active:
        h = row_radii(d2, rows, DUPLICATE_TOLERANCE * s)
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
        rest_share=rule.rest_share,
    )


def _check_degree(kernel: str, degree: int | None) -> int:
    """The polynomial degree (-1 or 0: WPSD has no per-vertex feature embedding for a
    linear tail), or :class:`InputError`; the kernel name validated."""
    kernel_info(kernel)  # validates the name
    deg = resolve_degree(kernel, degree)
    if deg > 0:
        raise InputError(
            f"WPSD supports polynomial degree -1 or 0; kernel {kernel!r} with degree {deg} "
            "needs a linear tail: use gaussian, inverse_multiquadric, wendland, linear or "
            "multiquadric"
        )
    return deg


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
    warn: bool = True,
) -> WPSDSolver:
    """Factor every unique row's system (batched, chunked); check their conditioning.

    The per-row matrices are kept when U * N^2 * 8 <= ``cache_bytes``; otherwise they are
    recomputed chunk by chunk at every evaluation (same results, bounded memory).
    Raises :class:`SolveError` naming a vertex, its weights and its closest examples when a
    row's condition number exceeds :data:`~psdbake.psd.solve.MAX_CONDITION`; above
    :data:`~psdbake.psd.solve.WARN_CONDITION` the solver's ``condition_note`` names that
    vertex and the fix (and, with ``warn``, an ``IllConditionedWarning`` is issued too).
    """
    n = system.examples.features.shape[0]
    u_total = system.rows.shape[0]
    chunk_rows = max(1, int(chunk_bytes // (6 * n * n * 8)))
    keep = u_total * n * n * 8 <= cache_bytes
    a_cache = np.empty((u_total, n, n)) if keep else None
    b_cache = np.empty((u_total, n)) if keep else None
    worst, worst_row, best = 0.0, -1, np.inf
    for start in range(0, u_total, chunk_rows):
        stop = min(u_total, start + chunk_rows)
        a, b, cond = row_matrices(system, start, stop)
        bad = ~np.isfinite(cond)
        best = min(best, float(np.min(np.where(bad, np.inf, cond))))
        i = int(np.argmax(np.where(bad, np.inf, cond)))
        if bad[i] or cond[i] > worst:
            worst, worst_row = (np.inf if bad[i] else float(cond[i])), start + i
        if keep:
            a_cache[start:stop] = a  # type: ignore[index]
            b_cache[start:stop] = b  # type: ignore[index]
    measured = (min(best, worst), worst)  # (lowest, highest) row condition numbers
    solver = WPSDSolver(system, a_cache, b_cache, measured, chunk_bytes)
    if worst_row >= 0:
        solver.condition_note = check_condition(worst, _describe_row(system, worst_row), emit=warn)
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

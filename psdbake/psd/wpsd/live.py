"""Exact WPSD at any pose, factored for a vertex shader: a small per-row table per frame.

Every step of :mod:`psdbake.psd.wpsd` before the last acts on one unique skin-weight row
u, not on a vertex: the weighted distances r_uk(x) = sqrt(sum_c w_uc d_c(x, x_k)^2), the
kernel phi(r_uk / sigma_u), the cardinal weights phi_u A_u + b_u, clamp and normalize (a
function of the row's weights only, every mode: none, always, above_one, bounded) and the
falloff coverage f_u(x) (radii h_uk and widths w_uk of the row's own metric). So

    delta_i(x) = sum_k c_{u(i),k}(x) d_ik          c: (U, N), computed once per frame
                                                   from the (C, N) per-control distances

exactly, with u(i) vertex i's row and d_ik its bind-space corrective of example k. The one
per-vertex step is the posed-space bound (``solver.bound``, :mod:`psdbake.psd.bound`): a
length factor 1 / M(|L_i(x) delta_i(x)| / b_i) from vertex i's own LBS blend L_i(x) (the
vertex stage has it: the skinning matrix) and one number per vertex, b_i. Memory per
vertex: a position and a normal corrective vector per sculpted example plus the row index
and b_i (docs/drivers-format.md has the layout and its bytes).

Between the examples the limit is b_i (1 + (F - 1) n_u(x)) (issue 26,
:func:`psdbake.psd.bound.between_limit`, Gaussian rows): the between share n_u is, like the
coverage, a function of the row's distances and own radii only (a product fade with inner
radius s h_uk and width (1 - s) h_uk), so it is one more number per row and frame
(:func:`row_limit_scale`), and the vertex stage multiplies its b_i by its row's.
Deep between them the limit also follows the examples' posed lengths b_ik (issue 26's
forearm, :func:`psdbake.psd.bound.between_limit`): l_i(x) = sum_k c_{u(i),k}(x) b_ik is
the same row sum as the correctives' with one scalar per example and vertex, and

    b_i(x) = B_i(x) + n_u(x) min(max(G l_i(x), R b_i) - B_i(x), 0),   B_i(x) = b_i (1 + (F - 1) n_u)

(G, R) = ``tables.lengths`` (LENGTH_FACTOR, LENGTH_FLOOR), :func:`vertex_limits`.

:func:`live_tables` reads what a runtime needs from a solved system; :func:`row_weights`
is the per-frame table (numpy here, runtime/js/index.js in the browser);
:func:`apply_rows` the per-vertex sum; :func:`bounded` the bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psdbake.psd.bound import (
    BETWEEN_FACTOR,
    BETWEEN_KERNELS,
    BETWEEN_SHARE,
    LENGTH_FACTOR,
    LENGTH_FLOOR,
    between_share,
    bound_scale,
)
from psdbake.psd.falloff import DEFAULT_REST_SHARE, coverage
from psdbake.psd.kernels import kernel_info
from psdbake.psd.solve import postprocess
from psdbake.psd.wpsd.solver import WPSDSolver, row_matrices


@dataclass(frozen=True)
class LiveTables:
    """Per unique row u (U rows, N examples rest included, C controls): ``rows`` (U, C)
    control weights, ``sigma`` (U,) kernel scale (feature units), ``a`` (U, N, N) and
    ``b`` (U, N) the cardinal form c_u = phi_u A_u + b_u, ``radii`` / ``widths`` (U, N) the
    falloff (None: no falloff; radius +inf covers every pose, -inf none: the rest example);
    per vertex ``row_index`` (V,); the options ``kernel``, ``normalize``, ``clamp``; the
    falloff's ``rest_share`` (a, b, p), per kernel (:data:`psdbake.psd.falloff.KERNEL_FALLOFF`);
    ``between`` (F, s) the bound's looser limit between the examples (BETWEEN_FACTOR,
    BETWEEN_SHARE; None: the plain b_i at every pose, as without a falloff or for a kernel
    outside :data:`~psdbake.psd.bound.BETWEEN_KERNELS`); ``lengths`` (G, R) the limit's
    rule deep between the examples, LENGTH_FACTOR and LENGTH_FLOOR (None: not followed,
    a block baked before it; only with ``between``)."""

    rows: np.ndarray
    sigma: np.ndarray
    a: np.ndarray
    b: np.ndarray
    radii: np.ndarray | None
    widths: np.ndarray | None
    row_index: np.ndarray
    kernel: str
    normalize: str
    clamp: bool
    rest_share: tuple[float, float, float] = DEFAULT_REST_SHARE
    between: tuple[float, float] | None = None
    lengths: tuple[float, float] | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        """(U, N, C)."""
        return self.a.shape[0], self.a.shape[1], self.rows.shape[1]


def live_tables(solver: WPSDSolver) -> LiveTables:
    """The tables of a solved WPSD system (the same matrices its own evaluation uses)."""
    s = solver.system
    u = s.rows.shape[0]
    if solver.cached:
        a, b = solver._matrices(0, u)
    else:
        a, b, _ = row_matrices(s, 0, u)
    between = (
        (BETWEEN_FACTOR, BETWEEN_SHARE)
        if s.row_radii is not None and s.kernel in BETWEEN_KERNELS
        else None
    )
    return LiveTables(
        rows=s.rows,
        sigma=s.row_sigma,
        a=np.asarray(a),
        b=np.asarray(b),
        radii=s.row_radii,
        widths=s.row_widths,
        row_index=s.row_index,
        kernel=s.kernel,
        normalize=s.normalize,
        clamp=s.clamp,
        rest_share=s.rest_share,
        between=between,
        lengths=None if between is None else (LENGTH_FACTOR, LENGTH_FLOOR),
    )


def row_weights(tables: LiveTables, sq_distances: np.ndarray) -> np.ndarray:
    """The per-frame table c (P, U, N) from per-control squared distances (P, N, C).

    ``sq_distances`` is :meth:`PoseSpace.control_sq_distances` of the poses to the
    examples (feature units squared). Math: the package docstring of
    :mod:`psdbake.psd.wpsd`, per row: r = sqrt(d2 . w_u), c = phi(r / sigma_u) A_u + b_u,
    clamp / normalize, times the coverage f_u(r).
    """
    dq = np.asarray(sq_distances, dtype=np.float64)
    r2 = np.einsum("pnc,uc->pun", dq, tables.rows)
    r = np.sqrt(np.maximum(r2, 0.0))
    phi = kernel_info(tables.kernel).function(r / tables.sigma[None, :, None])
    c = np.einsum("pun,unk->puk", phi, tables.a) + tables.b[None]
    c = postprocess(c, tables.clamp, tables.normalize)
    if tables.radii is not None and tables.widths is not None:
        # coverage reduces the last axis: rows to the front, poses next (its (..., P, N))
        f = coverage(
            r.transpose(1, 0, 2),
            tables.radii[:, None, :],
            tables.widths[:, None, :],
            tables.rest_share,
        )
        c = c * f.T[..., None]
    return c


def row_between_share(tables: LiveTables, sq_distances: np.ndarray) -> np.ndarray | None:
    """(P, U) each row's between share n_u(x) at the poses: :func:`psdbake.psd.bound.
    between_share` of the row's distances r_uk (as in :func:`row_weights`) and radii, s
    from ``tables.between``; None when the tables have no between bound (the plain b_i)."""
    if tables.between is None or tables.radii is None:
        return None
    dq = np.asarray(sq_distances, dtype=np.float64)
    r = np.sqrt(np.maximum(np.einsum("pnc,uc->upn", dq, tables.rows), 0.0))
    return between_share(r, tables.radii[:, None, :], tables.between[1]).T  # (P, U)


def row_limit_scale(tables: LiveTables, sq_distances: np.ndarray) -> np.ndarray | None:
    """(P, U) each row's bound limit multiple 1 + (F - 1) n_u(x) at the poses (F =
    ``tables.between[0]``, n_u :func:`row_between_share`); None without a between bound."""
    n = row_between_share(tables, sq_distances)
    return None if n is None or tables.between is None else 1.0 + (tables.between[0] - 1.0) * n


def vertex_limits(
    tables: LiveTables,
    sq_distances: np.ndarray,
    limit: np.ndarray,
    lengths: np.ndarray | None = None,
) -> np.ndarray:
    """Per pose and vertex the bound's limit b_i(x) (P, V) = b_i times its row's
    :func:`row_limit_scale`, or ``limit`` (V,) itself without a between bound.

    ``lengths`` (N, V) the examples' posed lengths b_ik (model units, rest included: 0),
    with ``tables.lengths`` (G, R): deep between the examples the limit also follows their
    interpolant l_i = sum_k c_{u(i),k} b_ik (the module docstring), as the bake's
    :func:`psdbake.psd.bound.between_limit`. Without either: the looser limit alone."""
    n = row_between_share(tables, sq_distances)
    b = np.asarray(limit, dtype=np.float64)
    if n is None or tables.between is None:
        return b
    n_v = n[:, tables.row_index]
    out = b[None, :] * (1.0 + (tables.between[0] - 1.0) * n_v)
    if lengths is None or tables.lengths is None:
        return out
    factor, floor = tables.lengths
    follow = apply_rows(row_weights(tables, sq_distances), tables.row_index, lengths)
    rule = np.maximum(factor * follow, floor * b[None, :])
    return out + n_v * np.minimum(rule - out, 0.0)


def apply_rows(c: np.ndarray, row_index: np.ndarray, correctives: np.ndarray) -> np.ndarray:
    """delta (P, V, 3) = sum_k c[p, u(i), k] d[k, i]: ``c`` (P, U, N), ``row_index`` (V,),
    ``correctives`` (N, V, 3) (bind space, model units), or (N, V) scalars (the posed
    lengths b_ik: returns (P, V))."""
    per_vertex = c[:, row_index, :]  # (P, V, N)
    d = np.asarray(correctives, dtype=np.float64)
    if d.ndim == 2:
        return np.einsum("pvk,kv->pv", per_vertex, d)
    return np.einsum("pvk,kvx->pvx", per_vertex, d)


def bounded(deltas: np.ndarray, linear: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """The posed-space bound per vertex: delta_i / M(|L_i delta_i| / b_i).

    ``deltas`` (P, V, 3), ``linear`` (P, V, 3, 3) each vertex's blended LBS linear part
    L_i(x) = sum_j w_ij J_j(x)[:3, :3], ``limit`` (V,) b_i = max_k |L_i(x_k) d_ik| (model
    units; 0: no corrective, untouched), or per pose (P, V) (:func:`vertex_limits`).
    Returns a new array.
    """
    moved = np.linalg.norm(np.einsum("pvab,pvb->pva", linear, deltas), axis=-1)
    return deltas * bound_scale(moved, np.broadcast_to(limit, moved.shape))[..., None]

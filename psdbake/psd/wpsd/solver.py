"""Weighted PSD: the assembled system (:class:`WPSDSystem`) and the solver that evaluates
it chunk by chunk (:class:`WPSDSolver`); :func:`row_matrices` the per-row kernel systems.
The math is in :mod:`psdbake.psd.wpsd`; ``build`` and ``solve`` in
:mod:`psdbake.psd.wpsd.build`.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from psdbake.errors import InputError
from psdbake.psd.bound import BETWEEN_KERNELS, between_share
from psdbake.psd.falloff import DEFAULT_REST_SHARE, coverage
from psdbake.psd.kernels import kernel_info
from psdbake.psd.pose_space import PoseSpace
from psdbake.psd.solve import Examples, postprocess
from psdbake.psd.wpsd.rows import Structure, structure_runs

#: rows with at least this many vertices are applied with one BLAS product each; smaller
#: ones are gathered into batched products.
_LARGE_GROUP = 16


@dataclass(frozen=True)
class WPSDSystem:
    """Validated WPSD inputs, unique rows and merge structures. Create with :func:`build`."""

    examples: Examples
    kernel: str
    sigma: float  # full-space scale: the duplicate test, and every row when given explicitly
    degree: int
    ridge: float
    normalize: str  # none | always | above_one | bounded
    clamp: bool
    example_sq_distances: np.ndarray  # (N, N, C)
    rows: np.ndarray  # (U, C) unique rows, sorted by structure
    row_index: np.ndarray  # (V,) vertex -> unique row
    row_structure: np.ndarray  # (U,) -> index into structures
    structures: tuple[Structure, ...]
    row_sigma: np.ndarray  # (U,) kernel scale per unique row
    row_radii: np.ndarray | None = None  # (U, N) falloff radii h_ik (None: no falloff)
    row_widths: np.ndarray | None = None  # (U, N) falloff widths w_ik
    rest_share: tuple[float, float, float] = DEFAULT_REST_SHARE  # psd.falloff rest share


def row_matrices(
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


class WPSDSolver:
    """Per-unique-row cardinal weights and chunked evaluation of WPSD correctives.

    ``rows`` (U, C), ``row_index`` (V,) vertex -> row, ``names`` / ``rest_index`` of the
    examples, ``sigma`` (full-space), ``row_sigma`` (U,), ``kernel``; measured:
    ``condition_range`` (lowest, highest) 1-norm condition number over the rows, and
    ``worst_condition`` its highest (what the conditioning check compares with
    :data:`~psdbake.psd.solve.MAX_CONDITION`).
    """

    def __init__(
        self,
        system: WPSDSystem,
        a_cache: np.ndarray | None,
        b_cache: np.ndarray | None,
        condition_range: tuple[float, float],
        chunk_bytes: int,
    ) -> None:
        self.system = system
        self._a = a_cache
        self._b = b_cache
        self.condition_range = (float(condition_range[0]), float(condition_range[1]))
        self.condition_note: str | None = None  # the ill-conditioning warning (solve)
        self.chunk_bytes = int(chunk_bytes)
        order = np.argsort(system.row_index, kind="stable")
        counts = np.bincount(system.row_index, minlength=system.rows.shape[0])
        self._vertex_order = order
        self._row_offsets = np.concatenate([[0], np.cumsum(counts)])

    # -- properties ---------------------------------------------------------------------

    @property
    def worst_condition(self) -> float:
        """The highest row condition number (a measurement, not a threshold)."""
        return self.condition_range[1]

    @property
    def sigma_range(self) -> tuple[float, float]:
        """(smallest, largest) kernel width the rows use (``row_sigma``, which includes
        ``sigma_scale``), feature units."""
        r = self.system.row_sigma
        return (float(r.min()), float(r.max())) if r.size else (self.system.sigma,) * 2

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
        a, b, _ = row_matrices(self.system, start, stop)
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
            cw *= coverage(
                r, h[start:stop, None, :], wid[start:stop, None, :], self.system.rest_share
            )[..., None]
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

    def between(self, x: ArrayLike) -> np.ndarray | None:
        """The bound's between share n_i(x) (P, V) (:func:`psdbake.psd.bound.between_share`
        on each row's distances and falloff radii), None without a falloff (no balls: the
        plain limit everywhere) or for a kernel not in
        :data:`~psdbake.psd.bound.BETWEEN_KERNELS`."""
        h = self.system.row_radii
        if h is None or self.kernel not in BETWEEN_KERNELS:
            return None
        xq = self.space.check_features(x, "query features")
        dq = self.space.control_sq_distances(xq, self.features)
        p, n, c = dq.shape
        u_total = h.shape[0]
        share = np.empty((u_total, p))
        step = self._chunk_rows(p)
        for start in range(0, u_total, step):
            stop = min(u_total, start + step)
            r2 = (dq.reshape(p * n, c) @ self.system.rows[start:stop].T).T
            r = np.sqrt(np.maximum(r2, 0.0)).reshape(stop - start, p, n)
            share[start:stop] = between_share(r, h[start:stop, None, :])
        return share[self.system.row_index].T

    def interpolate_lengths(self, x: ArrayLike, lengths: ArrayLike) -> np.ndarray:
        """l_i(x) = sum_k c_ik(x) b_ik (P, V): the field's own interpolant of per-example
        scalars ``lengths`` (N, V) (the bound's posed lengths b_ik = |L_i(x_k) d_ik|, model
        units, :func:`psdbake.psd.bound.between_limit`), weights as in
        :meth:`evaluate_deltas` (normalization and falloff included)."""
        b = np.asarray(lengths, dtype=np.float64)
        d = np.zeros((*b.shape, 3))
        d[..., 0] = b
        return self.evaluate_deltas(x, d)[..., 0]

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
        in_place = out.flags.c_contiguous
        flat_out = out.reshape(p, -1) if in_place else out
        for start in range(0, u_total, step):
            stop = min(u_total, start + step)
            cw = self._weights_chunk(dq, start, stop)  # (u, P, N)
            large = np.flatnonzero(counts[start:stop] >= _LARGE_GROUP)
            for r in large:  # one BLAS product per shared row (pieces bound the gather)
                verts = order[offsets[start + r] : offsets[start + r + 1]]
                # consecutive vertices (a ring of a tube): the same product on views of d
                # and out, without the gather and the scatter (the same bits)
                run = in_place and int(verts[-1]) - int(verts[0]) + 1 == verts.size
                for lo in range(0, verts.size, big_piece):
                    vv = verts[lo : lo + big_piece]
                    if run:
                        a, b = int(vv[0]), int(vv[-1]) + 1
                        np.matmul(cw[r], d[:, a:b].reshape(n, -1), out=flat_out[:, 3 * a : 3 * b])
                        continue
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

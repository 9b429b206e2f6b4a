"""Weighted PSD (Kurihara & Miyata 2004): one kernel system per unique skin-weight row.

The package: :mod:`~psdbake.psd.wpsd.build` validates the options and assembles the
system (``build``) and factors it (``solve``); :mod:`~psdbake.psd.wpsd.rows` finds the
unique weight rows, the examples each row merges and the per-row scales;
:mod:`~psdbake.psd.wpsd.solver` holds the system and the chunked solver that evaluates
it; :mod:`~psdbake.psd.wpsd.loo` chooses ``sigma_scale`` by leave-one-out. Their public
names are imported here (``wpsd.build``, ``wpsd.solve``, ``wpsd.WPSDSolver``).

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
:mod:`psdbake.psd.wpsd.loo`) x the mean pairwise weighted distance r_i(x_a, x_b) over the
examples vertex i can tell apart. Why per row: a vertex
bound to one joint sees only that joint's spread of the examples, which is much smaller
than the full pose-space spread; a global sigma makes its Gaussian system nearly singular
(condition numbers ~1e16 were seen on a 1-control row with 7 examples). With equal rows
the per-row scale is sqrt(w) times PSD's automatic sigma (times ``sigma_scale``), so the
reduction to normalized PSD above holds for the defaults too.

Sharing. Vertices whose rows agree after rounding to ``ROW_TOLERANCE`` (1e-9,
absolute, on the weights) share one system: U unique rows, usually U << V for painted
skins. The rows are found by hashing the rounded rows (verified exactly, falling back to
``np.unique(axis=0)`` on a hash collision) because ``np.unique(axis=0)`` sorts whole rows
and takes seconds for 1M vertices.

Examples a vertex cannot tell apart. For a vertex bound only to the elbow, two examples that
differ only at the shoulder are at distance 0 in its metric and Phi_i is singular. Such
examples (distance on the vertex's *supported* controls <= DUPLICATE_TOLERANCE * sigma) are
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

from psdbake.psd.kernels import DEFAULT_KERNELS
from psdbake.psd.wpsd.build import (
    AUTO_SIGMA_SCALE,
    CACHE_BYTES,
    CHUNK_BYTES,
    DEFAULT_NORMALIZE,
    build,
    solve,
)
from psdbake.psd.wpsd.rows import ROW_TOLERANCE, unique_rows
from psdbake.psd.wpsd.solver import WPSDSolver, WPSDSystem

__all__ = [
    "AUTO_SIGMA_SCALE",
    "CACHE_BYTES",
    "CHUNK_BYTES",
    "DEFAULT_KERNELS",
    "DEFAULT_NORMALIZE",
    "ROW_TOLERANCE",
    "WPSDSolver",
    "WPSDSystem",
    "build",
    "solve",
    "unique_rows",
]

"""A fixed BLAS thread count while baking, so the output bytes do not depend on it.

OpenBLAS (numpy's and scipy's BLAS/LAPACK) partitions matrix products and eigen-solvers
differently for different thread counts, so float64 sums come out in a different order.
Measured: the WPSD Gram matrix ``block @ block.T`` (127 x 576) differs by up to 8e-17
between OPENBLAS_NUM_THREADS=1 and 2, ``eigh`` then differs in the last bits, and the
driver metadata (written as full float64 JSON numbers) differed between the two runs. The
float32 buffers happened to agree, but any value near a float32 rounding boundary, and the
curve reduction's keep/drop decisions at the tolerance, could differ too.

:func:`fixed_blas_threads` pins every BLAS/OpenMP pool loaded in the process to
:data:`BAKE_THREADS` for the duration of a bake (threadpoolctl), whatever
OPENBLAS_NUM_THREADS, OMP_NUM_THREADS or MKL_NUM_THREADS say. Parallelism comes from
running bakes side by side instead (``psdbake bake --manifest M -j N``, make -j, ninja).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

#: BLAS/OpenMP threads used inside a bake (1: the result is the single-threaded one)
BAKE_THREADS = 1
#: environment variable overriding :func:`worker_count` (a positive integer)
WORKERS_ENV = "PSDBAKE_THREADS"


def worker_count() -> int:
    """Threads for psdbake's own parallel loops (vertex chunks): the CPUs this process may
    use, or ``$PSDBAKE_THREADS``. Each loop splits its work the same way whatever the
    count, so the output bytes do not depend on it."""
    text = os.environ.get(WORKERS_ENV, "")
    if text.strip().isdigit() and int(text) > 0:
        return int(text)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def fixed_blas_threads(threads: int = BAKE_THREADS) -> Iterator[None]:
    """Run the body with every loaded BLAS/OpenMP thread pool limited to ``threads``."""
    import scipy.linalg  # noqa: F401  (load scipy's own BLAS before limiting it)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=threads):
        yield

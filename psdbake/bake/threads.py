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
psdbake's own loops instead (:func:`ordered_map` over independent chunks, on
:func:`worker_count` threads, each unit computed the same way whatever the count) and from
running bakes side by side (``psdbake bake --manifest M -j N``, make -j, ninja).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from itertools import islice
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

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
    """Run the body with every loaded BLAS/OpenMP thread pool limited to ``threads``
    (scipy's own BLAS loaded first, so that a scipy.linalg imported inside is limited)."""
    _load_scipy_blas()
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=threads):
        yield


def _load_scipy_blas() -> None:
    """Load scipy's BLAS (a shared library of its own, not numpy's) so that the limit
    covers it. Its file beside the scipy package (the wheel's ``scipy.libs``) is loaded
    with ctypes, a few milliseconds where importing scipy.linalg to load it costs 60-100
    ms (a PSD bake uses no scipy BLAS); scipy.linalg, when imported later, links to the
    library already loaded, limited. Where there is no such file (another build of
    scipy), scipy.linalg is imported."""
    import ctypes
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec("scipy")
    found = []
    for folder in (spec.submodule_search_locations or []) if spec is not None else []:
        found += sorted((Path(folder).parent / "scipy.libs").glob("libscipy_openblas*.so*"))
    for path in found:
        ctypes.CDLL(str(path))
    if not found:
        import scipy.linalg  # noqa: F401


def ordered_map(
    fn: Callable[[T], R], items: Iterable[T], workers: int | None = None, ahead: int = 0
) -> Iterator[R]:
    """``fn(item)`` for every item, yielded in item order, on ``workers`` threads
    (default :func:`worker_count`; 1: in this thread, lazily).

    At most ``workers + ahead`` items are in flight, so memory stays bounded by that many
    results; items are drawn from ``items`` lazily, in order, on the calling thread. Each
    result is the same whatever the thread count (``fn`` sees one item at a time), so a
    caller that combines them in the order yielded gets the same bits on any count.
    """
    count = worker_count() if workers is None else max(1, int(workers))
    if count == 1:
        yield from map(fn, items)
        return
    from concurrent.futures import ThreadPoolExecutor

    source = iter(items)
    with ThreadPoolExecutor(max_workers=count) as pool:
        pending = deque(pool.submit(fn, x) for x in islice(source, count + ahead))
        try:
            while pending:
                result = pending.popleft().result()
                for x in islice(source, 1):
                    pending.append(pool.submit(fn, x))
                yield result
        finally:  # an abandoned or failed iteration: drop what has not started
            for f in pending:
                f.cancel()


class ThreadBuffers:
    """Flat scratch arrays, one per thread that asks, reused from call to call: a fresh
    large array is page-faulted in on every use (measured: about a third of the WPSD
    encoder's CPU time was the kernel zeroing fresh pages). Dropping the object frees
    them; hold it only for one pass."""

    def __init__(self) -> None:
        import threading

        self._local = threading.local()

    def get(self, shape: tuple[int, ...], dtype: object) -> Any:
        """An uninitialized C-contiguous array of ``shape`` owned by this thread (valid
        until its next ``get``)."""
        import numpy as np

        size = int(np.prod(shape))
        dt = np.dtype(dtype)  # type: ignore[call-overload]
        buf = getattr(self._local, "buf", None)
        if buf is None or buf.dtype != dt or buf.size < size:
            buf = self._local.buf = np.empty(size, dtype=dt)
        return buf[:size].reshape(shape)

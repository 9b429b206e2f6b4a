"""The skin inversion of the 500k PSD bake alone, on 1-3 threads and several chunk sizes.

``python -m bench.inversion_probe [DIR] [WORKERS:CHUNK ...]`` (default DIR
``bench/out/chain_500250_32_10s``, written by ``python -m bench.bench_bake``; default runs
``1:512 2:512 1:512 2:512``). It runs the bake's ``prepare`` once to capture the arguments
``resolve_examples`` passes to ``invert_lbs_many`` (the 32 memory-mapped sculpts, the
skin, the joint matrices, the noise floor), then times that call again per run: wall,
process CPU, user / system seconds and minor page faults (fresh zero-filled outputs each
run), and a sha256 of every delta and report summary, which must not depend on the run.
Not part of ``make bench``; bench/HISTORY.md (Part E) quotes it.
"""

from __future__ import annotations

import hashlib
import resource
import sys
import time
from pathlib import Path

import numpy as np


def capture(folder: Path) -> tuple[tuple, dict]:
    """(args, kwargs) of the bake's ``invert_lbs_many`` call on ``folder``'s rig."""
    import psdbake.bake.examples.correctives as examples
    from psdbake.bake.pipeline import prepare
    from psdbake.bake.spec.loader import load_spec
    from psdbake.bake.state import Timer
    from psdbake.bake.threads import fixed_blas_threads
    from psdbake.gltf.document import load

    seen: dict = {}
    original = examples.invert_lbs_many

    def grab(*args, **kwargs):
        seen["call"] = (args, dict(kwargs))
        return original(*args, **kwargs)

    examples.invert_lbs_many = grab
    try:
        with fixed_blas_threads():
            prepare(load(folder / "chain.glb"), load_spec(folder / "psd.yaml"), Timer(None))
    finally:
        examples.invert_lbs_many = original
    return seen["call"]


def run(args: tuple, kwargs: dict, workers: int, chunk: int) -> str:
    """One timed call; returns its result line."""
    from psdbake.bake.threads import fixed_blas_threads
    from psdbake.rig.inversion import invert_lbs_many

    n = len(args[2])
    kw = dict(kwargs, workers=workers, chunk=chunk, out=[np.zeros((n, 3)) for _ in args[0]])
    before = resource.getrusage(resource.RUSAGE_SELF)
    start, cpu = time.perf_counter(), time.process_time()
    with fixed_blas_threads():
        results = invert_lbs_many(*args, **kw)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    after = resource.getrusage(resource.RUSAGE_SELF)
    digest = hashlib.sha256()
    for delta, r in results:
        digest.update(delta.tobytes())
        summary = (r.max_residual, r.zero_residual, r.worst_condition, r.worst_vertex)
        digest.update(repr((summary, r.finite_condition, r.regularized.tolist())).encode())
    return (
        f"workers {workers} chunk {chunk}: wall {wall:.2f} s, CPU {cpu:.2f} s (user "
        f"{after.ru_utime - before.ru_utime:.2f}, sys {after.ru_stime - before.ru_stime:.2f}), "
        f"{after.ru_minflt - before.ru_minflt} minor faults, sha256 {digest.hexdigest()[:16]}"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    folder = Path("bench/out/chain_500250_32_10s")
    if argv and ":" not in argv[0]:
        folder, argv = Path(argv[0]), argv[1:]
    args, kwargs = capture(folder)
    for spec in argv or ["1:512", "2:512", "1:512", "2:512"]:
        workers, chunk = (int(x) for x in spec.split(":"))
        print(run(args, kwargs, workers, chunk), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

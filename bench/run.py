"""``make bench``: the solver-core benchmark, the startup times, then the end-to-end bake.

Not a test. ``python -m bench.run [--quick] [--only core|startup|bake]``. ``--quick`` runs both at
small sizes (a smoke run); without it the full sizes run (the bake bench alone takes
several minutes on 2 cores; it also writes ``bench/out/bake.json`` and the cProfile table
``bench/out/profile_psd.txt``). Figures and how to read them: ``bench/README.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    parser.add_argument("--only", choices=("core", "bake", "startup"), help="run one of them")
    args = parser.parse_args(argv)
    flags = ["--quick"] if args.quick else []
    status = 0
    if args.only in (None, "core"):
        from bench import bench_core

        t0 = time.perf_counter()
        print("## solver core (bench/bench_core.py)\n", flush=True)
        status |= int(bench_core.main(flags) or 0)
        print(f"\n(solver core: {time.perf_counter() - t0:.0f} s)\n", flush=True)
    if args.only in (None, "startup"):
        from bench import startup

        print("## startup (bench/startup.py)\n", flush=True)
        status |= int(startup.main(flags) or 0)
        print(flush=True)
    if args.only in (None, "bake"):
        from bench import bench_bake

        t0 = time.perf_counter()
        print("## bake end to end (bench/bench_bake.py)\n", flush=True)
        # the full run also profiles the 500k PSD bake and keeps the raw results
        extra = [] if args.quick else ["--profile", "--json", str(BENCH / "out" / "bake.json")]
        status |= int(bench_bake.main(flags + extra) or 0)
        print(f"\n(bake end to end: {time.perf_counter() - t0:.0f} s)", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())

"""Peak RSS of one bake per stage, and what is alive at a given RSS (in-process).

``python -m bench.bake_rss IN SPEC OUT [--snapshot-at MB] [--frames N]``: runs
``bake_file`` with a thread reading ``/proc/self/statm`` every 5 ms and prints the peak
resident size (MB) reached in each stage. ``--snapshot-at MB`` also traces allocations
(``tracemalloc``; numpy reports its array buffers to it) and, the first time RSS reaches
MB (in ``--stage`` only, if given), prints the largest live allocations by where they
were made. Memory-mapped sculpts are
in RSS (their page cache) but not in the trace.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
import tracemalloc
from pathlib import Path

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 1e6


class Sampler(threading.Thread):
    """Peak RSS per stage; optionally one tracemalloc snapshot at a threshold."""

    def __init__(self, snapshot_at: float | None, stage: str | None = None) -> None:
        super().__init__(daemon=True)
        self.stage = "start"
        self.peaks: dict[str, float] = {}
        self.snapshot_at = snapshot_at
        self.snapshot: tracemalloc.Snapshot | None = None
        self.snapshot_stage = ""
        self.only_stage = stage
        self.stop = threading.Event()

    def on_stage(self, name: str) -> None:
        self.stage = name

    def run(self) -> None:
        while not self.stop.is_set():
            r = rss_mb()
            self.peaks[self.stage] = max(self.peaks.get(self.stage, 0.0), r)
            wanted = self.only_stage in (None, self.stage)
            if (
                self.snapshot_at is not None
                and self.snapshot is None
                and r >= self.snapshot_at
                and wanted
            ):
                self.snapshot = tracemalloc.take_snapshot()
                self.snapshot_stage = self.stage
            time.sleep(0.005)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("input", type=Path)
    parser.add_argument("spec", type=Path)
    parser.add_argument("output", type=Path)
    parser.add_argument("--snapshot-at", type=float, help="RSS (MB) at which to list live blocks")
    parser.add_argument("--frames", type=int, default=8, help="traceback frames per block")
    parser.add_argument("--stage", help="take the snapshot in this stage only")
    args = parser.parse_args(argv)
    from psdbake.bake.pipeline import bake_file

    if args.snapshot_at is not None:
        tracemalloc.start(args.frames)
    sampler = Sampler(args.snapshot_at, args.stage)
    sampler.start()
    start = time.perf_counter()
    report = bake_file(args.input, args.spec, args.output, force=True, on_stage=sampler.on_stage)
    wall = time.perf_counter() - start
    sampler.stop.set()
    sampler.join()
    print(
        f"wall {wall:.2f} s; stages {', '.join(f'{k} {v:.2f}' for k, v in report.seconds.items())}"
    )
    print("peak RSS MB per stage: " + ", ".join(f"{k} {v:,.0f}" for k, v in sampler.peaks.items()))
    if sampler.snapshot is not None:
        print(f"live at {args.snapshot_at:,.0f} MB (stage {sampler.snapshot_stage}):")
        stats = sampler.snapshot.statistics("traceback")
        total = sum(s.size for s in stats)
        print(f"  traced in all: {total / 1e6:,.0f} MB")
        for s in stats[:20]:
            if s.size < 4e6:
                break
            where = " <- ".join(
                f"{Path(f.filename).name}:{f.lineno}" for f in reversed(s.traceback)
            )
            print(f"  {s.size / 1e6:8,.1f} MB  {where}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The manifest's worker processes: each job in a process of its own, N at a time.

Processes start from a ``forkserver`` (``psdbake.bake.pipeline`` preloaded, so a job starts
warm) where the platform has one, else ``spawn``; never ``fork``, which copies the parent's
BLAS thread state. A job's process sends its :class:`~psdbake.app.buildtools.JobResult`
back through a pipe; a process that ends without one (killed, out of memory) fails that job
alone, with a message naming it, and the next job starts in a new process. (A shared
``ProcessPoolExecutor`` fails every pending job with ``BrokenProcessPool`` when one worker
dies.) The parent's reading policy (:mod:`psdbake.reading`) goes to every job.
"""

from __future__ import annotations

import multiprocessing
import signal
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from psdbake.app.buildtools import Job, JobResult, run_job
from psdbake.errors import EXIT_FAILED
from psdbake.reading import ReadPolicy, current, using


def _context() -> Any:
    methods = multiprocessing.get_all_start_methods()
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["psdbake.bake.pipeline"])
        return ctx
    return multiprocessing.get_context("spawn")


def _child(job: Job, force: bool, policy: ReadPolicy, conn: Connection) -> None:
    """A worker process: one job under the parent's reading policy, its result sent back."""
    with using(policy):
        result = run_job(job, force)
    conn.send(result)
    conn.close()


def _died(job: Job, exitcode: int | None, seconds: float) -> JobResult:
    """The failed result of a job whose process ended without sending one."""
    if exitcode is not None and exitcode < 0:
        try:
            how = f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"killed by signal {-exitcode}"
    else:
        how = f"exited with status {exitcode}"
    return JobResult(
        job.index,
        job.name,
        str(job.output),
        "failed",
        EXIT_FAILED,
        seconds,
        f"worker process died ({how}) while baking {job.input}: out of memory, or killed?",
    )


def run_processes(
    jobs: Sequence[Job], workers: int, force: bool, done: Callable[[JobResult], None]
) -> None:
    """Every job in a process of its own (forked from the warm forkserver), ``workers`` at
    a time: a process that dies fails its job alone, named, and the next job starts in a
    new process (a shared pool would fail every pending job with BrokenProcessPool)."""
    ctx = _context()
    policy = current()
    pending = list(jobs)
    running: dict[int, tuple[Job, Any, Connection, float]] = {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                job = pending.pop(0)
                receive, send = ctx.Pipe(duplex=False)
                process = ctx.Process(target=_child, args=(job, force, policy, send))
                process.start()
                send.close()  # the child's end: EOF here once the child is gone
                running[process.sentinel] = (job, process, receive, time.perf_counter())
            for ready in wait(list(running)):
                job, process, receive, started = running.pop(ready)  # type: ignore[arg-type]
                result = None
                try:
                    if receive.poll():
                        result = receive.recv()
                except (EOFError, OSError):
                    result = None
                process.join()
                receive.close()
                if result is None:
                    result = _died(job, process.exitcode, time.perf_counter() - started)
                done(result)
    finally:  # an interrupt: no orphan bakes left running
        for _, process, receive, _ in running.values():
            process.terminate()
            process.join()
            receive.close()

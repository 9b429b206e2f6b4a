"""psdbake inside build systems: depfiles, bake manifests and the parallel job runner.

Depfiles (``psdbake bake ... --depfile D``) are Make/Ninja dependency files::

    out/elbow.glb: \\
      fixtures/elbow/elbow.glb \\
      fixtures/elbow/elbow.psd.yaml \\
      fixtures/elbow/sculpts/flex_45.npy

one target (the output path as given) and every file the bake read (the glTF, its .bin
files and images, the spec, the sculpts), in read order, duplicates removed; absolute paths
inside the working directory are written relative to it (:func:`build_relative`). Escaping as
GCC writes it and both Make and Ninja (``deps = gcc``) read it: a space is ``\\ ``, ``#`` is
``\\#``, ``$`` is ``$$``, and backslashes right before a space or ``#`` are doubled. A path with
a newline cannot be written (InputError). The file is written atomically (temporary file in
the same folder, then rename), after the output.

Manifests (``psdbake bake --manifest M.yaml -j N``) are YAML: a list of jobs, or a mapping
with a ``jobs`` list::

    jobs:
      - {input: elbow.glb, spec: elbow.psd.yaml, output: out/elbow.glb}
      - input: finger.glb
        spec: finger.wpsd.yaml
        output: out/finger.glb
        report: out/finger.json     # optional: the JSON bake report
        depfile: out/finger.glb.d   # optional: a depfile as above

Paths are relative to the manifest's folder. Two jobs may not write the same output.
:func:`run_jobs` runs the jobs N at a time, each in a process of its own (started from a
``forkserver`` context where the platform has it, else ``spawn``; never ``fork``, which
copies the parent's BLAS thread state), keeps going past a failed job, or a process that
died (its job alone fails, named), and returns one :class:`JobResult` per job in manifest
order. With N = 1 the jobs run in this process.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from psdbake.bake.spec.loader import MAX_SPEC_BYTES, safe_load
from psdbake.errors import EXIT_FAILED, EXIT_OK, InputError, PsdbakeError
from psdbake.files import Transaction, atomic_write, check_not_inputs, check_output_paths, path_key
from psdbake.files import recover as recover_commit
from psdbake.names import did_you_mean
from psdbake.reading import ReadPolicy, current, read_regular, using

MANIFEST_RESULTS_VERSION = 1
JOB_FIELDS = ("input", "spec", "output")
OPTIONAL_JOB_FIELDS = ("report", "depfile", "name")
_SPECIAL = re.compile(r"(\\*)([ #\t])")


# ----------------------------------------------------------------------------- depfiles


def escape_dep_path(path: str) -> str:
    """One path escaped for a Make/Ninja depfile (see the module docstring)."""
    if "\n" in path or "\r" in path:
        raise InputError(f"cannot write a depfile entry for a path with a newline: {path!r}")
    # backslashes right before a space/#/tab are doubled, then that character is escaped
    escaped = _SPECIAL.sub(lambda m: m.group(1) * 2 + "\\" + m.group(2), path)
    return escaped.replace("$", "$$")


def depfile_text(target: str, deps: Iterable[str]) -> str:
    """The depfile text: ``target: dep ...`` with one dependency per continued line."""
    unique = list(dict.fromkeys(str(d) for d in deps))
    lines = [escape_dep_path(str(target)) + ":"]
    lines += ["  " + escape_dep_path(d) for d in unique]
    return " \\\n".join(lines) + "\n"


def write_depfile(path: str | os.PathLike[str], target: str, deps: Iterable[str]) -> None:
    """Write the depfile for ``target`` listing ``deps`` at ``path`` (atomically)."""
    atomic_write(path, depfile_text(target, deps))


# ---------------------------------------------------------------------------- manifests


@dataclass(frozen=True)
class Job:
    """One bake of a manifest: absolute-or-cwd-relative paths, resolved from the manifest."""

    index: int
    name: str
    input: Path
    spec: Path
    output: Path
    report: Path | None = None
    depfile: Path | None = None


def _unknown(what: str, unknown: list, known: Sequence[str], rest: str, path: Path) -> InputError:
    """An unknown manifest key, with "did you mean" like the spec's."""
    return InputError(f"{what} {unknown}{did_you_mean(unknown[0], known)}; {rest}", path=path)


def load_manifest(path: str | os.PathLike[str]) -> list[Job]:
    """Read and check a manifest (InputError naming the file and job field: exit 2)."""
    path = Path(path)
    if not path.exists():
        raise InputError("manifest not found", path=path)
    raw = read_regular(path, "manifest", path=path, size=MAX_SPEC_BYTES + 1)
    if len(raw) > MAX_SPEC_BYTES:
        raise InputError(f"the manifest is over {MAX_SPEC_BYTES:,} bytes", path=path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"cannot read the manifest: {exc}", path=path) from None
    try:
        data = safe_load(text, path, InputError)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"manifest is not valid YAML{where}", path=path) from None
    if isinstance(data, dict):
        unknown = sorted(set(data) - {"jobs"})
        if unknown:
            raise _unknown("unknown manifest member(s)", unknown, ["jobs"], "expected 'jobs'", path)
        data = data.get("jobs")
    if not isinstance(data, list) or not data:
        raise InputError(
            "a manifest is a non-empty list of jobs {input, spec, output} "
            "(or a mapping with such a 'jobs' list)",
            path=path,
        )
    base = path.parent
    jobs: list[Job] = []
    outputs: dict[Path, int] = {}
    for i, entry in enumerate(data):
        where = f"jobs[{i}]"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: a job is a mapping with input, spec, output", path=path)
        unknown = sorted(set(entry) - set(JOB_FIELDS) - set(OPTIONAL_JOB_FIELDS))
        if unknown:
            known = JOB_FIELDS + OPTIONAL_JOB_FIELDS
            allowed = f"allowed: {', '.join(known)}"
            raise _unknown(f"{where}: unknown field(s)", unknown, known, allowed, path)
        values: dict[str, Path | None] = {}
        for key in JOB_FIELDS + ("report", "depfile"):
            value = entry.get(key)
            if value is None:
                if key in JOB_FIELDS:
                    raise InputError(f"{where}.{key}: missing (a path)", path=path)
                values[key] = None
                continue
            if not isinstance(value, str) or not value:
                raise InputError(f"{where}.{key}: must be a path string, got {value!r}", path=path)
            values[key] = base / value
        name = entry.get("name", None)
        if name is not None and not isinstance(name, str):
            raise InputError(f"{where}.name: must be a string", path=path)
        out = values["output"]
        assert out is not None
        key_out = Path(os.path.normpath(os.path.abspath(out)))
        if key_out in outputs:
            raise InputError(
                f"{where}.output: {out} is also the output of jobs[{outputs[key_out]}]", path=path
            )
        outputs[key_out] = i
        inp, spec = values["input"], values["spec"]
        assert inp is not None and spec is not None
        jobs.append(
            Job(
                index=i,
                name=name or str(entry["output"]),
                input=inp,
                spec=spec,
                output=out,
                report=values["report"],
                depfile=values["depfile"],
            )
        )
    return jobs


# ------------------------------------------------------------------------------ running


@dataclass
class JobResult:
    """What happened to one job: ``status`` ``ok`` | ``failed``; ``exit_code`` as the
    single-file ``psdbake bake`` would have exited; ``message`` the error (one line) or a
    short summary; ``warnings`` from the bake."""

    index: int
    name: str
    output: str
    status: str
    exit_code: int
    seconds: float
    message: str
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def bake_outputs(
    input_path: Path,
    spec_path: Path,
    output: Path,
    *,
    force: bool = False,
    report: Path | None = None,
    depfile: Path | None = None,
    on_stage: Callable[[str], object] | None = None,
    strict: bool = False,
):
    """:func:`~psdbake.bake.pipeline.bake_file`, its report and its depfile as one
    transaction (:class:`~psdbake.files.Transaction`: staged, journaled, renamed with -o
    last; a killed run's journal for ``output`` is completed first). Returns the BakeReport.

    A failure at any point (a bad input, a full disk for the report) leaves every previous
    file as it was. Before the bake, every output's folder is checked, and no output may be
    the input (without ``force``), the spec, or another output; before the renames, no file
    written may be one the bake read (a buffer, a sculpt): InputError, exit 2. A bake that
    fails its contract (exit 1) writes no output and no depfile, but still writes the
    report, with the reason in ``error``."""
    from psdbake.bake.pipeline import ReportedFailure, bake_file

    outputs = {"-o": output, "--report": report, "--depfile": depfile}
    check_output_paths(outputs)
    check_not_inputs(outputs, {"IN": input_path, "SPEC": spec_path}, force=force)
    if depfile is not None:
        escape_dep_path(str(output))
    recovered = recover_commit(output, (report, depfile))  # a killed run's, completed first
    with Transaction() as tx:
        try:
            result = bake_file(
                input_path,
                spec_path,
                output,
                force=force,
                on_stage=on_stage,
                transaction=tx,
                strict=strict,
            )
        except ReportedFailure as failure:
            tx.abort()
            if report is not None:
                atomic_write(report, _json_text(failure.report.to_json()))
            raise
        if report is not None:
            tx.stage(report, _json_text(result.to_json()))
        if depfile is not None:
            deps = [build_relative(f) for f in result.read_files]
            tx.stage(depfile, depfile_text(str(output), deps))
        given = {path_key(p): o for o, p in outputs.items() if p is not None}
        written = {given.get(path_key(t), "-o (its .bin)"): t for t in tx.targets()}
        read = {f"the input file {f}": Path(f) for f in result.read_files}
        check_not_inputs(written, read, force=force, allowed=Path(input_path))
        tx.commit()
    result.warnings += [f"{output}: completed the commit of a killed run first"] * bool(recovered)
    return result


def _json_text(data: dict) -> str:
    """The report as :func:`psdbake.app.views.write_json` writes it."""
    return json.dumps(data, indent=2) + "\n"


def build_relative(path: str) -> str:
    """``path`` relative to the working directory when it is an absolute path inside it
    (sculpt paths arrive resolved), else as it is: Ninja matches depfile entries to its
    build graph by path text and its own paths are relative to the build folder."""
    if not os.path.isabs(path):
        return path
    for cwd in dict.fromkeys((os.getcwd(), str(Path.cwd().resolve()))):
        if path == cwd or path.startswith(cwd.rstrip(os.sep) + os.sep):
            return os.path.relpath(path, cwd)
    return path


def run_job(job: Job, force: bool = False) -> JobResult:
    """Run one job (never raises: errors become a failed JobResult)."""
    start = time.perf_counter()
    try:
        result = bake_outputs(
            job.input, job.spec, job.output, force=force, report=job.report, depfile=job.depfile
        )
    except PsdbakeError as error:
        return JobResult(
            job.index,
            job.name,
            str(job.output),
            "failed",
            error.exit_code,
            time.perf_counter() - start,
            " ".join(str(error).split()),
        )
    except Exception as error:  # a bug in psdbake: reported, the other jobs go on
        return JobResult(
            job.index,
            job.name,
            str(job.output),
            "failed",
            EXIT_FAILED,
            time.perf_counter() - start,
            f"internal error: {type(error).__name__}: {error}",
        )
    message = (
        f"{result.targets_added} targets, max error {result.max_bake_error:.3g} "
        f"(tolerance {result.tolerance:.3g})"
    )
    return JobResult(
        job.index,
        job.name,
        str(job.output),
        "ok",
        EXIT_OK,
        time.perf_counter() - start,
        message,
        list(result.warnings),
    )


def run_jobs(
    jobs: Sequence[Job],
    workers: int = 1,
    *,
    force: bool = False,
    on_done: Callable[[JobResult], object] | None = None,
) -> list[JobResult]:
    """Run every job, ``workers`` at a time, past failures; results in job order.

    ``on_done`` is called in this process as each job finishes (completion order).
    A worker that dies (crash, out of memory, a kill) fails its job alone, with a message
    naming it; the other jobs still run, each in a new process.
    """
    if workers < 1:
        raise InputError(f"-j must be at least 1, got {workers}")
    results: dict[int, JobResult] = {}

    def done(result: JobResult) -> None:
        results[result.index] = result
        if on_done is not None:
            on_done(result)

    if workers == 1 or len(jobs) == 1:
        for job in jobs:
            done(run_job(job, force))
    else:
        run_processes(jobs, min(workers, len(jobs)), force, done)
    return [results[job.index] for job in jobs]


def results_json(results: Sequence[JobResult]) -> dict:
    """The ``--json`` document of a manifest run (``psdbake_manifest_results: 1``)."""
    return {
        "psdbake_manifest_results": MANIFEST_RESULTS_VERSION,
        "ok": all(r.ok for r in results),
        "failed": sum(not r.ok for r in results),
        "jobs": [asdict(r) for r in results],
    }


# ------------------------------------------------------------ worker processes


def _context() -> tuple[Any, Callable[[list[int]], list[Any]]]:
    import multiprocessing.connection  # here: one bake starts no process (~10 ms of import)

    methods = multiprocessing.get_all_start_methods()
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["psdbake.bake.pipeline"])
        return ctx, multiprocessing.connection.wait
    return multiprocessing.get_context("spawn"), multiprocessing.connection.wait


def _child(job: Job, force: bool, policy: ReadPolicy, conn: Any) -> None:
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
    ctx, wait = _context()
    policy = current()
    pending = list(jobs)
    running: dict[int, tuple[Job, Any, Any, float]] = {}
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
                job, process, receive, started = running.pop(ready)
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

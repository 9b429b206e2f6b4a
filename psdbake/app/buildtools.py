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
:func:`run_jobs` runs the jobs in N worker processes (``concurrent.futures`` with a
``forkserver`` context where the platform has it, else ``spawn``; never ``fork``, which
copies the parent's BLAS thread state), keeps going past a failed job and returns one
:class:`JobResult` per job in manifest order. With N = 1 the jobs run in this process.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from psdbake.errors import EXIT_FAILED, EXIT_OK, InputError, PsdbakeError
from psdbake.files import atomic_write
from psdbake.names import did_you_mean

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


def load_manifest(path: str | os.PathLike[str]) -> list[Job]:
    """Read and check a manifest (InputError naming the file and job field: exit 2)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("manifest not found", path=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the manifest: {exc}", path=path) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"manifest is not valid YAML{where}", path=path) from None
    if isinstance(data, dict):
        unknown = sorted(set(data) - {"jobs"})
        if unknown:
            hint = did_you_mean(unknown[0], ["jobs"])
            raise InputError(
                f"unknown manifest member(s) {unknown}{hint}; expected 'jobs'", path=path
            )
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
            allowed = ", ".join(JOB_FIELDS + OPTIONAL_JOB_FIELDS)
            hint = did_you_mean(unknown[0], JOB_FIELDS + OPTIONAL_JOB_FIELDS)  # like the spec's
            raise InputError(
                f"{where}: unknown field(s) {unknown}{hint}; allowed: {allowed}", path=path
            )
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
    """:func:`~psdbake.bake.pipeline.bake_file`, then the report and the depfile (in that
    order, each atomic; the depfile last, so its presence means the output is complete).
    Returns the BakeReport.

    Nothing is written unless everything can be: every output's folder is checked before
    the bake (InputError, exit 2), and if writing the report or the depfile fails, the
    outputs already written are removed. A bake that fails its contract (exit 1) writes no
    output and no depfile, but still writes the report, with the reason in ``error``."""
    from psdbake.app.views import write_json
    from psdbake.bake.pipeline import ReportedFailure, bake_file

    check_output_paths({"-o": output, "--report": report, "--depfile": depfile})
    if depfile is not None:
        escape_dep_path(str(output))
    try:
        result = bake_file(
            input_path, spec_path, output, force=force, on_stage=on_stage, strict=strict
        )
    except ReportedFailure as failure:
        if report is not None:
            write_json(report, failure.report.to_json())
        raise
    written = [Path(output)]
    try:
        if report is not None:
            write_json(report, result.to_json())
            written.append(Path(report))
        if depfile is not None:
            write_depfile(depfile, str(output), [build_relative(f) for f in result.read_files])
    except BaseException:
        for path in written:  # never a fresh output without its report and depfile
            path.unlink(missing_ok=True)
            if path.suffix.lower() == ".gltf":
                path.with_suffix(".bin").unlink(missing_ok=True)
        raise
    return result


def check_output_paths(paths: dict[str, Path | None]) -> None:
    """Every output can be written: its folder exists and is writable, it is not a folder
    itself, and no two outputs are the same file (InputError naming the option)."""
    seen: dict[str, str] = {}
    for option, path in paths.items():
        if path is None:
            continue
        path = Path(path)
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise InputError(
                f"{option}: folder {str(folder)!r} does not exist; create it first "
                f"(mkdir -p {folder})",
                path=path,
            )
        if path.is_dir():
            raise InputError(f"{option}: is a folder, give a file name", path=path)
        if not os.access(folder, os.W_OK | os.X_OK):
            raise InputError(f"{option}: folder {str(folder)!r} is not writable", path=path)
        key = os.path.normcase(os.path.abspath(path))
        if key in seen:
            raise InputError(f"{option} and {seen[key]} are the same file", path=path)
        seen[key] = option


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


def _context() -> multiprocessing.context.BaseContext:
    methods = multiprocessing.get_all_start_methods()
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["psdbake.bake.pipeline"])
        return ctx
    return multiprocessing.get_context("spawn")


def run_jobs(
    jobs: Sequence[Job],
    workers: int = 1,
    *,
    force: bool = False,
    on_done: Callable[[JobResult], object] | None = None,
) -> list[JobResult]:
    """Run every job, ``workers`` at a time, past failures; results in job order.

    ``on_done`` is called in this process as each job finishes (completion order).
    A worker that dies (crash, out of memory) fails its job; the others still run.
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
        with ProcessPoolExecutor(
            max_workers=min(workers, len(jobs)), mp_context=_context()
        ) as pool:
            futures = {pool.submit(run_job, job, force): job for job in jobs}
            for future in as_completed(futures):
                job = futures[future]
                try:
                    result = future.result()
                except Exception as error:  # BrokenProcessPool and the like
                    result = JobResult(
                        job.index,
                        job.name,
                        str(job.output),
                        "failed",
                        EXIT_FAILED,
                        0.0,
                        f"worker process failed: {type(error).__name__}: {error}",
                    )
                done(result)
    return [results[job.index] for job in jobs]


def results_json(results: Sequence[JobResult]) -> dict:
    """The ``--json`` document of a manifest run (``psdbake_manifest_results: 1``)."""
    return {
        "psdbake_manifest_results": MANIFEST_RESULTS_VERSION,
        "ok": all(r.ok for r in results),
        "failed": sum(not r.ok for r in results),
        "jobs": [asdict(r) for r in results],
    }


def render_results(results: Sequence[JobResult]):
    """The summary table of a manifest run (rich): job, status, seconds, message."""
    from rich.table import Table

    failed = sum(not r.ok for r in results)
    table = Table(title=f"{len(results)} jobs, {failed} failed", title_justify="left")
    for column in ("job", "status", "seconds", "message"):
        table.add_column(
            column, justify="right" if column == "seconds" else "left", overflow="fold"
        )
    for r in results:
        status = "ok" if r.ok else f"[bold red]{r.status}[/] (exit {r.exit_code})"
        table.add_row(r.name, status, f"{r.seconds:.2f}", r.message)
    return table

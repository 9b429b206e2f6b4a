"""How bake results look on a terminal: rich tables, the progress display, JSON files.

Kept apart from :mod:`psdbake.app.cli` so the CLI stays parsing and dispatch only, and apart
from :mod:`psdbake.bake` so the library prints nothing.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console, Group
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from psdbake.app.reporting import console
from psdbake.bake.state import Prepared
from psdbake.bake.write.report import BakeReport
from psdbake.files import atomic_write
from psdbake.gltf.document import Document

if TYPE_CHECKING:
    from psdbake.app.buildtools import JobResult

#: the bake's stages in the order they first start (verify starts with the example
#: residuals, before the targets, and ends with the curve errors)
STAGES = ("load", "examples", "solve", "sample", "encode", "verify", "targets", "curves", "save")


@contextmanager
def bake_progress(enabled: bool = True) -> Iterator[Callable[[str], None] | None]:
    """A transient progress display on stderr (only when it is a terminal)."""
    if not enabled or not sys.stderr.isatty():
        yield None
        return
    progress = Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    task = progress.add_task("bake", total=len(STAGES))
    seen: list[str] = []
    done = 0

    def on_stage(name: str) -> None:
        nonlocal done
        if name not in seen:
            seen.append(name)
            # never backwards: another encoding may run its stages in another order
            done = max(done, STAGES.index(name) if name in STAGES else len(seen))
            progress.update(task, completed=done, description=f"bake: {name}")

    with progress:
        yield on_stage


def _g(x: float) -> str:
    return f"{x:.3g}"


def render_report(report: BakeReport) -> Group:
    head = Table.grid(padding=(0, 2))
    head.add_row("mesh", f"{report.mesh} ({report.vertices} vertices)")
    encoding = f" ({report.wpsd_encoding} basis)" if report.wpsd_encoding else ""
    sigma = (
        f"sigma {report.sigma_scale:g} x row mean (leave-one-out)"
        if report.sigma_scale
        else f"sigma {_g(report.sigma)}"
    )
    head.add_row("method", f"{report.method}{encoding}, kernel {report.kernel}, {sigma}")
    constant = ", 1 constant (weights: unit)" if report.constant_target else ""
    head.add_row(
        "targets",
        f"{report.targets_added} added{constant} ({report.total_targets} in all), "
        f"{report.bytes_added} bytes",
    )
    head.add_row("error", f"max {_g(report.max_bake_error)} (tolerance {_g(report.tolerance)})")
    if report.bounded_vertices:
        head.add_row("bound", f"{report.bounded_vertices} vertices shortened (solver.bound)")
    if report.output:
        head.add_row("output", report.output)
    examples = Table(title="examples", title_justify="left")
    for col in ("name", "residual", "vertices", "regularized", "source"):
        examples.add_column(col)
    for e in report.examples:
        examples.add_row(
            e.name, _g(e.residual), str(e.vertices_touched), str(e.regularized_vertices), e.source
        )
    clips = Table(title="driver curves", title_justify="left")
    for col in ("clip", "samples", "keys", "max error", "rms error", "weights"):
        clips.add_column(col)
    for c in report.clips:
        clips.add_row(
            c.name,
            str(c.samples),
            str(c.keys),
            _g(c.max_error),
            _g(c.rms_error),
            f"[{_g(c.weight_range[0])}, {_g(c.weight_range[1])}]",
        )
    return Group(head, examples, clips)


def render_curves(rows: list[dict]) -> Group:
    """``inspect --curves``: a table per psdbake target (rows: ``readback.curve_rows``)."""
    tables = []
    for mesh, target in dict.fromkeys((r["mesh"], r["target"]) for r in rows):
        table = Table(title=f"{target} (mesh {mesh})", title_justify="left")
        for col in ("clip", "node", "keys", "min", "max", "peak at"):
            table.add_column(col, justify="left" if col in ("clip", "node") else "right")
        for r in rows:
            if (r["mesh"], r["target"]) == (mesh, target):
                table.add_row(
                    r["clip"],
                    r["node"],
                    str(r["keys"]),
                    f"{r['min']:.4g}",
                    f"{r['max']:.4g}",
                    f"{r['peak_time']:.3f} s",
                )
        tables.append(table)
    return Group(*tables)


def render_check(prep: Prepared) -> Group:
    head = Table.grid(padding=(0, 2))
    head.add_row("ok", f"{prep.spec.path} fits {prep.doc.path}")
    head.add_row("mesh", f"{prep.rig.mesh.name} ({prep.rig.mesh.vertex_count} vertices)")
    head.add_row("controls", ", ".join(c.name for c in prep.binding.controls))
    head.add_row(
        "solver",
        f"{prep.spec.solver.method}, sigma {_g(prep.solver.sigma)}, "
        f"condition {_g(prep.solver.condition)}",
    )
    head.add_row("clips", ", ".join(c.name for c in prep.clips) or "none")
    examples = Table(title="examples", title_justify="left")
    for col in ("name", "vertices", "regularized", "source"):
        examples.add_column(col)
    for e in prep.examples:
        inv = e.inversion
        assert e.corrective is not None  # only a bake past its encode stage releases it
        examples.add_row(
            e.name,
            str(int((e.corrective != 0).any(axis=1).sum())),
            "0" if inv is None else str(inv.regularized.size),
            e.source,
        )
    return Group(head, examples)


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as JSON atomically (temporary file in the same folder, then rename),
    with the user's umask like every file psdbake writes."""
    atomic_write(path, json.dumps(data, indent=2) + "\n")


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


def print_curves(doc: Document, file: Path, as_json: bool) -> None:
    """``inspect --curves``: psdbake's driver curves as tables, or as JSON on stdout."""
    from psdbake.bake.curves.readback import curve_rows

    rows = curve_rows(doc)
    if as_json:
        print(json.dumps({"psdbake_curves": 1, "file": str(file), "curves": rows}, indent=2))
    elif rows:
        console().print(render_curves(rows))  # a closed pipe exits 141 there too
    else:
        print(f"{file}: no psdbake driver curves (no baked mesh with weights channels)")

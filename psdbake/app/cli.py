"""The ``psdbake`` command line (typer). Parsing, calls into the library, printing; no logic.

Commands: ``inspect``, ``pose``, ``init``, ``bake``, ``check``, ``schema``, ``diff``, ``plot``,
``preview``. Global options ``--version``, ``--debug`` and the reading policy's
(``--allow-outside``, ``--read-root``, ``--max-decoded``), also accepted after the command.

Errors: a :class:`~psdbake.errors.PsdbakeError` prints one line ``psdbake: <message>`` on
stderr (the message names the file) and exits with ``error.exit_code`` (2 for input errors,
1 for a failed bake). Usage errors (unknown option, missing argument) exit 2 via click. Any
other exception is a bug in psdbake: one line ``psdbake: internal error: ...`` asking to rerun
with ``--debug``, exit 1. With ``--debug`` the full traceback is printed instead (same exit
codes: psdbake errors keep theirs, bugs exit 1).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import typer

# Only numpy-free modules at the top: typer builds every command (and its help) on each
# start, so what these imports cost, --version pays. Each command imports its own modules.
from psdbake.app import option_defaults as defaults
from psdbake.app.option_defaults import DEFAULT_FPS, DEFAULT_MAX_DECODED, DEFAULT_TOLERANCE
from psdbake.app.reporting import (
    console,
    failed_json,
    flushed,
    hoist_debug,
    print_report,
    progress_display,
    read_policy,
    reporting,
    usage_error,
)
from psdbake.bake.sculpts.suffixes import writable_suffixes
from psdbake.errors import EXIT_FAILED
from psdbake.names import plural
from psdbake.rig.rotation_forms import JOINT_FORMS

MAX_DECODED_HELP = "Most bytes one glTF may decode (512M, 4G; auto: 256 MiB or 64x its files)."
app = typer.Typer(
    name="psdbake",
    help="Bake pose space deformation (PSD / weighted PSD) into glTF morph targets.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        from psdbake import __version__

        typer.echo(f"psdbake {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    ctx: typer.Context,
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks instead of one line."),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
    allow_outside: bool = typer.Option(
        False, "--allow-outside", help="Let buffer URIs lead outside the glTF's folder."
    ),
    read_root: list[Path] | None = typer.Option(
        None, "--read-root", metavar="DIR", help="A folder buffer URIs may also lead into."
    ),
    max_decoded: str = typer.Option(
        DEFAULT_MAX_DECODED, "--max-decoded", metavar="SIZE", help=MAX_DECODED_HELP
    ),
) -> None:
    """psdbake: bake pose space deformation into glTF."""
    ctx.obj = {"debug": debug}
    read_policy(allow_outside, read_root or [], max_decoded)


@app.command()
def inspect(
    ctx: typer.Context,
    file: Path = typer.Argument(..., metavar="FILE", help="A .gltf or .glb file."),
    as_json: bool = typer.Option(
        False, "--json", help="Print the documented JSON object (psdbake.app.inspect) instead."
    ),
    curves: bool = typer.Option(
        False, "--curves", help="Show psdbake's driver curves instead: a table per target."
    ),
) -> None:
    """Show meshes, morph targets, skins (joint trees) and animations of a glTF file."""
    from psdbake.app.inspect import refuse_spec, summarize
    from psdbake.gltf.document import load
    from psdbake.gltf.extensions import UnsupportedExtensionError
    from psdbake.gltf.extensions import describe as describe_unreadable

    with reporting(ctx):
        refuse_spec(file)
        try:
            doc = load(file)
        except UnsupportedExtensionError as error:
            if not as_json:  # stdout stays JSON-only for scripts
                typer.echo(f"{file}: {describe_unreadable(error.gltf)}")  # then exit 2
            raise
        if curves:
            from psdbake.app.views import print_curves

            print_curves(doc, file, as_json)
            return
        summary = summarize(doc, file=str(file))
        if as_json:
            typer.echo(json.dumps(summary.to_json(), indent=2))
        else:
            from psdbake.app.inspect_view import render  # rich: not for --json

            console().print(render(summary))
            if doc.decoded:
                typer.echo(f"geometry decoded on read from {', '.join(doc.decoded)}")


@app.command()
def pose(
    ctx: typer.Context,
    file: Path = typer.Argument(
        ..., metavar="FILE", help="A .gltf or .glb file with a skinned mesh."
    ),
    out: Path = typer.Option(
        ...,
        "-o",
        "--out",
        metavar="OUT",
        help=f"Output mesh: {', '.join(writable_suffixes())} by extension.",
    ),
    mesh: str | None = typer.Option(
        None, "--mesh", metavar="MESH", help="Mesh name or index (default: the first skinned mesh)."
    ),
    node: str | None = typer.Option(
        None,
        "--node",
        metavar="NODE",
        help="Instancing node whose skin applies (meshes shared by skins).",
    ),
    animation: str | None = typer.Option(
        None, "--animation", "-a", metavar="CLIP", help="Clip name or index to sample."
    ),
    time: float | None = typer.Option(
        None, "--time", "-t", metavar="SECONDS", help="Clip time in seconds."
    ),
    frame: int | None = typer.Option(
        None,
        "--frame",
        "-f",
        metavar="FRAME",
        help="Clip time as FRAME / FPS seconds (not a keyframe index).",
    ),
    fps: float | None = typer.Option(
        None,
        "--fps",
        metavar="FPS",
        help=f"Frames per second for --frame (default {DEFAULT_FPS:g}).",
    ),
    joint: list[str] | None = typer.Option(
        None,
        "--joint",
        "-j",
        metavar="NAME+=ROT",
        help=f"NAME+=ROT turns the joint by ROT from its rest rotation; NAME=ROT replaces "
        f"its local rotation. Repeatable. ROT: {JOINT_FORMS}.",
    ),
    drive: bool = typer.Option(
        False,
        "--drive",
        help="Evaluate psdbake's drivers (extras.psdbake) at the pose and apply their "
        "weights, so a baked file shows its corrective at any pose.",
    ),
) -> None:
    """Write a mesh posed at a clip time and/or with joint rotations (OBJ, NPY or GLB)."""
    from psdbake.app.pose import PoseOptions, pose_document, write_pose
    from psdbake.gltf.document import load
    from psdbake.rig.rotation import parse_joint_override

    with reporting(ctx):
        joints = dict(parse_joint_override(text) for text in joint or [])
        # Options left unset keep PoseOptions' own defaults (one place for them).
        given: dict[str, Any] = {
            "mesh": mesh,
            "node": node,
            "animation": animation,
            "time": time,
            "frame": frame,
            "fps": fps,
        }
        options = PoseOptions(
            joints=joints, drive=drive, **{k: v for k, v in given.items() if v is not None}
        )
        posed = pose_document(load(file), options)
        written = write_pose(posed, out, source=file)
        typer.echo(f"wrote {written}: {posed.mesh.vertex_count} vertices, {posed.description}")
        typer.echo(f"spec example pose: {posed.spec_pose}")


@app.command()
def init(
    ctx: typer.Context,
    file: Path = typer.Argument(..., metavar="IN", help="A .gltf or .glb with a skinned mesh."),
    out: Path = typer.Option(..., "-o", "--out", metavar="SPEC", help="The spec to write."),
    mesh: str | None = typer.Option(
        None, "--mesh", metavar="MESH", help="Mesh name or index (default: the first skinned)."
    ),
    force: bool = typer.Option(False, "--force", help="Overwrite SPEC if it exists."),
) -> None:
    """Write a starter spec (controls, one example, its pose command) and its sculpt."""
    from psdbake.app.init import write_starter
    from psdbake.gltf.document import load

    with reporting(ctx):
        starter, sculpt = write_starter(load(file), str(file), out, mesh=mesh, force=force)
        controls = plural(starter.spec.count("\n  - joint:"), "control")
        typer.echo(f"wrote {out}: {controls}, 1 example")
        if sculpt is not None:
            typer.echo(f"wrote {sculpt}: the posed mesh to sculpt on ({starter.joint_argument})")
        typer.echo(f"next: edit {out.parent / starter.sculpt}, then psdbake check {file} {out}")


@app.command()
def bake(
    ctx: typer.Context,
    file: Path | None = typer.Argument(None, metavar="IN", help="Input .gltf or .glb."),
    spec: Path | None = typer.Argument(
        None, metavar="SPEC", help="The bake spec (YAML, psdbake: 1)."
    ),
    out: Path | None = typer.Option(
        None, "-o", "--out", metavar="OUT", help="Output .glb or .gltf (required with IN SPEC)."
    ),
    report: Path | None = typer.Option(
        None, "--report", metavar="R.json", help="Write the JSON bake report here."
    ),
    depfile: Path | None = typer.Option(
        None,
        "--depfile",
        metavar="D",
        help="Write a Make/Ninja depfile (OUT: every file read), after OUT.",
    ),
    manifest: Path | None = typer.Option(
        None,
        "--manifest",
        metavar="M.yaml",
        help="Run the jobs [{input, spec, output}] of M.yaml instead of IN SPEC -o OUT.",
    ),
    jobs: int = typer.Option(
        1, "-j", "--jobs", metavar="N", min=1, help="Manifest jobs run in N processes."
    ),
    force: bool = typer.Option(False, "--force", help="Allow OUT to be IN."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress, summary or warnings."),
    as_json: bool = typer.Option(
        False, "--json", help="Print the report JSON (manifest: the results JSON) on stdout."
    ),
    strict: bool = typer.Option(defaults.DEFAULT_STRICT, "--strict", help=defaults.STRICT_HELP),
) -> None:
    """Solve PSD/WPSD from SPEC and write corrective morph targets and driver curves.

    Exit 0 success, 1 bake failed (manifest: any job failed), 2 usage or input error."""
    if manifest is not None:
        named = {"IN": file, "SPEC": spec, "-o": out, "--report": report, "--depfile": depfile}
        given = [name for name, value in named.items() if value is not None]
        if given:
            usage_error(
                f"bake: --manifest cannot be combined with {', '.join(given)} "
                "(give report and depfile per job in the manifest)"
            )
        _bake_manifest(ctx, manifest, jobs, force=force, quiet=quiet, as_json=as_json)
        return
    missing = [
        name for name, value in (("IN", file), ("SPEC", spec), ("-o OUT", out)) if value is None
    ]
    if missing:
        usage_error(
            f"bake: missing {' and '.join(missing)} (or give --manifest M.yaml); "
            "see psdbake bake -h"
        )
    assert file is not None and spec is not None and out is not None
    with reporting(ctx), defaults.frozen_imports("psdbake.bake.pipeline"):
        from psdbake.app import buildtools
        from psdbake.bake import pipeline  # noqa: F401  (imported here: app/option_defaults.py)

    with reporting(ctx), progress_display(quiet) as on_stage, failed_json(as_json):
        result = buildtools.bake_outputs(
            file, spec, out, force=force, report=report, depfile=depfile, on_stage=on_stage,
            strict=strict,
        )  # fmt: skip
    with reporting(ctx):
        for warning in [] if quiet else result.warnings:  # --json and --report keep them
            typer.echo(f"psdbake: warning: {warning}", err=True)
        if as_json:
            typer.echo(json.dumps(result.to_json(), indent=2))
        elif not quiet:
            print_report(result)


def _bake_manifest(
    ctx: typer.Context, manifest: Path, jobs: int, *, force: bool, quiet: bool, as_json: bool
) -> None:
    """``bake --manifest``: every job in ``jobs`` processes; exit 1 when any job failed."""
    from psdbake.app import buildtools
    from psdbake.app.views import render_results

    with reporting(ctx):
        job_list = buildtools.load_manifest(manifest)

        def progress(result: buildtools.JobResult) -> None:
            if not quiet and not as_json:
                typer.echo(
                    f"psdbake: [{result.status}] {result.name} ({result.seconds:.1f} s)",
                    err=True,
                )

        results = buildtools.run_jobs(job_list, jobs, force=force, on_done=progress)
        for result in results:
            for warning in [] if quiet else result.warnings:
                typer.echo(f"psdbake: warning: {result.name}: {warning}", err=True)
            if not result.ok:
                typer.echo(f"psdbake: {result.name}: {result.message}", err=True)
        if as_json:
            typer.echo(json.dumps(buildtools.results_json(results), indent=2))
        elif not quiet:
            console().print(render_results(results))
    if not all(r.ok for r in results):
        raise typer.Exit(EXIT_FAILED)


@app.command()
def diff(
    ctx: typer.Context,
    a: Path = typer.Argument(..., metavar="A", help="A .gltf or .glb file."),
    b: Path = typer.Argument(..., metavar="B", help="The .gltf or .glb file to compare with."),
    tol: float = typer.Option(
        DEFAULT_TOLERANCE,
        "--tol",
        metavar="T",
        min=0.0,
        help="Absolute tolerance on every number (model units for geometry).",
    ),
    ignore: list[str] | None = typer.Option(
        None,
        "--ignore",
        metavar="PATH",
        help="Skip members whose JSON pointer matches this fnmatch pattern (repeatable).",
    ),
    as_json: bool = typer.Option(
        False, "--json", help="Print the documented JSON object (psdbake.app.diff) instead."
    ),
) -> None:
    """Compare two glTF files by meaning (geometry, targets, skins, sampled clips, JSON).

    Exit 0 equal within T, 1 different, 2 input error.
    """
    from psdbake.app.diff import diff_files

    with reporting(ctx):
        result = diff_files(a, b, tol=tol, ignore=ignore or ())
        if as_json:
            typer.echo(json.dumps(result.to_json(), indent=2))
        else:
            typer.echo("\n".join(result.summary_lines()))
    if not result.equal:
        raise typer.Exit(EXIT_FAILED)


@app.command()
def check(
    ctx: typer.Context,
    file: Path = typer.Argument(..., metavar="IN", help="Input .gltf or .glb."),
    spec: Path = typer.Argument(..., metavar="SPEC", help="The bake spec (YAML, psdbake: 1)."),
    strict: bool = typer.Option(defaults.DEFAULT_STRICT, "--strict", help=defaults.STRICT_HELP),
) -> None:
    """Validate SPEC against IN (mesh, joints, clips, sculpts, solvability); write nothing."""
    from psdbake.app.views import render_check
    from psdbake.bake.pipeline import check_file

    with reporting(ctx):
        prepared = check_file(file, spec, strict=strict)
        for warning in prepared.warnings:
            typer.echo(f"psdbake: warning: {warning}", err=True)
        console().print(render_check(prepared))


@app.command()
def schema() -> None:
    """Print the bake spec's JSON Schema."""
    from psdbake.bake.spec.model import schema_text

    typer.echo(schema_text())


@app.command()
def plot(
    ctx: typer.Context,
    file: Path = typer.Argument(..., metavar="FILE", help="A baked .gltf or .glb file."),
    out: Path = typer.Option(..., "-o", "--out", metavar="OUT.png", help="The PNG to write."),
    clip: str | None = typer.Option(
        None, "--clip", metavar="NAME", help="Only this clip (default: every baked clip)."
    ),
    report: Path | None = typer.Option(
        None, "--report", metavar="R.json", help="The bake's report: adds the error per frame."
    ),
) -> None:
    """Draw the driver curves of a bake (and its error per frame) into a PNG (matplotlib)."""
    from psdbake.app.plot import write_plot

    with reporting(ctx):
        typer.echo(f"wrote {write_plot(file, out, clip=clip, report_path=report)}")


@app.command()
def preview(
    ctx: typer.Context,
    file: Path = typer.Argument(..., metavar="FILE", help="A baked .gltf or .glb file."),
    out: Path = typer.Option(..., "-o", "--out", metavar="OUT.html", help="The page to write."),
    original: Path | None = typer.Option(
        None, "--original", metavar="IN.glb", help="The bake's input, shown as the LBS mesh."
    ),
    report: Path | None = typer.Option(
        None, "--report", metavar="R.json", help="The bake's report: adds the error per clip."
    ),
) -> None:
    """Write one self-contained HTML page that plays the bake next to LBS (three.js)."""
    from psdbake.app.preview import write_preview

    with reporting(ctx):
        written = write_preview(file, out, original=original, report_path=report)
        typer.echo(f"wrote {written} ({written.stat().st_size:,} bytes)")


def main() -> None:
    """Console-script entry point (``psdbake`` and ``python -m psdbake``)."""
    defaults.process_defaults()  # one BLAS thread, no pydantic plugin scan (app/option_defaults.py)
    # standalone mode: exits with the command's status
    with flushed():  # a closed pipe at the last flush exits 141 quietly too
        app(args=hoist_debug(sys.argv[1:]), prog_name="psdbake")


if __name__ == "__main__":
    main()

"""The ``psdbake`` command line (typer). Parsing, calls into the library, printing; no logic.

Commands: ``inspect``, ``pose``, ``bake``, ``check``, ``schema``. Global options
``--version`` and ``--debug`` come before the command.

Errors: a :class:`~psdbake.errors.PsdbakeError` prints one line ``psdbake: <message>`` on
stderr (the message names the file) and exits with ``error.exit_code`` (2 for input errors,
1 for a failed bake). Usage errors (unknown option, missing argument) exit 2 via click. Any
other exception is a bug in psdbake: one line ``psdbake: internal error: ...`` asking to rerun
with ``--debug``, exit 1. With ``--debug`` the full traceback is printed instead (same exit
codes: psdbake errors keep theirs, bugs exit 1).
"""

from __future__ import annotations

import json
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import typer
from rich.console import Console

from psdbake import __version__
from psdbake.errors import EXIT_FAILED, PsdbakeError
from psdbake.gltf.document import load
from psdbake.meshio import writable_suffixes
from psdbake.posing import PoseOptions, pose_document, write_pose
from psdbake.rig.rotation import TEXT_FORMS, parse_joint_rotation
from psdbake.summary import render, summarize
from psdbake.views import bake_progress, render_check, render_report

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
        typer.echo(f"psdbake {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    ctx: typer.Context,
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks instead of one line."),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """psdbake: bake pose space deformation into glTF."""
    ctx.obj = {"debug": debug}


@contextmanager
def _reporting(ctx: typer.Context) -> Iterator[None]:
    """Map library errors to one stderr line and an exit code (see the module docstring)."""
    debug = bool((ctx.obj or {}).get("debug"))
    try:
        yield
    except PsdbakeError as error:
        if debug:
            traceback.print_exc()
        else:
            typer.echo("psdbake: " + " ".join(str(error).split("\n")), err=True)
        raise typer.Exit(error.exit_code) from None
    except (typer.Exit, typer.Abort, KeyboardInterrupt):
        raise
    except Exception as error:  # a bug: never a bare traceback without --debug
        if debug:
            raise
        typer.echo(
            f"psdbake: internal error: {type(error).__name__}: {error} "
            "(rerun with --debug for the traceback)",
            err=True,
        )
        raise typer.Exit(EXIT_FAILED) from None


@app.command()
def inspect(
    ctx: typer.Context,
    file: Path = typer.Argument(..., metavar="FILE", help="A .gltf or .glb file."),
    as_json: bool = typer.Option(
        False, "--json", help="Print the documented JSON object (psdbake.summary) instead."
    ),
) -> None:
    """Show meshes, morph targets, skins (joint trees) and animations of a glTF file."""
    with _reporting(ctx):
        summary = summarize(load(file), file=str(file))
        if as_json:
            typer.echo(json.dumps(summary.to_json(), indent=2))
        else:
            Console().print(render(summary))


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
        help=f"Frames per second for --frame (default {PoseOptions.fps:g}).",
    ),
    joint: list[str] | None = typer.Option(
        None,
        "--joint",
        "-j",
        metavar="NAME=ROTATION",
        help=f"NAME=ROTATION, repeatable; replaces the joint's local rotation. "
        f"ROTATION: {TEXT_FORMS}.",
    ),
) -> None:
    """Write a mesh posed at a clip time and/or with joint rotations (OBJ, NPY or GLB)."""
    with _reporting(ctx):
        joints = dict(parse_joint_rotation(text) for text in joint or [])
        given = {
            "mesh": mesh,
            "node": node,
            "animation": animation,
            "time": time,
            "frame": frame,
            "fps": fps,
        }
        options = PoseOptions(joints=joints, **{k: v for k, v in given.items() if v is not None})
        posed = pose_document(load(file), options)
        written = write_pose(posed, out, source=file)
        typer.echo(f"wrote {written}: {posed.mesh.vertex_count} vertices, {posed.description}")


@app.command()
def bake(
    ctx: typer.Context,
    file: Path = typer.Argument(..., metavar="IN", help="Input .gltf or .glb."),
    spec: Path = typer.Argument(..., metavar="SPEC", help="The bake spec (YAML, psdbake: 1)."),
    out: Path = typer.Option(..., "-o", "--out", metavar="OUT", help="Output .glb or .gltf."),
    report: Path | None = typer.Option(
        None, "--report", metavar="R.json", help="Write the JSON bake report here."
    ),
    force: bool = typer.Option(False, "--force", help="Allow OUT to be IN."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar and no summary."),
    as_json: bool = typer.Option(False, "--json", help="Print the report JSON on stdout."),
) -> None:
    """Solve PSD/WPSD from SPEC and write corrective morph targets and driver curves."""
    from psdbake.bake.pipeline import bake_file

    with _reporting(ctx), bake_progress(enabled=not quiet) as on_stage:
        result = bake_file(file, spec, out, force=force, on_stage=on_stage)
    with _reporting(ctx):
        data = result.to_json()
        if report is not None:
            from psdbake.views import write_json

            write_json(report, data)
        for warning in result.warnings:
            typer.echo(f"psdbake: warning: {warning}", err=True)
        if as_json:
            typer.echo(json.dumps(data, indent=2))
        elif not quiet:
            Console().print(render_report(result))


@app.command()
def check(
    ctx: typer.Context,
    file: Path = typer.Argument(..., metavar="IN", help="Input .gltf or .glb."),
    spec: Path = typer.Argument(..., metavar="SPEC", help="The bake spec (YAML, psdbake: 1)."),
) -> None:
    """Validate SPEC against IN (mesh, joints, clips, sculpts, solvability); write nothing."""
    from psdbake.bake.pipeline import check_file

    with _reporting(ctx):
        prepared = check_file(file, spec)
        for warning in prepared.warnings:
            typer.echo(f"psdbake: warning: {warning}", err=True)
        Console().print(render_check(prepared))


@app.command()
def schema() -> None:
    """Print the bake spec's JSON Schema."""
    from psdbake.spec import schema_text

    typer.echo(schema_text())


def main() -> None:
    """Console-script entry point (``psdbake`` and ``python -m psdbake``)."""
    app(prog_name="psdbake")  # standalone mode: exits with the command's status


if __name__ == "__main__":
    main()

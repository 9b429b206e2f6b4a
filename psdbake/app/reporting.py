"""How the command line reports: one stderr line and an exit code per error, usage errors,
``--json`` output of a failed bake, and ``--debug`` accepted after the command.

Errors: a :class:`~psdbake.errors.PsdbakeError` prints one line ``psdbake: <message>`` on
stderr (the message names the file) and exits with ``error.exit_code`` (2 for input errors,
1 for a failed bake); any other exception is a bug and prints one ``internal error`` line
(exit 1). ``--debug`` shows the traceback instead.

A reader that closes stdout early (``psdbake inspect FILE | head -1``) ends the command
quietly with :data:`~psdbake.errors.EXIT_CLOSED_PIPE` (141, as a Unix tool ended by SIGPIPE):
no message, no traceback (:func:`closed_pipe`).
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from typing import Any, NoReturn

import typer

from psdbake.errors import EXIT_CLOSED_PIPE, EXIT_FAILED, EXIT_INPUT, BakeFailed, PsdbakeError


def console():
    """A rich console (imported here: rich is slow to import and --version needs none)."""
    from rich.console import Console

    class _Console(Console):
        def on_broken_pipe(self) -> None:  # rich's own exits 1: ours is the 141 of the rest
            self.quiet = True
            closed_pipe()

    return _Console()


@contextmanager
def reporting(ctx: typer.Context) -> Iterator[None]:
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
    except BrokenPipeError:
        closed_pipe()
    except Exception as error:  # a bug: never a bare traceback without --debug
        if debug:
            raise
        typer.echo(
            f"psdbake: internal error: {type(error).__name__}: {error} "
            "(rerun with --debug for the traceback)",
            err=True,
        )
        raise typer.Exit(EXIT_FAILED) from None


def closed_pipe() -> NoReturn:
    """stdout's reader went away: point stdout at /dev/null (so that Python's own flush at
    exit does not print "Exception ignored ... BrokenPipeError") and exit 141, silently."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is no real file (tests): nothing to silence
        pass
    finally:
        os.close(devnull)
    raise SystemExit(EXIT_CLOSED_PIPE)


@contextmanager
def flushed() -> Iterator[None]:
    """Around the whole command: stdout flushed at its exit, a closed pipe -> 141."""
    try:
        yield
    finally:
        try:  # the last output may still sit in the buffer: a closed pipe shows here
            sys.stdout.flush()
        except BrokenPipeError:
            closed_pipe()


def usage_error(message: str) -> NoReturn:
    """A usage error found after parsing: one stderr line, exit 2 (like click's own)."""
    typer.echo(f"psdbake: {message}", err=True)
    raise typer.Exit(EXIT_INPUT)


@contextmanager
def failed_json(enabled: bool) -> Iterator[None]:
    """A failed bake (exit 1) that has its report still prints it with ``--json``."""
    try:
        yield
    except BakeFailed as failure:
        failed = getattr(failure, "report", None)
        if enabled and failed is not None:
            typer.echo(json.dumps(failed.to_json(), indent=2))
        raise


#: global options people type after the command too: flags, and options with a value
GLOBAL_FLAGS = ("--debug", "--allow-outside")
GLOBAL_VALUED = ("--read-root", "--max-decoded")


def hoist_debug(argv: list[str]) -> list[str]:
    """The global options (:data:`GLOBAL_FLAGS`, :data:`GLOBAL_VALUED` with their value,
    ``--opt value`` or ``--opt=value``) anywhere before a ``--`` move in front of the
    command, in their order."""
    end = argv.index("--") if "--" in argv else len(argv)
    front: list[str] = []
    rest: list[str] = []
    i = 0
    while i < end:
        arg = argv[i]
        if arg in GLOBAL_FLAGS or arg.split("=", 1)[0] in GLOBAL_VALUED and "=" in arg:
            front.append(arg)
        elif arg in GLOBAL_VALUED and i + 1 < end:
            front += argv[i : i + 2]
            i += 1
        else:
            rest.append(arg)
        i += 1
    if not front:
        return argv
    return front + rest + argv[end:]


def read_policy(allow_outside: bool, roots: list, max_decoded: str) -> None:
    """Set the process's reading policy (:mod:`psdbake.reading`) from the global options;
    a bad ``--max-decoded`` is a usage error."""
    from psdbake.reading import ReadPolicy, parse_size, set_policy

    try:
        limit = parse_size(max_decoded)
    except PsdbakeError as error:
        usage_error(error.message)
    set_policy(ReadPolicy(allow_outside, tuple(roots), limit))


def progress_display(quiet: bool) -> Any:
    """The bake's progress display (:func:`psdbake.app.views.bake_progress`) as a context
    giving the stage callback, or None without a terminal or with --quiet, and then
    without importing rich (views)."""
    if quiet or not sys.stderr.isatty():
        return nullcontext(None)
    from psdbake.app.views import bake_progress

    return bake_progress()


def print_report(result: Any) -> None:
    """The bake's summary tables on stdout (rich, imported only here)."""
    from psdbake.app.views import render_report

    console().print(render_report(result))

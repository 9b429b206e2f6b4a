"""The console entry point (``psdbake`` and ``python -m psdbake``): one quiet bake without
typer, every other command line through :func:`psdbake.app.cli.main`.

A build system runs ``psdbake bake IN SPEC -o OUT --quiet`` once per asset, and importing
typer and building its nine commands was ~50 ms of a 1 s character bake (bench/README.md,
the character's round 3). :func:`quiet_bake_args` takes exactly that form: ``bake``, two
positional arguments, ``-o``/``--out`` once, ``--quiet``/``-q``, and at most once each
``--report R``, ``--depfile D``, ``--force``, ``--strict``; no other token starting with
``-`` (no global option, no ``--opt=value``, no ``--``), no value starting with ``-``, and
no shell-completion request. Anything else goes through typer, unchanged.

The quiet bake then does what the typer command does for it: the process defaults, the
default reading policy of the global options, the imports with the collector paused, and
:func:`psdbake.app.buildtools.bake_outputs` with no progress display. It prints nothing on
success. An error goes through :func:`psdbake.app.reporting.reporting` itself (imported
only then), so its one stderr line and exit code are the typer path's; an interrupt exits
130 silently, as typer does.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from types import SimpleNamespace

#: the quiet bake's flags and valued options (the spelling given -> the option)
FLAGS = {"--quiet": "quiet", "-q": "quiet", "--force": "force", "--strict": "strict"}
VALUED = {"-o": "out", "--out": "out", "--report": "report", "--depfile": "depfile"}


def quiet_bake_args(argv: list[str]) -> dict[str, str | bool] | None:
    """The options of a quiet single bake (module docstring), or None for any other form."""
    if not argv or argv[0] != "bake" or "_PSDBAKE_COMPLETE" in os.environ:
        return None
    given: dict[str, str | bool] = {}
    positional: list[str] = []
    i = 1
    while i < len(argv):
        arg = argv[i]
        if arg in FLAGS or arg in VALUED:
            name = FLAGS.get(arg) or VALUED[arg]
            if name in given:
                return None
            if arg in VALUED:
                if i + 1 == len(argv) or argv[i + 1].startswith("-"):
                    return None
                i += 1
            given[name] = True if arg in FLAGS else argv[i]
        elif arg.startswith("-"):
            return None
        else:
            positional.append(arg)
        i += 1
    if len(positional) != 2 or "out" not in given or "quiet" not in given:
        return None
    return {**given, "in": positional[0], "spec": positional[1]}


def quiet_bake(args: dict[str, str | bool]) -> int:
    """Run the quiet bake of :func:`quiet_bake_args`; its exit status."""
    from psdbake.app import option_defaults as defaults

    defaults.process_defaults()
    try:
        from psdbake.reading import ReadPolicy, parse_size, set_policy

        set_policy(ReadPolicy(False, (), parse_size(defaults.DEFAULT_MAX_DECODED)))
        with defaults.frozen_imports("psdbake.bake.pipeline"):
            from psdbake.app import buildtools
            from psdbake.bake import pipeline  # noqa: F401  (imported here: option_defaults)

        def path(name: str) -> Path | None:
            value = args.get(name)
            return None if value is None else Path(str(value))

        buildtools.bake_outputs(
            Path(str(args["in"])), Path(str(args["spec"])), Path(str(args["out"])),
            force=bool(args.get("force")), report=path("report"), depfile=path("depfile"),
            on_stage=None, strict=bool(args.get("strict", defaults.DEFAULT_STRICT)),
        )  # fmt: skip
    except KeyboardInterrupt:
        return 130
    except Exception as error:
        return _reported(error)
    return 0


def _reported(error: Exception) -> int:
    """Report ``error`` as the typer command's :func:`~psdbake.app.reporting.reporting`
    does (its code: the one stderr line, the closed-pipe exit); the exit status."""
    import typer

    from psdbake.app.reporting import reporting

    try:
        with reporting(SimpleNamespace(obj={"debug": False})):  # type: ignore[arg-type]
            raise error
    except typer.Exit as done:
        return int(done.exit_code)
    return 1  # pragma: no cover  (reporting always exits)


def main() -> None:
    """Console-script entry point."""
    args = quiet_bake_args(sys.argv[1:])
    if args is None:
        from psdbake.app.cli import main as typer_main

        typer_main()
        return
    sys.exit(quiet_bake(args))

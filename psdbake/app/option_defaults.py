"""Defaults of command options that ``psdbake --help`` shows, defined here once, and the
command line's process settings.

No numpy here: typer builds every command's help when the CLI starts (``--version`` too),
so the values it shows must not pull in :mod:`psdbake.app.diff` or :mod:`psdbake.app.pose`
(numpy and the rig). Those modules take their defaults from this one.

The process settings (:func:`process_defaults`, :func:`frozen_imports`) are what a
short-lived ``psdbake`` process does at its start that a library caller's process is left
to choose for itself (bench/README.md, the character's round 3):

- One BLAS thread unless the user set one: OpenBLAS starts a worker thread per core when
  numpy loads, which costs a short command more than its own work, and a bake pins BLAS to
  one thread anyway (:mod:`psdbake.bake.threads`).
- No pydantic plugins unless the user set ``PYDANTIC_DISABLE_PLUGINS`` (pydantic's
  documented switch): looking for them scans the entry points of every installed
  distribution (~20 ms with importlib.metadata's import), and a broken one would print a raw
  Python warning, which the command line never does.
- A command's modules imported with the cyclic garbage collector paused, then frozen
  (:func:`frozen_imports`; the command line's own process only): importing them makes
  ~66k long-lived objects (pydantic's schemas, numpy; ``gc.get_freeze_count()`` after a
  quiet bake's imports), and the collections that ran over them while they were being
  made were ~80 ms of a character's 1.2 s bake; the objects are never garbage, so no
  collection needs to see them again.
"""

from __future__ import annotations

import gc
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

#: ``psdbake diff --tol``: absolute tolerance on every number (model units for geometry)
DEFAULT_TOLERANCE = 1e-6
#: ``psdbake pose --fps``: frames per second that turn ``--frame`` into seconds
DEFAULT_FPS = 30.0
#: ``psdbake --max-decoded``: the decode budget per document (psdbake.reading: ``auto`` is
#: the larger of 256 MiB and 64 x the bytes of the files read)
DEFAULT_MAX_DECODED = "auto"
#: ``psdbake bake/check --strict``: warnings about the input fail (off: they are printed)
DEFAULT_STRICT = False
STRICT_HELP = (
    "Fail (exit 2, nothing written) on any warning about the sculpts, the poses or the "
    "weights, as output.strict: true does. For build steps."
)


#: set by :func:`process_defaults`: this process is the command line's own, so
#: :func:`frozen_imports` may freeze (a caller running the typer app in-process, CliRunner
#: or an embedding tool, keeps its garbage collectable)
_COMMAND_LINE = False


def process_defaults() -> None:
    """Environment defaults of the command line's process (kept where the user set them);
    marks the process as the command line's (:func:`frozen_imports`)."""
    global _COMMAND_LINE
    _COMMAND_LINE = True
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "__all__")


@contextmanager
def frozen_imports(module: str) -> Iterator[None]:
    """Around a command's first import of its modules (``module`` the heaviest): the cyclic
    collector paused, and what the imports made moved to the collector's permanent
    generation (``gc.freeze``) afterwards. Only in the command line's own process
    (:func:`process_defaults` ran): ``gc.freeze`` also freezes whatever garbage a caller's
    process holds. Once ``module`` is loaded (a second command in one process: tests, a
    manifest run in-process) nothing is done, so no later garbage is ever frozen."""
    if not _COMMAND_LINE or module in sys.modules:
        yield
        return
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if enabled:
            gc.enable()

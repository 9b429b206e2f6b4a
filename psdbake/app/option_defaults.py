"""Defaults of command options that ``psdbake --help`` shows, defined here once.

No numpy here: typer builds every command's help when the CLI starts (``--version`` too),
so the values it shows must not pull in :mod:`psdbake.app.diff` or :mod:`psdbake.app.pose`
(numpy and the rig). Those modules take their defaults from this one.
"""

from __future__ import annotations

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

"""One error hierarchy for psdbake.

Every error a user can cause is a :class:`PsdbakeError`. The CLI prints ``str(error)``
(one line, naming the file and the problem) and exits with ``error.exit_code``; it shows a
traceback only with ``--debug``. Library callers catch :class:`PsdbakeError`.

Exit codes (documented in the README): 0 success, 1 bake failed or diff found
differences, 2 usage or input error.
"""

from __future__ import annotations

from os import PathLike

#: Where an error is: a path, or None. Anything else is formatted with ``str``.
ErrorPath = str | PathLike[str] | None

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_INPUT = 2
#: stdout was closed by its reader (``psdbake inspect ... | head -1``): 128 + SIGPIPE, the
#: status of Unix tools that SIGPIPE ends, so ``set -o pipefail`` treats psdbake like them
EXIT_CLOSED_PIPE = 141


class PsdbakeError(Exception):
    """Base class. ``path`` is the file the problem is in, when there is one."""

    exit_code: int = EXIT_INPUT

    def __init__(self, message: str, *, path: ErrorPath = None) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class InputError(PsdbakeError):
    """A file, argument or option the user gave is wrong (exit 2)."""


class GltfError(InputError):
    """The glTF file cannot be read, or refers to something it does not have."""


class SpecError(InputError):
    """The bake spec is invalid; the message names file, line and field."""


class SculptError(InputError):
    """A sculpt file is unreadable or does not match the mesh."""


class SolveError(InputError):
    """The examples cannot be interpolated (duplicate poses, singular system)."""


class BakeFailed(PsdbakeError):
    """The bake ran but could not meet its contract (for example, the tolerance)."""

    exit_code = EXIT_FAILED

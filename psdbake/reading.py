"""What psdbake reads, and how much: the reading policy every input file goes through.

* **Only regular files.** :func:`read_regular` opens with ``O_NONBLOCK`` (a FIFO cannot
  hang the open) and refuses anything ``fstat`` does not call a regular file: FIFOs,
  sockets, character and block devices (``/dev/zero``), folders.
* **Bounded reads.** A read never takes more than the size it was asked for (a glTF
  buffer's ``byteLength``), nor more than the file had when it was opened, nor more than
  the decode budget allows.
* **Inside the asset's folder.** A file that a glTF names by a relative URI (buffers) must
  resolve, symlinks followed, inside the folder of the glTF that names it, unless the user
  allows more (:class:`ReadPolicy`: ``--allow-outside``, or ``--read-root DIR`` for extra
  folders). Paths the user gives (the input, the spec, sculpts named by the spec) are read
  as given.
* **A decode budget** (:class:`Budget`, ``--max-decoded``): the bytes a document may
  decode (accessors as float64/int64 arrays, meshopt and Draco output) before anything is
  allocated. The default, ``auto``, is the larger of :data:`AUTO_FLOOR` and
  :data:`AUTO_RATIO` times the bytes of the files read: every legitimate reader decodes an
  accessor at most 8 times its stored size (uint8 -> float64), and a bake decodes each
  accessor once; a tiny file that declares gigabytes of zeros, or thousands of accessors
  over one view, runs out of budget instead of memory.

The policy is one per process (:func:`current`, :func:`using`): the CLI sets it from its
options, the manifest runner hands it to each worker.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

from psdbake.errors import ErrorPath, InputError

#: ``--max-decoded auto``: at least this many bytes (256 MiB) ...
AUTO_FLOOR = 256 * 2**20
#: ... or this many times the bytes of the files read, whichever is larger
AUTO_RATIO = 64

_UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}


@dataclass(frozen=True)
class ReadPolicy:
    """Where relative references may lead and how much may be decoded.

    ``allow_outside``: any folder. ``roots``: folders allowed besides the asset's own.
    ``max_decoded``: the decode budget in bytes per document, None for ``auto``.
    """

    allow_outside: bool = False
    roots: tuple[Path, ...] = ()
    max_decoded: int | None = None


_POLICY = [ReadPolicy()]


def current() -> ReadPolicy:
    """The reading policy in force in this process."""
    return _POLICY[-1]


def set_policy(policy: ReadPolicy) -> None:
    """Make ``policy`` the process's policy (the CLI, once per run)."""
    _POLICY[-1] = policy


@contextmanager
def using(policy: ReadPolicy) -> Iterator[ReadPolicy]:
    """Run a block under ``policy`` (restored afterwards)."""
    _POLICY.append(policy)
    try:
        yield policy
    finally:
        _POLICY.pop()


def parse_size(text: str) -> int | None:
    """``--max-decoded``: ``auto`` (None), or bytes with an optional k/M/G/T suffix (1024s)."""
    value = text.strip().lower().removesuffix("ib").removesuffix("b")
    if value == "auto":
        return None
    unit = value[-1:] if value[-1:] in _UNITS else ""
    number = value[: len(value) - len(unit)]
    try:
        size = float(number) * _UNITS[unit]
    except ValueError:
        raise InputError(f"--max-decoded: {text!r} is not a size (auto, 512M, 4G)") from None
    if not size >= 1 or size > 2**62:
        raise InputError(f"--max-decoded: {text!r} is not a positive size")
    return int(size)


def _within(real: str, folder: str) -> bool:
    return real == folder or real.startswith(folder.rstrip(os.sep) + os.sep)


def check_inside(
    file: Path, folder: Path, what: str, *, error: type[InputError], path: ErrorPath
) -> None:
    """Refuse ``file`` (named by ``what``) unless it resolves inside ``folder`` or an allowed
    root, or the policy allows any folder. Symlinks are followed: a link inside the folder
    to ``/dev/zero`` is outside."""
    policy = current()
    if policy.allow_outside:
        return
    real = os.path.realpath(file)
    folders = [os.path.realpath(folder), *(os.path.realpath(r) for r in policy.roots)]
    if any(_within(real, f) for f in folders):
        return
    raise error(
        f"{what}: {str(file)!r} resolves to {real!r}, outside the asset's folder "
        f"{folders[0]!r}; pass --allow-outside (or --read-root DIR) to read it",
        path=path,
    )


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def regular_size(file: str | PathLike[str], what: str, *, error: type[InputError], path: ErrorPath):
    """The size of ``file`` if it is a regular file (symlinks followed), else ``error``."""
    try:
        st = os.stat(file)
    except FileNotFoundError:
        raise error(f"{what}: missing file {str(file)!r}", path=path) from None
    except OSError as exc:
        raise error(
            f"{what}: cannot read {str(file)!r} ({exc.strerror or exc})", path=path
        ) from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what}: {str(file)!r} is {_kind(st.st_mode)}, not a regular file", path=path)
    return st.st_size


def read_regular(
    file: str | PathLike[str],
    what: str,
    *,
    size: int | None = None,
    error: type[InputError] = InputError,
    path: ErrorPath = None,
    budget: Budget | None = None,
) -> bytes:
    """The bytes of regular file ``file``: at most ``size`` bytes when given (fewer if the
    file is shorter: the caller compares), charged to ``budget``. ``what`` names the file in
    messages ("buffer 0"); ``path`` is the file the error is reported in."""
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(file, flags | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise error(f"{what}: missing file {str(file)!r}", path=path) from None
    except OSError as exc:
        raise error(
            f"{what}: cannot read {str(file)!r} ({exc.strerror or exc})", path=path
        ) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(
                f"{what}: {str(file)!r} is {_kind(st.st_mode)}, not a regular file", path=path
            )
        want = st.st_size if size is None else min(size, st.st_size)
        if budget is not None:
            budget.charge(want, f"{what} ({str(file)!r})", file=True)
        data = bytearray(want)
        view, got = memoryview(data), 0
        while got < want:  # a file that shrank since fstat ends the read early
            n = os.readv(fd, [view[got:]])
            if n == 0:
                break
            got += n
        return bytes(data[:got]) if got < want else bytes(data)
    except OSError as exc:
        raise error(
            f"{what}: cannot read {str(file)!r} ({exc.strerror or exc})", path=path
        ) from None
    finally:
        os.close(fd)


@dataclass
class Budget:
    """The decode budget of one document (see the module docstring). ``limit`` None is
    ``auto``: :data:`AUTO_FLOOR` or :data:`AUTO_RATIO` x ``file_bytes``, whichever is more."""

    limit: int | None = None
    path: ErrorPath = None
    error: type[InputError] = InputError
    file_bytes: int = 0
    used: int = 0
    charged: set = field(default_factory=set)

    @classmethod
    def from_policy(cls, path: ErrorPath, error: type[InputError]) -> Budget:
        """The budget of a file read now, under the process's policy."""
        return cls(current().max_decoded, path, error)

    @classmethod
    def unlimited(cls) -> Budget:
        """No limit (a document psdbake built in memory)."""
        return cls(limit=2**62)

    @property
    def allowed(self) -> int:
        if self.limit is not None:
            return self.limit
        return max(AUTO_FLOOR, AUTO_RATIO * self.file_bytes)

    def charge(self, nbytes: int, what: str, *, file: bool = False, key: object = None) -> None:
        """Count ``nbytes`` for ``what`` (once per ``key`` when given), before they are
        allocated; over the budget, ``error`` naming ``what`` (exit 2)."""
        if key is not None and key in self.charged:
            return
        if file:  # files grow the auto budget; an explicit limit bounds them too
            self.file_bytes += nbytes
        if not file or self.limit is not None:
            if self.used + nbytes > self.allowed:
                setting = "auto" if self.limit is None else str(self.limit)
                raise self.error(
                    f"{what} would decode {nbytes:,} bytes, past the decode budget "
                    f"({self.used:,} of {self.allowed:,} bytes used; --max-decoded {setting})",
                    path=self.path,
                )
            self.used += nbytes
        if key is not None:
            self.charged.add(key)


__all__ = [
    "AUTO_FLOOR",
    "AUTO_RATIO",
    "Budget",
    "ReadPolicy",
    "check_inside",
    "current",
    "parse_size",
    "read_regular",
    "regular_size",
    "set_policy",
    "using",
]

"""Writing files the way every psdbake output is written: atomically, with the user's umask,
and the files of one result as one transaction (:class:`Transaction`).

One writer for the .glb/.gltf/.bin, sculpts, reports, depfiles and starter specs:

* the data goes to a temporary file beside ``path`` (same folder, so the rename cannot
  cross file systems), is flushed and fsynced, then renamed over ``path`` with
  ``os.replace``: a reader (or a build system) sees the old file or the new one, never half
  of one, and a failed or interrupted write leaves no output behind;
* the temporary file is created with ``os.open(..., 0o666)`` so the umask applies as for a
  file made by ``open()`` (``tempfile.mkstemp`` would leave it 0600);
* an ``OSError`` becomes one input error naming the file (exit 2), raised as ``error``
  (:class:`~psdbake.errors.GltfError` for glTF output, for instance).

Data is bytes, text (written as UTF-8 with ``\\n`` line ends), or an iterable of byte
pieces written one after another, so a large GLB is streamed from views of its buffers
without being joined in memory.
"""

from __future__ import annotations

import hashlib
import os
import secrets
from collections.abc import Callable, Iterable, Mapping
from os import PathLike
from pathlib import Path

from psdbake.errors import InputError

Data = bytes | bytearray | memoryview | str | Iterable[bytes | bytearray | memoryview]


def atomic_write(
    path: str | PathLike[str], data: Data, *, error: type[InputError] = InputError
) -> Path:
    """Write ``data`` to ``path`` atomically (see the module docstring); returns ``path``."""
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise error(f"cannot write: the output folder does not exist ({str(folder)!r})", path=path)
    tmp = folder / f".{path.name}.{secrets.token_hex(6)}.tmp"
    pieces = [data.encode("utf-8")] if isinstance(data, str) else data
    if isinstance(pieces, bytes | bytearray | memoryview):
        pieces = [pieces]
    done = False
    try:
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
        with os.fdopen(os.open(tmp, flags, 0o666), "wb") as fh:
            for piece in pieces:
                fh.write(piece)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        done = True
    except OSError as exc:
        raise error(f"cannot write: {exc.strerror or exc}", path=path) from None
    finally:
        if not done:  # whatever stopped the write, no temporary file stays behind
            tmp.unlink(missing_ok=True)
    return path


def _temp(folder: Path, name: str) -> Path:
    return folder / f".{name}.{secrets.token_hex(6)}.tmp"


def _write_temp(tmp: Path, data: Data, digest: hashlib._Hash | None = None) -> None:
    """``data`` into the new file ``tmp`` (umask applies), flushed and fsynced."""
    pieces = [data.encode("utf-8")] if isinstance(data, str) else data
    if isinstance(pieces, bytes | bytearray | memoryview):
        pieces = [pieces]
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    with os.fdopen(os.open(tmp, flags, 0o666), "wb") as fh:
        for piece in pieces:
            fh.write(piece)
            if digest is not None:
                digest.update(piece)
        fh.flush()
        os.fsync(fh.fileno())


class Transaction:
    """Every file of one result (a bake's .gltf + .bin, report, depfile), written first to
    temporary files beside their targets and renamed over them only when all are written.

    * A failure before :meth:`commit` (or :meth:`abort`) leaves every target as it was and
      no temporary file behind.
    * :meth:`commit` renames in staging order (stage a .gltf's .bin before the .gltf, the
      depfile last); each target's previous version is hard-linked aside first, so a
      rename that fails puts back the ones already done. A process killed between two
      renames leaves each file whole, old or new (and a ``.gltf`` with the ``.bin`` it
      names: the .bin is named by its content, see :mod:`psdbake.gltf.document`).
    * Two staged files with one target are refused (``error``, exit 2) before anything is
      renamed; ``after_commit`` callbacks (removing a replaced .bin) run once all renames
      are done, and their failures are ignored.
    """

    def __init__(self, error: type[InputError] = InputError) -> None:
        self.error = error
        self.staged: list[tuple[Path, Path]] = []  # (temporary file, target)
        self.after_commit: list[Callable[[], object]] = []

    def targets(self) -> list[Path]:
        """The files this transaction will write, in staging order."""
        return [target for _, target in self.staged]

    def _claim(self, path: Path, error: type[InputError]) -> None:
        if not path.parent.is_dir():
            raise error(
                f"cannot write: the output folder does not exist ({str(path.parent)!r})", path=path
            )
        if any(path_key(path) == path_key(t) for t in self.targets()):
            raise error("two outputs of one run are this same file", path=path)

    def stage(
        self, path: str | PathLike[str], data: Data, *, error: type[InputError] | None = None
    ) -> Path:
        """Write ``data`` for ``path`` to a temporary file beside it; returns ``path``."""
        path, error = Path(path), error or self.error
        self._claim(path, error)
        tmp = _temp(path.parent, path.name)
        try:
            _write_temp(tmp, data)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise error(f"cannot write: {exc.strerror or exc}", path=path) from None
        self.staged.append((tmp, path))
        return path

    def stage_named(
        self,
        folder: Path,
        data: Data,
        name: Callable[[str], str],
        *,
        error: type[InputError] | None = None,
    ) -> Path:
        """Stage ``data`` under the name ``name(sha256 hex digest of data)`` in ``folder``:
        a content-named file (hashed while it is written, so never held whole)."""
        error = error or self.error
        tmp = _temp(folder, "named")
        digest = hashlib.sha256()
        try:
            if not folder.is_dir():
                raise FileNotFoundError(2, "the output folder does not exist")
            _write_temp(tmp, data, digest)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise error(f"cannot write: {exc.strerror or exc}", path=folder) from None
        path = folder / name(digest.hexdigest())
        try:
            self._claim(path, error)
        except InputError:
            tmp.unlink(missing_ok=True)
            raise
        self.staged.append((tmp, path))
        return path

    def abort(self) -> None:
        """Drop every staged file; the targets are untouched."""
        for tmp, _ in self.staged:
            tmp.unlink(missing_ok=True)
        self.staged.clear()

    def commit(self) -> list[Path]:
        """Rename every staged file over its target (see the class docstring)."""
        done: list[tuple[Path, Path | None]] = []  # (target, its previous version aside)
        try:
            for tmp, target in self.staged:
                aside: Path | None = _temp(target.parent, target.name + ".old")
                try:
                    os.link(target, aside)  # type: ignore[arg-type]
                except OSError:  # no previous version (or no hard links here)
                    aside = None
                done.append((target, aside))
                os.replace(tmp, target)
        except OSError as exc:
            self._roll_back(done[:-1])
            self.abort()
            raise self.error(f"cannot write: {exc.strerror or exc}", path=done[-1][0]) from None
        finally:
            for _, aside in done:
                if aside is not None:
                    aside.unlink(missing_ok=True)
        targets = self.targets()
        self.staged.clear()
        _sync_folders(targets)
        for callback in self.after_commit:
            try:
                callback()
            except OSError:
                pass
        return targets

    @staticmethod
    def _roll_back(done: list[tuple[Path, Path | None]]) -> None:
        for target, aside in reversed(done):
            try:
                if aside is not None:
                    os.replace(aside, target)
                else:
                    target.unlink(missing_ok=True)
            except OSError:
                pass

    def __enter__(self) -> Transaction:
        return self

    def __exit__(self, kind: object, *_: object) -> None:
        if self.staged:  # not committed: an error, or an early return
            self.abort()


def _sync_folders(paths: list[Path]) -> None:
    """fsync the folders of ``paths`` (the renames themselves durable), where possible."""
    for folder in dict.fromkeys(p.parent for p in paths):
        try:
            fd = os.open(folder, os.O_RDONLY)
        except OSError:
            continue
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)


# ---------------------------------------------------------------- outputs vs inputs


def path_key(path: Path) -> str:
    """A path as a comparable key: absolute, normalized, case-folded where the OS is."""
    return os.path.normcase(os.path.abspath(path))


def _same(a: Path, b: Path) -> bool:
    """One file: the same absolute path, or (both existing) the same inode."""
    if path_key(a) == path_key(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_not_inputs(
    outputs: Mapping[str, Path | None],
    inputs: Mapping[str, Path],
    *,
    force: bool = False,
    allowed: Path | None = None,
) -> None:
    """No output is an input (InputError naming both, exit 2); with ``force``, ``-o`` may
    be the input glTF itself (``allowed``, or the one named IN)."""
    for option, out in outputs.items():
        if out is None:
            continue
        for name, source in inputs.items():
            if not _same(Path(out), Path(source)):
                continue
            own = allowed is not None and _same(Path(source), allowed) or name == "IN"
            if (
                force
                and own
                and option in ("-o", "the output's .glb file", "the output's .gltf file")
            ):
                continue
            if name == "IN" and option == "-o":
                raise InputError("output is the input file; pass --force to overwrite it", path=out)
            raise InputError(f"{option} would overwrite {name}", path=out)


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


__all__ = ["Transaction", "atomic_write", "check_not_inputs", "check_output_paths", "path_key"]
